"""A mission slice across hosts in network namespaces made by this test, with the secure profile a site has.

Hosts: a camera host (camera + detector), the robot's computer (bridge + localizer + navigator), a server
(mapping store), each with its own router under `intercept up`, on one LAN (a bridge in the server's
namespace); the routers dial the server's over mutual TLS, every service as its own certificate identity,
default-deny access control. The simulator is the physical world, in a namespace of its own: the camera host
reads its video over a cable of its own, the robot's computer its ARCOS port over another, so cutting a
host's LAN link cuts only the bus. The site comes from `sim.evaluation.site` (the over-bus mission's
processes, split over hosts).

The slice: the robot localizes; the mapping store commits samples paired from the camera host's detections
and the robot's poses; an alarm identity's target reaches the navigator, which answers with an event. Then
faults: each LAN link cut and restored (traffic resumes within 5 s); the localizer killed with SIGKILL (the
launcher restarts it, poses and samples continue); the mapping store killed with SIGKILL mid-ingest (every
sample it acknowledged — published on `map/<cam>/sample`, which it does only after the commit — is in its
file after the restart, and ingest continues). Without namespace rights the test skips, loudly.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from services.deploy.site import LOOPBACK, endpoint
from services.mapstore.storage import SampleStore
from sim.evaluation.site import CAMERA_HOST, SERVER, SimNetwork, SimSite, build_sim_site, robot_host
from sim.simulation import Simulation
from sim.world import load_world
from tests.deploy.netns import TAG, Lines, Namespaces, namespaces_forbidden, service_pid
from tests.support import intercept_argv, wait_for

WORLD = "paper"
ROBOT = robot_host("r1")
RESUME_S = 5.0
CUT_S = float(os.environ.get("INTERCEPT_NETNS_CUT_S", "3"))  # > 10 s outlasts zenoh's lease (by hand)
ALARM = "alarm-siren1"
OBSERVER = "recorder-main"  # may read everything: the test's eyes on the server
LAN = {SERVER: "10.77.0.1", CAMERA_HOST: "10.77.0.11", ROBOT: "10.77.0.21"}
LAN_IF = {CAMERA_HOST: "lc" + TAG, ROBOT: "lr" + TAG}
WORLD_FROM = {CAMERA_HOST: "10.78.1.2", ROBOT: "10.78.2.2"}  # the simulator, across each host's own cable
TARGET_GROUND_M = (3.0, 1.3)  # free floor in the camera's view, 1.6 m ahead of the robot's start


@dataclass
class Slice:
    net: Namespaces
    site: SimSite
    lines: Lines
    launchers: dict[str, int]  # host -> pid of its `intercept up`
    db_path: Path


@pytest.fixture
def mission(tmp_path: Path) -> Iterator[Slice]:
    reason = namespaces_forbidden()
    if reason:
        print(f"\n*** MULTI-HOST TEST SKIPPED: {reason} ***", file=sys.stderr)
        pytest.skip(f"MULTI-HOST TEST NOT RUN: {reason}")
    net = Namespaces(tmp_path)
    try:
        for host in (SERVER, CAMERA_HOST, ROBOT, "world"):
            net.add(host)
        net.add_bridge(SERVER, "br" + TAG, f"{LAN[SERVER]}/24")
        for host, side in ((CAMERA_HOST, "c"), (ROBOT, "r")):
            net.link(host, LAN_IF[host], f"{LAN[host]}/24", SERVER, f"s{side}{TAG}", None, "br" + TAG)
            cable = WORLD_FROM[host].rsplit(".", 1)[0]
            net.link(host, f"w{side}{TAG}", f"{cable}.1/24", "world", f"{side}w{TAG}", f"{cable}.2/24")
        site = build_sim_site(
            WORLD,
            seed=3,
            out_dir=tmp_path / "site",
            net=SimNetwork(lan=LAN, world_from=WORLD_FROM),
            external=[ALARM, OBSERVER],
            overrides={"detector": {"train_s": 3.0}},  # a short empty-scene training: the slice is short
        )
        net.run("world", "sim", intercept_argv(*site.sim_argv))
        launchers = {
            host: net.run(host, f"up-{host}", intercept_argv("up", str(path))).pid
            for host, path in site.manifests.items()
        }
        probe = net.run(
            SERVER,
            "probe",
            [sys.executable, "-m", "tests.deploy.netns_probe", "--identity", OBSERVER,
             "--connect", endpoint(LOOPBACK, 7447), "--tls-dir", str(site.tls_dir),
             "--kinds", "det,odom,pose,nav,sample,event"],
            stdout_pipe=True,
        )  # fmt: skip
        lines = Lines()
        lines.follow(probe)
        yield Slice(net, site, lines, launchers, tmp_path / "site" / "samples.db")
    finally:
        net.close()


def _target_pixel() -> tuple[float, float]:
    sim = Simulation(load_world(WORLD), seed=0)
    u, v = sim.renderer("cam0").ground_to_pixel(np.array([TARGET_GROUND_M]))[0]
    return float(u), float(v)


def _send_target(m: Slice, target_id: str, pixel: tuple[float, float]) -> None:
    """`intercept target` on the server as the alarm system's identity (its own certificate)."""
    env = {
        "INTERCEPT_IDENTITY": ALARM,
        "INTERCEPT_TLS_DIR": str(m.site.tls_dir),
        "INTERCEPT_ZENOH_CONNECT": f'["{endpoint(LOOPBACK, 7447)}"]',
    }
    argv = ["target", "--cam", "cam0", "--pixel", str(pixel[0]), str(pixel[1])]
    proc = m.net.run(
        SERVER, f"target-{target_id}", intercept_argv(*argv, "--source", "alarm", "--id", target_id), env
    )
    assert proc.wait(timeout=20) == 0, m.net.log(f"target-{target_id}")


