"""`intercept bench bridge [--json]`: how fast the bridge turns a SIP byte stream into readings.

`parse_sips_per_s`: framing, checksum and SIP decoding (`PacketParser.feed` in 4 KB chunks +
`SipDecoder.decode`)
of a recorded-like stream of standard SIPs with 4 fresh sonar readings and the optional tail.
`pipeline_sips_per_s`: the same plus what the adapter does per SIP before the bus: odometry integration and
building + encoding the Odometry and Sonar messages. The peer is the robot itself: a Pioneer sends 10 SIPs/s.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import time

from schemas.robot_model import robot_model
from services.bridge import arcos, core
from services.bridge.sip import SipDecoder
from services.runtime.errors import CommandParser, positive_int

ROBOT_SIPS_PER_S = 10.0  # ARCOS's 100 ms SIP cycle


def sip_stream(n: int, n_sonar: int = 4) -> bytes:
    """`n` SIPs of a robot driving a slow arc, positions wrapping at 15 bits."""
    out = bytearray()
    for i in range(n):
        x = (i * 37) & 0x7FFF
        y = (i * 11) & 0x7FFF
        th = ((i * 3) % 4096) - 2048
        data = struct.pack("<HHhhhBHhHBB", x, y, th, 300, 320, 128, 0, 0, 0x1F, 0, n_sonar)
        for k in range(n_sonar):
            s = (i * n_sonar + k) % 16
            data += struct.pack("<BH", s, 500 + 13 * s + (i % 100))
        data += bytes((0, 0, 0, 0xFF, 0xFF)) + struct.pack("<H", 128) + bytes((0,)) + struct.pack("<h", 57)
        out += arcos.encode_packet(0x32, data)
    return bytes(out)


def _parse(stream: bytes, model, chunk: int = 4096) -> int:
    parser = arcos.PacketParser()
    decoder = SipDecoder(model)
    n = 0
    for i in range(0, len(stream), chunk):
        for p in parser.feed(stream[i : i + chunk]):
            if p.ptype in arcos.SIP_TYPES:
                decoder.decode(p.data)
                n += 1
    return n


def _pipeline(stream: bytes, model, chunk: int = 4096) -> int:
    parser = arcos.PacketParser()
    decoder = SipDecoder(model)
    integ = core.OdometryIntegrator(model)
    n = 0
    for i in range(0, len(stream), chunk):
        for p in parser.feed(stream[i : i + chunk]):
            if p.ptype in arcos.SIP_TYPES:
                sip = decoder.decode(p.data)
                pose = integ.update(sip)
                core.odometry_message("r1", n, pose, sip).encode()
                sonar = core.sonar_message("r1", n, sip, model.sonar_max_range_m)
                if sonar is not None:
                    sonar.encode()
                n += 1
    return n


def _best_rate(fn, stream: bytes, model, repeats: int) -> tuple[float, float]:
    """Best SIPs per wall-clock second, and per CPU second of this process (robust to a busy machine)."""
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        n = fn(stream, model)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        best_wall = max(best_wall, n / wall)
        best_cpu = max(best_cpu, n / max(cpu, 1e-9))
    return best_wall, best_cpu


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; with --json print one JSON object."""
    ap = CommandParser(prog="intercept bench bridge", description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--sips", type=positive_int, default=20_000, help="SIPs in the stream (default 20000)")
    ap.add_argument("--repeats", type=positive_int, default=3, help="best of this many runs (default 3)")
    ap.add_argument("--model", default="p3dx", help="robot parameter file (default p3dx)")
    args = ap.parse_args(argv)
    model = robot_model(args.model)
    stream = sip_stream(args.sips)
    parse_rate, parse_cpu_rate = _best_rate(_parse, stream, model, args.repeats)
    pipeline_rate, _ = _best_rate(_pipeline, stream, model, args.repeats)
    result = {
        "parse_sips_per_s": round(parse_rate),
        "parse_sips_per_cpu_s": round(parse_cpu_rate),
        "pipeline_sips_per_s": round(pipeline_rate),
        "target_parse_sips_per_s": 20_000,
        "sips": args.sips,
        "sip_bytes": len(stream) // args.sips,
        "headroom_vs_robot": round(pipeline_rate / ROBOT_SIPS_PER_S),
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "peer": "a Pioneer's own SIP rate: 10 SIPs/s (ARCOS 100 ms cycle)",
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>24}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
