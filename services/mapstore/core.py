"""The mapping store's core: ingest → durable samples → per-camera tables → lookups, coverage, fusion.

No bus, no clock: time comes from the messages. Every accepted sample is committed to the SampleStore before
`ingest` returns it, so whatever the caller acknowledges (publishes) is already durable.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import Coverage, Detections, LookupReply, LookupRequest, Odometry, PoseEstimate
from services.mapstore.direction import Footprint
from services.mapstore.ingest import Candidate, IngestConfig, Pairer
from services.mapstore.storage import SampleRow, SampleStore
from services.mapstore.table import Answer, CameraTable, TableConfig


@dataclass(frozen=True)
class CoreConfig:
    """Everything the core needs besides the sample file."""

    ingest: IngestConfig = field(default_factory=IngestConfig)
    table: TableConfig = field(default_factory=TableConfig)
    footprints: dict[str, Footprint] = field(default_factory=dict)  # robot id -> footprint
    default_footprint: Footprint = Footprint()  # the p3dx box
    cameras: tuple[str, ...] = ()  # served cameras; empty = any
    max_cameras: int = 32  # a table costs ~20 MB at 640 x 480: refuse unbounded growth from stray ids


@dataclass(frozen=True)
class Sighting:
    """A camera's view of one ground point (from `MapStore.locate`)."""

    cam_id: str
    pixel: tuple[float, float]
    uncertainty_px: float
    method: str