def _verdict(m: Slice, target_id: str) -> list[str] | None:
    for _t, words in m.lines.of("event"):
        if words[3] == target_id and words[2] in ("goal_accepted", "goal_rejected", "goal_held"):
            return words
    return None


def _cut_and_restore(m: Slice, host: str, lost: str, kept: str) -> float:
    """Take `host`'s LAN link down for CUT_S: `lost` stops at the server, `kept` does not; returns when `lost`
    resumed after the link came back (s)."""
    m.net.set_link(host, LAN_IF[host], up=False)
    t_down = time.monotonic()
    time.sleep(CUT_S)
    window = (t_down + 1.0, time.monotonic())
    assert m.lines.count(lost, *window) == 0, f"{lost} kept arriving with the {host} link down"
    assert m.lines.count(kept, *window) > 0, f"{kept} stopped too when only the {host} link was down"
    m.net.set_link(host, LAN_IF[host], up=True)
    t_up, up_ns = time.monotonic(), time.time_ns()
    wait_for(  # a fresh message: one stamped after the link came back, not one queued during the cut
        lambda: m.lines.first_stamped_after(lost, up_ns),
        RESUME_S,
        f"{lost} stamped after {host}'s link came back, within {RESUME_S} s",
    )
    resumed = m.lines.first_stamped_after(lost, up_ns) - t_up
    print(f"{host} LAN link restored: {lost} resumed after {resumed:.2f} s")
    return resumed


