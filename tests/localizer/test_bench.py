"""`intercept bench localizer`: its measuring function."""

from __future__ import annotations

import math

from services.localizer import bench


def test_bench_measures_positive_update_rates_per_wall_and_cpu_second(tmp_path):
    wall, cpu = bench.updates_per_s("paper", "exact", 200, 5, 1, str(tmp_path))
    assert wall > 0 and cpu > 0 and math.isfinite(wall)
