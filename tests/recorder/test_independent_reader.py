"""An independent MCAP implementation (the Rust `mcap` crate, built here with cargo) reads every message of a
live recording, with the same bytes, times, channels, schemas, metadata and attachments as ours."""

from __future__ import annotations

import os
import shutil
import subprocess
import zlib
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.recorder.conftest import Recorded
from tests.support import REPO

CRATE = Path(__file__).resolve().parent / "mcap_reader_rs"
TARGET_DIR = REPO / "var" / "cargo-target"
NETWORK_HINTS = ("failed to download", "unable to update", "could not resolve", "failed to get", "network")


@pytest.fixture(scope="session")
def rust_reader() -> Path:
    """The built reader binary (the first build fetches and compiles the crate: a few minutes)."""
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo" / "bin" / "cargo")
    if not Path(cargo).is_file():
        pytest.skip(
            "INDEPENDENT MCAP READER NOT RUN: cargo (Rust toolchain) is not installed on this machine"
        )
    env = {**os.environ, "CARGO_TARGET_DIR": str(TARGET_DIR)}
    argv = [cargo, "build", "--quiet", "--locked", "--manifest-path", str(CRATE / "Cargo.toml")]
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        if any(h in done.stderr.lower() for h in NETWORK_HINTS):
            pytest.skip(f"INDEPENDENT MCAP READER NOT RUN: cannot fetch the mcap crate: {done.stderr[-500:]}")
        pytest.fail(f"building the Rust MCAP reader failed:\n{done.stderr[-3000:]}")
    return TARGET_DIR / "debug" / "mcap_reader_rs"


def _ours(path: Path) -> dict:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = sorted(
            (
                cid,
                ch.topic,
                ch.message_encoding,
                summary.schemas[ch.schema_id].name,
                summary.schemas[ch.schema_id].encoding,
                len(summary.schemas[ch.schema_id].data),
            )
            for cid, ch in summary.channels.items()
        )
        messages = [
            (ch.topic, msg.sequence, msg.log_time, msg.publish_time, len(msg.data), zlib.crc32(msg.data))
            for _s, ch, msg in reader.iter_messages(log_time_order=False)
        ]
        attachments = sorted((a.name, a.media_type, len(a.data)) for a in reader.iter_attachments())
        metadata = [m.name for m in reader.iter_metadata()]
    return {
        "chunks": len(summary.chunk_indexes),
        "channels": channels,
        "messages": messages,
        "attachments": attachments,
        "metadata": metadata,
    }


def _theirs(binary: Path, path: Path) -> dict:
    done = subprocess.run([str(binary), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    out: dict = {"channels": [], "messages": [], "attachments": [], "metadata": []}
    for line in done.stdout.splitlines():
        kind, _, rest = line.partition(" ")
        if kind == "summary":
            chunks, count, n_channels, n_schemas, n_att, n_meta = map(int, rest.split())
            out.update(chunks=chunks, count=count)
        elif kind == "channel":
            cid, topic, enc, sname, senc, slen = rest.split("\t")
            out["channels"].append((int(cid), topic, enc, sname, senc, int(slen)))
        elif kind == "message":
            topic, seq, log, pub, n, crc = rest.split("\t")
            out["messages"].append((topic, int(seq), int(log), int(pub), int(n), int(crc, 16)))
        elif kind == "attachment":
            name, media, n = rest.split("\t")
            out["attachments"].append((name, media, int(n)))
        elif kind == "metadata":
            out["metadata"].append(rest.split("\t")[0])
    out["attachments"].sort()
    return out


@pytest.mark.timeout(
    1200
)  # the first cargo build of the reader takes minutes; later runs reuse var/cargo-target
def test_rust_mcap_reader_reads_every_message_of_a_live_recording(recorded: Recorded, rust_reader: Path):
    [path] = recorded.files
    ours, theirs = _ours(path), _theirs(rust_reader, path)
    assert theirs["count"] == len(theirs["messages"]) == len(ours["messages"]) > len(recorded.sent)
    assert theirs["messages"] == ours["messages"]
    assert theirs["channels"] == ours["channels"]
    assert theirs["chunks"] == ours["chunks"] > 0
    assert theirs["attachments"] == ours["attachments"] and theirs["metadata"] == ours["metadata"] == [
        "intercept"
    ]
    sent = sorted((len(p), zlib.crc32(p)) for _k, p in recorded.sent)
    bus_topics = {c[1] for c in ours["channels"] if "#" not in c[1]}
    assert sorted((n, crc) for t, _s, _l, _p, n, crc in theirs["messages"] if t in bus_topics) == sent
