"""`intercept eval navigator`: coverage over several seeds in worker processes, and the world without its
people or its unmapped clutter."""

from __future__ import annotations

import json
import subprocess

import numpy as np

from services.navigator.core import NavigatorConfig
from sim.evaluation.navigator import LockstepRun
from tests.support import REPO, intercept_argv

BOX = (1.75, 2.15)  # the middle of the paper world's box, which its prior map lacks


def test_coverage_over_seeds_reports_each_seed_its_mean_and_minimum() -> None:
    out = subprocess.run(
        intercept_argv(
            "eval", "navigator", "--world", "paper", "--only", "coverage", "--coverage-minutes", "0.5",
            "--seed", "3", "--coverage-seeds", "2", "--jobs", "2", "--without", "unmapped", "--json",
        ),
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout)
    assert report["coverage_seeds"] == [3, 4] and report["without"] == ["unmapped"]
    for name in ("coverage_frac", "coverage_frac_random_walk"):
        by_seed = report[name + "_by_seed"]
        assert len(by_seed) == 2 and all(0.0 < c < 1.0 for c in by_seed)
        assert report[name] == round(float(np.mean(by_seed)), 4) and report[name + "_min"] == min(by_seed)
    assert report["coverage_seeds_at_least_0_90"] == sum(c >= 0.9 for c in report["coverage_frac_by_seed"])


def test_the_world_without_people_or_unmapped_clutter() -> None:
    config = NavigatorConfig(wander="explore")
    full = LockstepRun("paper", 0, config)
    assert len(full.sim.world.people) and not full.sim.is_free(*BOX)
    bare = LockstepRun("paper", 0, config, ("people", "unmapped"))
    assert not bare.sim.world.people and bare.sim.is_free(*BOX)
    for _ in range(1200):  # until the person walks in (within 2 minutes)
        full.tick()
        bare.tick()
        assert not len(bare.sim.people_circles())
        if len(full.sim.people_circles()):
            break
    assert len(full.sim.people_circles())
    # The mapped solids stay: the pillar is still there.
    assert not bare.sim.is_free(4.2, 1.7)