def _since(m: Slice, stamp_ns: int) -> str:
    """What the robot, the localizer, the navigator and the detector did since `stamp_ns`: when each first
    moved, converged, sighted, sighted confidently (s after it), and how often."""

    def first(kind: str, test) -> str:
        hits = [int(w[1]) for _t, w in m.lines.of_stamped_after(kind, stamp_ns) if test(w)]
        return f"{(hits[0] - stamp_ns) * 1e-9:.1f} s" if hits else "never"

    odom = [float(w[3]) for _t, w in m.lines.of_stamped_after("odom", stamp_ns)]
    poses = [w[3] == "1" for _t, w in m.lines.of_stamped_after("pose", stamp_ns)]
    modes = Counter(w[3] for _t, w in m.lines.of_stamped_after("nav", stamp_ns))
    seen = [float(w[4]) for _t, w in m.lines.of_stamped_after("det", stamp_ns) if int(w[3]) > 0]
    return (
        f"moving from {first('odom', lambda w: abs(float(w[3])) > 0.02)} ({sum(abs(v) > 0.02 for v in odom)} "
        f"of {len(odom)} odometry messages); converged from {first('pose', lambda w: w[3] == '1')} "
        f"({sum(poses)} of {len(poses)} poses); navigator modes {dict(modes)}; sighted from "
        f"{first('det', lambda w: int(w[3]) > 0)}, confidently from {first('det', lambda w: float(w[4]) >= 0.5)} "
        f"({sum(c >= 0.5 for c in seen)} of {len(seen)} sightings, confidence median "
        f"{np.median(seen) if seen else 0:.2f}); samples from {first('sample', lambda w: True)}; "
        f"per second: blobs {_per_second(m, stamp_ns, lambda w: int(w[5]))}, "
        f"sighted at {_per_second(m, stamp_ns, lambda w: f'{w[6]},{w[7]}' if int(w[3]) else '-')}"
    )