class MapStore:
    """All cameras' tables over one sample file."""

    def __init__(self, store: SampleStore, cfg: CoreConfig = CoreConfig()) -> None:
        self.store, self.cfg = store, cfg
        self.pairer = Pairer(cfg.ingest)
        self.tables: dict[str, CameraTable] = {}
        self.rejected: Counter[str] = Counter()
        self.accepted = 0

    # ------------------------------------------------------------------------------------ start-up
    def footprint_of(self, robot_id: str) -> Footprint:
        """A robot's footprint (configured, else the default)."""
        return self.cfg.footprints.get(robot_id, self.cfg.default_footprint)

    def load(self) -> int:
        """Rebuild every table from the sample file (memory: one chunk plus the fixed tables); returns samples."""
        for cam, (w, h) in self.store.cameras().items():
            self.tables.setdefault(cam, CameraTable(cam, w, h, self.cfg.table))
        n = 0
        for cams, robots, arr in self.store.iter_chunks():
            for cam, robot, row in zip(cams, robots, arr.tolist(), strict=True):
                t = self.tables.get(cam)
                if t is None:
                    continue
                t.add(int(row[0]), row[1], row[2], (row[3], row[4], row[5]), self.footprint_of(robot))
                n += 1
        for cam, t in self.tables.items():
            if t.refit():
                self.rebuild_buckets(cam)
        self.accepted = n
        return n

    def rebuild_buckets(self, cam_id: str) -> None:
        """Refill a camera's bucket grid from the sample file with its current n̂."""
        self.tables[cam_id].rebuild_buckets(self.store.iter_chunks(cam_id), self.footprint_of)

    # ------------------------------------------------------------------------------------ ingest
    def rejections(self) -> Counter[str]:
        """Rejected samples by reason (pairing gates and table gates)."""
        return self.pairer.rejected + self.rejected

    def _table_for(self, c: Candidate) -> CameraTable | None:
        t = self.tables.get(c.cam_id)
        if t is None:
            if self.cfg.cameras and c.cam_id not in self.cfg.cameras:
                self.rejected["unknown_camera"] += 1
                return None
            if len(self.tables) >= self.cfg.max_cameras:
                self.rejected["too_many_cameras"] += 1
                return None
            t = CameraTable(c.cam_id, c.width, c.height, self.cfg.table)
            self.tables[c.cam_id] = t
            self.store.set_camera(c.cam_id, c.width, c.height)
        elif (t.width, t.height) != (c.width, c.height):
            self.rejected["image_size_changed"] += 1
            return None
        return t

    def ingest(self, messages: Iterable[Detections | PoseEstimate | Odometry]) -> list[SampleRow]:
        """Take a batch of messages; returns the accepted samples, ALL committed in one transaction."""
        cands: list[Candidate] = []
        for msg in messages:
            if isinstance(msg, PoseEstimate):
                cands.extend(self.pairer.on_pose(msg))
            elif isinstance(msg, Odometry):
                cands.extend(self.pairer.on_odometry(msg))
            elif isinstance(msg, Detections):
                if self.cfg.cameras and msg.cam_id not in self.cfg.cameras:
                    self.rejected["unknown_camera"] += 1
                    continue
                cands.extend(self.pairer.on_detections(msg))
        return self.commit(cands)

    def flush(self) -> list[SampleRow]:
        """Resolve detections still waiting for a later pose, and commit what passes."""
        return self.commit(self.pairer.flush())

    def flush_older_than(self, stamp_ns: int) -> list[SampleRow]:
        """Resolve detections stamped before `stamp_ns` that still wait for a later pose; commit what passes."""
        return self.commit(self.pairer.flush_older_than(stamp_ns))

    def commit(self, cands: Sequence[Candidate]) -> list[SampleRow]:
        """Store candidates durably and add them to their tables."""
        rows: list[SampleRow] = []
        tables: list[CameraTable] = []
        for c in cands:
            t = self._table_for(c)
            if t is None:
                continue
            gx, gy = t.shift(c.u, c.v, c.robot_x, c.robot_y, c.robot_theta, self.footprint_of(c.robot_id))
            if not all(math.isfinite(a) for a in (c.robot_x, c.robot_y, c.robot_theta, gx, gy)):
                self.rejected["non_finite_pose"] += 1
                continue
            t.note_residual(c.u, c.v, (gx, gy))
            if t.inconsistent(c.u, c.v, (gx, gy)):
                self.rejected["inconsistent_with_table"] += 1
                continue
            rows.append(
                SampleRow(
                    c.cam_id,
                    c.robot_id,
                    c.u,
                    c.v,
                    c.robot_x,
                    c.robot_y,
                    c.robot_theta,
                    c.radius_m,
                    gx,
                    gy,
                    c.stamp_ns,
                    c.pose_stamp_ns,
                    c.pose_confidence,
                    c.blob_confidence,
                )
            )
            tables.append(t)
        stored = self.store.append(rows)
        for r, t in zip(stored, tables, strict=True):
            t.add(
                r.sample_id,
                r.u,
                r.v,
                (r.robot_x, r.robot_y, r.robot_theta),
                self.footprint_of(r.robot_id),
                (r.ground_x, r.ground_y),
            )
        self.accepted += len(stored)
        return stored

    def refit_all(self) -> None:
        """Refit every table now (and rebuild the buckets of those whose n̂ turned)."""
        for cam, t in self.tables.items():
            if t.refit():
                self.rebuild_buckets(cam)

    def refit_due(self) -> list[str]:
        """Refit the tables that gathered enough new samples; returns their camera ids."""
        done = []
        for cam, t in self.tables.items():
            if t.refit_due():
                if t.refit():
                    self.rebuild_buckets(cam)
                done.append(cam)
        return done

    # ------------------------------------------------------------------------------------ lookups
    def pixel_to_ground(self, cam_id: str, u: float, v: float, method: str = "default") -> Answer:
        """Pixel of a camera → ground point; unknown for an unknown camera or outside coverage."""
        t = self.tables.get(cam_id)
        if t is None:  # learnable: a camera that has not seen the robot yet has no table either
            return Answer(False, None, None, method, f"no table for camera {cam_id!r}", learnable=True)
        return t.pixel_to_ground(u, v, method)

    def ground_to_pixel(self, cam_id: str, x: float, y: float, method: str = "default") -> Answer:
        """Ground point → pixel of a camera where the robot would appear."""
        t = self.tables.get(cam_id)
        if t is None:
            return Answer(False, None, None, method, f"no table for camera {cam_id!r}")
        return t.ground_to_pixel(x, y, method)

    def robot_to_pixel(
        self,
        cam_id: str,
        x: float,
        y: float,
        theta_rad: float,
        robot_id: str | None = None,
        method: str = "default",
    ) -> Answer:
        """Where a robot (centre x, y, heading) appears in a camera: its ground-contact pixel."""
        t = self.tables.get(cam_id)
        if t is None:
            return Answer(False, None, None, method, f"no table for camera {cam_id!r}")
        fp = self.footprint_of(robot_id) if robot_id else self.cfg.default_footprint
        return t.robot_to_pixel(x, y, theta_rad, fp, method)

    def lookup(self, req: LookupRequest) -> LookupReply:
        """Answer a bus lookup request."""
        x, y = req.point
        if req.direction == "pixel_to_ground":
            a = self.pixel_to_ground(req.cam_id, x, y, req.method)
        elif req.robot_heading_rad is not None:
            a = self.robot_to_pixel(req.cam_id, x, y, req.robot_heading_rad, req.robot_id, req.method)
        else:
            a = self.ground_to_pixel(req.cam_id, x, y, req.method)
        table = self.tables.get(req.cam_id)
        seen = req.direction == "ground_to_pixel" and table is not None and table.seen_near(x, y)
        learnable = a.learnable and not a.known
        seen_near = ()
        if learnable and table is not None and req.direction == "pixel_to_ground":
            seen_near = table.seen_near_pixel(x, y)
        err_est = None
        if table is not None:
            pixel = req.point if req.direction == "pixel_to_ground" else a.point
            err_est = None if pixel is None else table.error.at(*pixel)
        return LookupReply(
            stamp_ns=req.stamp_ns,
            cam_id=req.cam_id,
            direction=req.direction,
            query=req.point,
            known=a.known,
            point=a.point,
            uncertainty=a.uncertainty,
            method=a.method,
            reason=a.reason,
            provisional=a.provisional,
            learnable=learnable,
            seen=seen,
            seen_near=seen_near,
            err_est_m=err_est,
        )

    def locate(self, x: float, y: float) -> list[Sighting]:
        """Which cameras see a ground point, and at which pixel."""
        out = []
        for cam, t in sorted(self.tables.items()):
            a = t.ground_to_pixel(x, y)
            if a.known and a.point is not None:
                out.append(Sighting(cam, a.point, float(a.uncertainty or 0.0), a.method))
        return out

    def fuse(self, observations: dict[str, tuple[float, float]], pixel_sigma: float = 1.0) -> Answer:
        """One target seen by several cameras (cam → its contact pixel) → one ground point.

        Inverse-covariance weighting (`fuse_covariances`) where every camera has a fitted model, else the
        scalar inverse-variance weighting of the answers' uncertainties (`fuse_answers`).
        """
        answers: list[Answer] = []
        covs: list[np.ndarray | None] = []
        for cam, (u, v) in sorted(observations.items()):
            t = self.tables.get(cam)
            if t is None:
                continue
            a, cov = t.pixel_to_ground_cov(u, v, pixel_sigma)
            if a.known:
                answers.append(a)
                covs.append(cov)
        if answers and all(c is not None for c in covs):
            return fuse_covariances(answers, covs)  # type: ignore[arg-type]
        return fuse_answers(answers)

    # ------------------------------------------------------------------------------------ coverage
    def coverage(self, cam_id: str, stamp_ns: int) -> Coverage | None:
        """A camera's coverage message (None for an unknown camera)."""
        t = self.tables.get(cam_id)
        if t is None:
            return None
        cols, rows, q = t.coverage_grid()
        return Coverage(
            stamp_ns=stamp_ns,
            cam_id=cam_id,
            width=t.width,
            height=t.height,
            cell_px=t.cfg.coverage_cell_px,
            cols=cols,
            rows=rows,
            quality=tuple(float(a) for a in q),
            samples=t.samples,
            covered_frac=float(np.mean(q > 0)),
            err_est_m=t.coverage_errors(),
            err_est_m_median=t.error.overall(),
        )


