"""The soak benchmark's figures from what it hears (`intercept bench soak` itself runs minutes: not in CI)."""

from __future__ import annotations

from schemas.messages import Health
from sim.bench.soak import (
    Watch,
    camera_figures,
    health_drops,
    percentiles_ms,
    soak_world,
    usage_figures,
)
from sim.world import load_world

S = 1_000_000_000


def _health(
    name: str, stamp_s: float, published: int = 0, dropped: int = 0, pid: int = 7, **reasons: int
) -> Health:
    service, instance = name.split("-", 1)
    return Health(
        stamp_ns=int(stamp_s * S), service=service, instance_id=instance, pid=pid, uptime_s=stamp_s,
        received=0, published=published, dropped=dropped, errors=0, drop_reasons=reasons,
    )  # fmt: skip


def test_dropped_frames_are_those_published_without_detections_in_the_interval() -> None:
    w = Watch()
    # Reports at 10, 12, 14 s: 30 frames published between the first and last (plus 2 health reports).
    for t, n in ((10, 100), (12, 116), (14, 132)):
        w.health["camera-cam0"].append(_health("camera-cam0", t, published=n))
    for i in range(40):  # a frame every 0.1 s from 9.5 s; detections for all but those of 11.0-11.9 s
        stamp = 9_500_000_000 + i * 100_000_000
        if not 11 * S <= stamp < 12 * S:
            w.detections["cam0"].append((stamp, stamp + (20 + i) * 1_000_000))
    f = camera_figures(w, "cam0", 9 * S, 15 * S)
    assert f["frames_published"] == 30
    inside = [s for s, _ in w.detections["cam0"] if 10 * S <= s < 14 * S]
    assert f["frames_detected"] == len(inside)
    assert f["dropped"] == 30 - len(inside) > 0
    assert 20 <= f["latency_ms"]["p50"] <= f["latency_ms"]["p99"] <= f["latency_ms"]["max"] < 60


def test_a_camera_restarted_in_the_window_gives_no_drop_figure() -> None:
    w = Watch()
    w.health["camera-cam0"] += [_health("camera-cam0", 10, 100, pid=1), _health("camera-cam0", 12, 5, pid=2)]
    assert "error" in camera_figures(w, "cam0", 0, 20 * S)


def test_health_drops_are_counted_over_the_window_by_reason() -> None:
    w = Watch()
    w.health["detector-cam0"] += [
        _health("detector-cam0", 5, dropped=3, superseded=3),  # before the window: not counted
        _health("detector-cam0", 10, dropped=4, superseded=4),
        _health("detector-cam0", 20, dropped=9, superseded=8, bad=1),
    ]
    assert health_drops(w, 8 * S, 30 * S)["detector-cam0"] == {
        "dropped": 5,
        "errors": 0,
        "by_reason": {"bad": 1, "superseded": 4},
    }


def test_percentiles_of_nothing_are_none() -> None:
    assert percentiles_ms([]) == {"p50": None, "p95": None, "p99": None, "max": None}


def test_soak_world_has_four_cameras_at_15_fps_and_two_robots(tmp_path) -> None:
    world = load_world(soak_world(tmp_path))
    assert [(c.id, c.width, c.height, c.fps) for c in world.cameras] == [
        (f"cam{i}", 640, 480, 15.0) for i in range(4)
    ]
    assert [r.id for r in world.robots] == ["r1", "r2"]
    assert world.load_prior_map().bounds() == load_world("office").load_prior_map().bounds()


def test_memory_figures_follow_each_process_and_flag_a_restart() -> None:
    start = {"a": {"pid": 1, "rss_mb": 100.0, "cpu_s": 10.0}, "b": {"pid": 2, "rss_mb": 50.0, "cpu_s": 0.0}}
    end = {"a": {"pid": 1, "rss_mb": 130.0, "cpu_s": 40.0}, "b": {"pid": 3, "rss_mb": 40.0, "cpu_s": 1.0}}
    series = {"a": [100.0 + i for i in range(31)] + [130.0], "b": [50.0, 40.0]}
    figures = usage_figures(start, end, series, window_s=60.0)
    a = figures["a"]
    assert (a["rss_mb_start"], a["rss_mb_end"], a["rss_mb_growth"], a["rss_mb_peak"]) == (
        100.0,
        130.0,
        30.0,
        130.0,
    )
    assert (
        a["rss_mb_by_tenth"][0] == 100.0
        and a["rss_mb_by_tenth"][-1] == 130.0
        and len(a["rss_mb_by_tenth"]) == 11
    )
    assert a["rss_mb_growth_after_first_tenth"] == a["rss_mb_by_tenth"][-1] - a["rss_mb_by_tenth"][1] > 0
    assert a["cpu_core_frac"] == 0.5
    assert figures["b"] == {"restarted_or_missing": True}
