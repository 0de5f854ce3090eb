"""Durable sample storage: one SQLite file (WAL mode) per deployment.

Every accepted sample is a row. `append` commits before it returns, so a caller that acknowledges (publishes)
only after `append` returned never acknowledges a sample a crash can lose. `synchronous=FULL` (the default)
also survives power loss; `NORMAL` survives a killed process (kill -9) but not a power cut.

Disk growth is about 90 bytes per sample (one row, no secondary index). Memory held here is bounded by
SQLite's page cache (`cache_kib`), whatever the file size.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

_SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY,
    cam_id TEXT NOT NULL,
    robot_id TEXT NOT NULL,
    u REAL NOT NULL,
    v REAL NOT NULL,
    robot_x REAL NOT NULL,
    robot_y REAL NOT NULL,
    robot_theta REAL NOT NULL DEFAULT 0,
    radius_m REAL NOT NULL,
    ground_x REAL NOT NULL,
    ground_y REAL NOT NULL,
    stamp_ns INTEGER NOT NULL,
    pose_stamp_ns INTEGER NOT NULL,
    pose_confidence REAL NOT NULL,
    blob_confidence REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS cameras (
    cam_id TEXT PRIMARY KEY,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL
);
"""


@dataclass(slots=True)
class SampleRow:
    """One stored sample: the contact pixel, the robot centre it was paired with, and the shifted ground point.

    `robot_x/robot_y/robot_theta` is the localizer's robot pose at the sighting's stamp (metres, radians);
    `ground_x/ground_y` is the point the contact pixel sees (the footprint's near edge towards the camera) as
    estimated when the sample was accepted. The tables re-derive it from the pose whenever their model of the
    camera improves. `radius_m` is the robot's footprint radius (kept for inspection).
    """

    cam_id: str
    robot_id: str
    u: float
    v: float
    robot_x: float
    robot_y: float
    robot_theta: float
    radius_m: float
    ground_x: float
    ground_y: float
    stamp_ns: int
    pose_stamp_ns: int
    pose_confidence: float
    blob_confidence: float
    sample_id: int = 0


_COLUMNS = (
    "cam_id, robot_id, u, v, robot_x, robot_y, robot_theta, radius_m, ground_x, ground_y, stamp_ns, pose_stamp_ns, "
    "pose_confidence, blob_confidence"
)


class SampleStore:
    """The deployment's sample file. Not thread-safe: use it from one thread (the service's worker)."""

    def __init__(
        self,
        path: str | Path,
        synchronous: Literal["FULL", "NORMAL"] = "FULL",
        cache_kib: int = 8192,
    ) -> None:
        self.path = Path(path)
        if str(path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False)
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(path) != ":memory:" and mode.lower() != "wal":
            raise RuntimeError(
                f"{path}: SQLite refused WAL mode (got {mode!r}); is it on a network filesystem?"
            )
        if synchronous not in ("FULL", "NORMAL"):
            raise ValueError(f"synchronous must be FULL or NORMAL, not {synchronous!r}")
        self._db.execute(f"PRAGMA synchronous={synchronous}")
        self._db.execute(f"PRAGMA cache_size=-{int(cache_kib)}")
        self._db.executescript(_SCHEMA)
        cols = {row[1] for row in self._db.execute("PRAGMA table_info(samples)")}
        if "robot_theta" not in cols:  # a file from before headings were stored
            self._db.execute("ALTER TABLE samples ADD COLUMN robot_theta REAL NOT NULL DEFAULT 0")

    def close(self) -> None:
        """Close the file (everything appended is already committed)."""
        self._db.close()

    def append(self, rows: Sequence[SampleRow]) -> list[SampleRow]:
        """Insert rows in ONE transaction and commit; returns them with their `sample_id`s.

        When this returns, the rows are durable; callers acknowledge only after it.
        """
        if not rows:
            return []
        cur = self._db.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            cur.executemany(
                f"INSERT INTO samples ({_COLUMNS}) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                [
                    (
                        r.cam_id,
                        r.robot_id,
                        r.u,
                        r.v,
                        r.robot_x,
                        r.robot_y,
                        r.robot_theta,
                        r.radius_m,
                        r.ground_x,
                        r.ground_y,
                        r.stamp_ns,
                        r.pose_stamp_ns,
                        r.pose_confidence,
                        r.blob_confidence,
                    )
                    for r in rows
                ],
            )
            # One writer inside BEGIN IMMEDIATE, no deletes: the new rowids are the last len(rows) ones.
            last = int(cur.execute("SELECT last_insert_rowid()").fetchone()[0])
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        first = last - len(rows) + 1
        return [replace(r, sample_id=first + i) for i, r in enumerate(rows)]

    def set_camera(self, cam_id: str, width: int, height: int) -> None:
        """Record a camera's image size (committed at once)."""
        self._db.execute(
            "INSERT INTO cameras (cam_id, width, height) VALUES (?,?,?) "
            "ON CONFLICT(cam_id) DO UPDATE SET width=excluded.width, height=excluded.height",
            (cam_id, width, height),
        )

    def cameras(self) -> dict[str, tuple[int, int]]:
        """Known cameras: cam_id -> (width, height)."""
        return {c: (w, h) for c, w, h in self._db.execute("SELECT cam_id, width, height FROM cameras")}

    def count(self, cam_id: str | None = None) -> int:
        """Stored samples, of one camera or all."""
        if cam_id is None:
            return int(self._db.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
        return int(self._db.execute("SELECT COUNT(*) FROM samples WHERE cam_id=?", (cam_id,)).fetchone()[0])

    def iter_chunks(
        self, cam_id: str | None = None, chunk: int = 50_000
    ) -> Iterator[tuple[list[str], list[str], np.ndarray]]:
        """All samples (of one camera or all) in id order, in chunks: (cam_ids, robot_ids, N x 6 array).

        Array columns: sample_id, u, v, robot_x, robot_y, robot_theta. Memory is one chunk.
        """
        sql = "SELECT cam_id, robot_id, id, u, v, robot_x, robot_y, robot_theta FROM samples"
        args: tuple = ()
        if cam_id is not None:
            sql += " WHERE cam_id=?"
            args = (cam_id,)
        cur = self._db.execute(sql + " ORDER BY id", args)
        while True:
            rows = cur.fetchmany(chunk)
            if not rows:
                return
            yield (
                [r[0] for r in rows],
                [r[1] for r in rows],
                np.array([r[2:] for r in rows], dtype=np.float64),
            )

    def rows(self, cam_id: str | None = None, limit: int = 1000) -> list[SampleRow]:
        """The first `limit` stored rows (for tests and inspection)."""
        sql = f"SELECT {_COLUMNS}, id FROM samples"
        args: tuple = ()
        if cam_id is not None:
            sql += " WHERE cam_id=?"
            args = (cam_id,)
        sql += " ORDER BY id LIMIT ?"
        return [SampleRow(*r) for r in self._db.execute(sql, (*args, limit))]