def _per_second(m: Slice, stamp_ns: int, value) -> str:
    """One detection line's `value` for each second since `stamp_ns` (the first line of that second)."""
    shown: dict[int, object] = {}
    for _t, w in m.lines.of_stamped_after("det", stamp_ns):
        shown.setdefault((int(w[1]) - stamp_ns) // 1_000_000_000, value(w))
    return " ".join(str(v) for _s, v in sorted(shown.items()))


def _kill(m: Slice, host: str, service: str, instance: str) -> int:
    """SIGKILL a service under its host's launcher; returns its pid."""
    pid = service_pid(m.launchers[host], service, instance)
    assert pid, f"{service}-{instance} is not running under the launcher of {host}"
    os.kill(pid, signal.SIGKILL)
    return pid


def _wait_restart(m: Slice, host: str, service: str, instance: str, old_pid: int) -> int:
    """Wait for the launcher to run the service again; returns the new pid."""
    t0 = time.monotonic()
    new_pid = wait_for(
        lambda: (p := service_pid(m.launchers[host], service, instance)) and p != old_pid and p,
        10.0,
        f"the launcher of {host} to restart {service}-{instance}",
    )
    print(f"{service}-{instance} killed; running again as pid {new_pid} after {time.monotonic() - t0:.2f} s")
    return int(new_pid)


def _kill_and_wait_restart(m: Slice, host: str, service: str, instance: str) -> tuple[float, int]:
    """SIGKILL a service under its host's launcher; returns (kill time, the restarted process's pid)."""
    pid = _kill(m, host, service, instance)
    t_kill = time.monotonic()
    return t_kill, _wait_restart(m, host, service, instance, pid)


def _acknowledged(m: Slice, until: float | None = None) -> dict[int, tuple[float, float]]:
    return {int(w[3]): (float(w[4]), float(w[5])) for _t, w in m.lines.of("sample", until=until)}


def test_mission_slice_runs_across_three_hosts_and_survives_cut_links_and_killed_services(
    mission: Slice,
) -> None:
    m = mission
    pixel = _target_pixel()
    t0 = time.monotonic()
    wait_for(
        lambda: any(w[3] == "1" for _t, w in m.lines.of("pose")), 45.0, "a converged pose from the robot"
    )
    wait_for(lambda: m.lines.count("sample") >= 3, 45.0, "samples committed at the server")
    print(f"slice running: converged poses and samples after {time.monotonic() - t0:.1f} s")
    sighted = [w for _t, w in m.lines.of("det") if int(w[3]) > 0]
    assert sighted, "the camera host's detector never sighted the robot"

    _send_target(m, "slice-1", pixel)
    verdict = wait_for(lambda: _verdict(m, "slice-1"), 10.0, "the navigator's answer to the alarm's target")
    print("navigator:", " ".join(verdict))

    resumed = [_cut_and_restore(m, CAMERA_HOST, "det", "pose"), _cut_and_restore(m, ROBOT, "pose", "det")]
    assert max(resumed) < RESUME_S

    t_kill, _ = _kill_and_wait_restart(m, ROBOT, "localizer", "r1")
    restarted_ns = time.time_ns()
    wait_for(
        lambda: m.lines.first_stamped_after("pose", restarted_ns), 20.0, "poses of the restarted localizer"
    )
    t_pose, pose_words = m.lines.of_stamped_after("pose", restarted_ns)[0]
    fresh_ns = int(pose_words[1])  # a sample stamped after it pairs with the new localizer's poses
    wait_for(lambda: m.lines.first_stamped_after("sample", fresh_ns), 20.0, "samples paired with its poses")
    t_sample = m.lines.first_stamped_after("sample", fresh_ns)
    print(
        f"after the localizer's SIGKILL: poses again {t_pose - t_kill:.1f} s, samples {t_sample - t_kill:.1f} s"
    )

    t_ask = time.monotonic()  # kill it mid-ingest: just after it acknowledged a sample, more on their way
    wait_for(lambda: m.lines.first_after("sample", t_ask), 20.0, "a sample to be acknowledged")
    t_kill, _ = _kill_and_wait_restart(m, SERVER, "mapstore", "main")
    n_before = len(_acknowledged(m, until=t_kill))
    assert n_before, "no sample was acknowledged before the kill"
    wait_for(
        lambda: m.lines.first_after("sample", t_kill + 0.5), 20.0, "samples from the restarted mapping store"
    )
    acked = _acknowledged(m)  # before and after the kill; read before the file, so all are committed
    store = SampleStore(m.db_path)
    try:
        rows = {r.sample_id: (r.u, r.v) for r in store.rows(limit=10_000_000)}
    finally:
        store.close()
    lost = {i: px for i, px in acked.items() if rows.get(i) != px}
    print(
        f"mapping store: {n_before} samples acknowledged before SIGKILL, {len(acked)} in all; "
        f"{len(rows)} in its file after the restart, {len(lost)} acknowledged ones missing"
    )
    assert not lost, f"acknowledged samples missing or changed after the restart: {sorted(lost)[:10]}"

    # Every other service at once: the camera and detector, the bridge and the navigator.
    victims = [(CAMERA_HOST, "camera", "cam0"), (CAMERA_HOST, "detector", "cam0"), (ROBOT, "bridge", "r1"),
               (ROBOT, "navigator", "r1")]  # fmt: skip
    old = {v: _kill(m, *v) for v in victims}
    t_kill, kill_ns = time.monotonic(), time.time_ns()
    for v, pid in old.items():
        _wait_restart(m, *v, pid)
    sighting = wait_for(
        lambda: next((w for _t, w in m.lines.of_stamped_after("det", kill_ns) if int(w[3]) > 0), None),
        30.0,
        "a sighting of the robot from the restarted camera and detector",
    )
    wait_for(lambda: m.lines.first_stamped_after("odom", kill_ns), 20.0, "odometry of the restarted bridge")
    wait_for(lambda: m.lines.first_stamped_after("nav", kill_ns), 20.0, "the restarted navigator's state")
    wait_for(  # the detector relearns its background, then must see the robot move for a while again
        lambda: m.lines.first_stamped_after("sample", int(sighting[1])),
        60.0,
        lambda: f"samples after the restarts; since the kill: {_since(m, kill_ns)}",
    )
    print(
        f"after SIGKILL of camera, detector, bridge, navigator: samples again {time.monotonic() - t_kill:.1f} s; "
        + _since(m, kill_ns)
    )
    _send_target(m, "slice-2", pixel)
    verdict = wait_for(lambda: _verdict(m, "slice-2"), 10.0, "the restarted navigator's answer")
    print("navigator:", " ".join(verdict))