def fuse_answers(answers: Sequence[Answer]) -> Answer:
    """Inverse-variance weighted mean of ground answers: x = Σ x_i/σ_i² / Σ 1/σ_i², σ = (Σ 1/σ_i²)^-1/2."""
    if not answers:
        return Answer(False, None, None, "fused", "no camera answers for this target")
    w = np.array([1.0 / max(a.uncertainty or 1e-3, 1e-3) ** 2 for a in answers])
    p = np.array([a.point for a in answers])
    x, y = (w[:, None] * p).sum(axis=0) / w.sum()
    return Answer(True, (float(x), float(y)), float(1.0 / math.sqrt(w.sum())), "fused")


def fuse_covariances(answers: Sequence[Answer], covs: Sequence[np.ndarray]) -> Answer:
    """Inverse-covariance weighted mean: P = (Σ C_i⁻¹)⁻¹, x = P Σ C_i⁻¹ x_i; uncertainty = √trace P (m)."""
    info = np.zeros((2, 2))
    vec = np.zeros(2)
    for a, c in zip(answers, covs, strict=True):
        ci = np.linalg.inv(c + 1e-12 * np.eye(2))
        info += ci
        vec += ci @ np.asarray(a.point)
    p = np.linalg.inv(info)
    x, y = p @ vec
    return Answer(True, (float(x), float(y)), float(math.sqrt(np.trace(p))), "fused")
