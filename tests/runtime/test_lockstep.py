"""The lockstep transport: typed delivery, latest-only, timers on the virtual clock, queries, determinism."""

from __future__ import annotations

from schemas.messages import EventKind, LookupReply, LookupRequest, Odometry, VelocityCommand
from services.runtime.lockstep import LockstepHub


def _cmd(stamp_ns: int, v: float) -> VelocityCommand:
    return VelocityCommand(stamp_ns=stamp_ns, robot_id="r1", v_mps=v, omega_radps=0.0)


def _echo_service(hub: LockstepHub, log: list) -> None:
    """A small adapter: relays commands, ticks every 0.25 s, answers lookups, asks one later."""
    ctx = hub.context("echo", "e1")
    out = ctx.publisher(ctx.keys.cmd_vel("r2"), VelocityCommand)

    def on_cmd(msg: VelocityCommand, key: str) -> None:
        log.append(("cmd", ctx.now_ns(), msg.v_mps))
        out.put(_cmd(ctx.now_ns(), msg.v_mps * 2))

    ctx.subscribe(ctx.keys.cmd_vel("r1"), VelocityCommand, on_cmd)
    ctx.every(0.25, lambda: log.append(("tick", ctx.now_ns())))

    def on_lookup(req: LookupRequest, key: str) -> LookupReply:
        return LookupReply(
            stamp_ns=req.stamp_ns, cam_id=req.cam_id, direction=req.direction, query=req.point, known=False
        )

    ctx.queryable(ctx.keys.lookup("*"), LookupRequest, on_lookup)


def _run(seed_v: float) -> list:
    hub = LockstepHub(start_ns=1_000_000_000)
    log: list = []
    _echo_service(hub, log)
    asker = hub.context("asker", "a1")
    doubled: list[float] = []
    asker.subscribe(asker.keys.cmd_vel("r2"), VelocityCommand, lambda m, k: doubled.append(m.v_mps))
    answers: list = []
    request = LookupRequest(stamp_ns=1, cam_id="cam0", direction="pixel_to_ground", point=(1.0, 2.0))
    asker.every(
        0.4,
        lambda: asker.request(
            asker.keys.lookup("cam0"), request, LookupReply, lambda r, f: answers.append((len(r), f))
        ),
    )
    client = hub.bus("harness")
    for i in range(5):
        client.put(client.keys.cmd_vel("r1"), _cmd(hub.clock.now_ns(), seed_v + i))
        hub.advance_to(hub.clock.now_ns() + 100_000_000)
    hub.close()
    return [*log, ("doubled", tuple(doubled)), ("answers", tuple(answers))]


def test_lockstep_delivers_in_order_runs_timers_on_the_virtual_clock_and_answers_queries() -> None:
    log = _run(0.1)
    cmds = [e for e in log if e[0] == "cmd"]
    assert [round(v, 6) for _, _, v in cmds] == [0.1, 1.1, 2.1, 3.1, 4.1]
    assert [t for _, t, _ in cmds] == [1_000_000_000 + i * 100_000_000 for i in range(5)]
    ticks = [e[1] for e in log if e[0] == "tick"]
    assert len(ticks) == 2  # 0.25 s and 0.5 s of the 0.5 s run
    assert ticks == [1_250_000_000, 1_500_000_000]
    doubled = next(e[1] for e in log if e[0] == "doubled")
    assert [round(v, 6) for v in doubled] == [0.2, 2.2, 4.2, 6.2, 8.2]
    assert next(e[1] for e in log if e[0] == "answers") == ((1, ""),)


def test_the_same_inputs_give_the_same_run() -> None:
    assert _run(0.3) == _run(0.3)


def test_latest_only_keeps_the_newest_and_bad_payloads_are_counted_not_delivered() -> None:
    hub = LockstepHub()
    ctx = hub.context("sink", "s1")
    got: list[float] = []
    ctx.subscribe(ctx.keys.odom("r1"), Odometry, lambda m, k: got.append(m.x_m), latest_only=True)
    client = hub.bus("harness")
    for x in (1.0, 2.0, 3.0):
        o = Odometry(stamp_ns=1, robot_id="r1", x_m=x, y_m=0, theta_rad=0, v_mps=0, omega_radps=0)
        client.put(client.keys.odom("r1"), o)
    hub.settle()
    client._put_bytes(client.keys.odom("r1"), b"not json")
    hub.settle()
    assert got == [3.0]
    assert ctx.dropped == 3  # two superseded, one invalid
    assert hub.alive(hub.keys.alive("*", "*")) == [hub.keys.alive("sink", "s1")]
    ctx.event(EventKind.ROBOT_OK, "fine")  # events publish on the virtual clock without a router
    hub.close()
    assert hub.alive(hub.keys.alive("*", "*")) == []
