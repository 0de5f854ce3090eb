"""`intercept bench bridge --json` prints one JSON object with the figures the issue names."""

from __future__ import annotations

import json

from services.bridge import bench


def test_bench_prints_one_json_object_with_parse_rate(capsys) -> None:
    assert bench.main(["--json", "--sips", "400", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    result = json.loads(out[0])
    assert result["parse_sips_per_s"] > 0 and result["pipeline_sips_per_s"] > 0
    assert result["sips"] == 400 and "peer" in result
