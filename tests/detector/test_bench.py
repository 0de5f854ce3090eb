"""`intercept bench detector --json` prints one JSON object with the figures the issue names."""

from __future__ import annotations

import json

from services.detector import bench


def test_bench_prints_one_json_object_with_pipeline_mog2_and_speedup(capsys) -> None:
    assert bench.main(["--json", "--frames", "8", "--reps", "1", "--train-frames", "6"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("pipeline_ms_median", "mog2_ms_median", "speedup_vs_mog2", "peer"):
        assert key in out
    assert out["pipeline_ms_median"] > 0 and out["mog2_ms_median"] > 0
    assert abs(out["speedup_vs_mog2"] - out["mog2_ms_median"] / out["pipeline_ms_median"]) < 0.05
    assert "MOG2" in out["peer"]
