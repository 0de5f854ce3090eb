"""Acceptance on simulator frames with true masks: flicker, drift, sensor noise, shadows, a person."""

from __future__ import annotations

import pytest

from sim.evaluation import detector as evaluate


@pytest.fixture(scope="module")
def figures() -> dict[str, float]:
    return evaluate.run(seconds=12.0, train_s=3.0)


def test_sim_scenario_has_the_robot_and_the_person_in_view_together(figures: dict[str, float]) -> None:
    assert figures["frames_robot_visible"] >= 150
    assert figures["frames_robot_and_person"] >= 40


def test_foreground_mask_reaches_pixel_f1_of_095_despite_flicker_and_shadows(
    figures: dict[str, float],
) -> None:
    assert figures["pixel_f1"] >= 0.95, figures


def test_robot_not_person_is_picked_in_99_percent_of_frames_with_both(figures: dict[str, float]) -> None:
    assert figures["robot_picked_when_person_frac"] >= 0.99, figures


def test_ground_contact_point_is_within_2_px_of_the_true_one_median(figures: dict[str, float]) -> None:
    assert figures["contact_err_px_median"] <= 2.0, figures
