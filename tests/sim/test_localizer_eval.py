"""`intercept eval localizer`: a short episode on the real lockstep simulator, the CLI's figures, the wander."""

from __future__ import annotations

import json

import numpy as np

from services.localizer.particle_filter import profile_config
from sim.evaluation import localizer as evaluate


def test_evaluation_episode_runs_on_the_simulator_and_records_errors_against_ground_truth(tmp_path):
    config = profile_config("default", n_particles=500, caster="exact")
    ep = evaluate.run_episode("paper", 3, config, kidnap_after=20, window=12, cache_dir=str(tmp_path))
    assert ep.updates == 32 and ep.sonar_messages >= 2 * ep.updates  # 16 fresh beams take ~3 SIPs
    assert ep.kidnap_m >= 2.0
    if ep.converged_at is not None:
        assert ep.track_err_m and max(ep.track_err_m[:10]) <= evaluate.TOL_XY_M
    figures = evaluate.summarize([ep], window=12)
    for key in ("converged_within_30_frac", "track_err_m_median", "kidnap_recovery_updates_median"):
        assert key in figures


def test_eval_cli_prints_one_json_object_with_the_acceptance_figures(capsys, tmp_path):
    argv = ["--world", "paper", "--seeds", "1", "--workers", "1", "--kidnap-after", "12", "--window", "6",
            "--profile", "paper", "--set", "caster=\"exact\"", "--set", "n_particles=300",
            "--cache-dir", str(tmp_path), "--json"]  # fmt: skip
    assert evaluate.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["world"] == "paper" and out["profile"] == "paper" and out["runs"] == 1
    assert out["overrides"] == {"caster": "exact", "n_particles": 300}
    assert "peer" in out and 0.0 <= out["converged_within_30_frac"] <= 1.0


def test_wander_turns_in_place_away_from_an_obstacle_ahead_and_keeps_its_turn_direction():
    rng = np.random.default_rng(0)
    state: dict = {}
    blocked = {0: 2.0, 1: 2.0, 2: 1.0, 3: 0.4, 4: 0.4, 5: 0.8, 6: 0.5, 7: 0.5}
    v, w = evaluate.wander_command(blocked, rng, state)
    assert v == 0.0 and w > 0  # more room on the left
    mirrored = {0: 0.5, 1: 0.5, 2: 0.8, 3: 0.4, 4: 0.4, 5: 1.0, 6: 2.0, 7: 2.0}
    assert evaluate.wander_command(mirrored, rng, state)[1] > 0  # still the same way: no dithering
    open_ahead = {i: 3.0 for i in range(8)}
    for _ in range(20):
        v, w = evaluate.wander_command(open_ahead, rng, state)
    assert v > 0.2 and abs(w) < 0.5


def test_override_values_parse_as_json_else_stay_strings():
    assert evaluate.parse_overrides(["a=1", "b=true", "c=null", "d=table"]) == {
        "a": 1, "b": True, "c": None, "d": "table"
    }  # fmt: skip
