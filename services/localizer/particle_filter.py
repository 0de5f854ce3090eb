"""The sonar particle filter (Monte Carlo localization on a prior map), step by step as published:

    drift     move every particle by the odometry delta since the last update (in its own frame, with noise)
    update    ray-cast the 8 front sonars from each particle and score each beam's range difference with a
              1-D Gaussian kernel look-up table, summed over the beams
    estimate  probability-weighted mean of the particles within radius R of the most probable one
    resample  roulette wheel for 96 % of the particles, 4 % redistributed uniformly over free space
    diffuse   independent normal noise on x, y, θ

`profile="paper"` is exactly that. Switches (each in `FilterConfig`) replace single steps with better
variants: the AMCL beam mixture (hit / short / max / random) multiplied over beams, systematic (low-variance)
resampling, augmented-MCL recovery (w_slow / w_fast) instead of the fixed 4 %, a KLD-adaptive particle count.
Updates gated by distance / angle travelled live one level up, in `localizer.py`.

One algorithm, read top to bottom: `FilterConfig` (every switch documented where it is declared, most of the
file's length), then the steps in the order above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from services.localizer.bodies import BodyCaster
from services.localizer.freespace import FreeSpace
from services.localizer.raycast import Caster

TWO_PI = 2 * math.pi


class FilterConfig(BaseModel):
    """Every parameter of the filter; `PROFILES` holds the named sets."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    n_particles: int = Field(default=1000, ge=10, le=1_000_000, description="particles (with kld: the most)")
    # Perception.
    caster: Literal["table", "exact"] = Field(
        default="table", description="expected ranges from a precomputed range table, or exact ray casting"
    )
    table_res_m: float = Field(
        default=0.05, gt=0, description="range table cell size", json_schema_extra={"unit": "m"}
    )
    table_n_theta: int = Field(default=256, ge=8, description="a power of two is fastest")
    sonar_cone: bool = Field(default=False, description="range = nearest echo in the robot model's beam cone")
    cone_rays: int = Field(default=7, ge=1, description="rays fanned across the cone (exact caster)")
    max_incidence_rad: float | None = Field(
        default=None,
        gt=0,
        description="walls met more obliquely reflect the ping away (specular); None = off",
        json_schema_extra={"unit": "rad"},
    )
    beam_model: Literal["kernel_sum", "mixture"] = Field(
        default="kernel_sum",
        description="sum of per-beam Gaussian kernels (the method's), or AMCL's beam mixture (z_hit, z_short, "
        "z_max, z_rand), a product over beams",
    )
    kernel_sigma_m: float = Field(
        default=0.15,
        gt=0,
        description="Gaussian kernel width (both models' hit term)",
        json_schema_extra={"unit": "m"},
    )
    z_hit: float = Field(
        default=0.75, ge=0, description="mixture: weight of the measurement near the expected range"
    )
    z_short: float = Field(
        default=0.1, ge=0, description="mixture: weight of an unexpected obstacle short of the expected range"
    )
    z_max: float = Field(default=0.05, ge=0, description="mixture: weight of a max-range reading")
    z_rand: float = Field(default=0.1, ge=0, description="mixture: weight of a uniformly random reading")
    lambda_short_per_m: float = Field(
        default=0.5,
        gt=0,
        description="mixture: decay of the short-reading exponential",
        json_schema_extra={"unit": "1/m"},
    )
    beam_exponent: float = Field(default=1.0, gt=0, description="tempering of the product over beams")
    # Resampling and recovery.
    resampler: Literal["roulette", "systematic"] = Field(
        default="roulette", description="roulette wheel (the method's), or low-variance systematic resampling"
    )
    recovery: Literal["fixed", "augmented"] = Field(
        default="fixed",
        description="a fixed share (random_frac) redistributed uniformly, or augmented MCL's share from "
        "w_slow / w_fast",
    )
    random_frac: float = Field(default=0.04, ge=0, le=1, description="fixed share redistributed uniformly")
    alpha_slow: float = Field(
        default=0.01,
        gt=0,
        le=1,
        description="augmented MCL: rate of the long-term mean beam likelihood w_slow",
    )
    alpha_fast: float = Field(
        default=0.2,
        gt=0,
        le=1,
        description="augmented MCL: rate of the short-term mean beam likelihood w_fast",
    )
    random_frac_max: float = Field(
        default=0.3, ge=0, le=1, description="augmented MCL: the most redistributed at once"
    )
    kld: bool = Field(default=False, description="KLD-adaptive particle count (n_particles is the most)")
    kld_epsilon: float = Field(
        default=0.05, gt=0, description="KLD: bound on the error of the sampled distribution"
    )
    kld_z: float = Field(default=2.33, gt=0, description="upper 1 − δ quantile of N(0, 1); δ = 0.01")
    kld_bin_xy_m: float = Field(
        default=0.25, gt=0, description="KLD: histogram bin size in x and y", json_schema_extra={"unit": "m"}
    )
    kld_bin_theta_rad: float = Field(
        default=math.radians(15),
        gt=0,
        description="KLD: histogram bin size in heading",
        json_schema_extra={"unit": "rad"},
    )
    kld_n_min: int = Field(default=200, ge=10, description="KLD: the fewest particles")
    # Motion.
    drift_noise_trans_per_m: float = Field(
        default=0.1, ge=0, description="σ of translation per m travelled", json_schema_extra={"unit": "m/m"}
    )
    drift_noise_rot_per_rad: float = Field(
        default=0.1, ge=0, description="σ of rotation per rad turned", json_schema_extra={"unit": "rad/rad"}
    )
    drift_noise_rot_per_m: float = Field(
        default=0.05,
        ge=0,
        description="σ of rotation (rad) per m travelled",
        json_schema_extra={"unit": "rad/m"},
    )
    diffuse_sigma_xy_m: float = Field(
        default=0.02,
        ge=0,
        description="diffuse: σ of the normal noise on x and y after resampling",
        json_schema_extra={"unit": "m"},
    )
    diffuse_sigma_theta_rad: float = Field(
        default=0.02,
        ge=0,
        description="diffuse: σ of the normal noise on the heading after resampling",
        json_schema_extra={"unit": "rad"},
    )
    # Free space and the estimate.
    free_clearance_m: float = Field(
        default=0.0,
        ge=0,
        description="uniform samples keep this far from walls",
        json_schema_extra={"unit": "m"},
    )
    estimate_radius_m: float = Field(
        default=0.5,
        gt=0,
        description="the estimate is the weighted mean of the particles within this of its centre",
        json_schema_extra={"unit": "m"},
    )
    estimate_centre: Literal["best_particle", "heaviest_cell"] = Field(
        default="best_particle",
        description="centre the estimate on the most probable particle (the method's), or on the most "
        "probable particle of the heaviest estimate_radius_m cell (one lucky particle is not a mode)",
    )
    # Around the filter (localizer.py): when to update, convergence, kidnap handling.
    sonar_set: Literal["front", "all"] = Field(
        default="front", description="the 8 front sonars (the method's), or the rear ring as well"
    )
    min_beams_per_update: int | None = Field(
        default=None,
        ge=1,
        le=32,
        description="fresh beams that make an update; None = every sonar of the set heard in 2 s (>= 8)",
    )
    sonar_cycle_s: float | None = Field(
        default=None,
        gt=0,
        description="firing interval per array (ARCOS 40 ms): date readings within a SIP",
        json_schema_extra={"unit": "s"},
    )
    gate_distance_m: float = Field(
        default=0.0,
        ge=0,
        description="update only after this much travel (or ...)",
        json_schema_extra={"unit": "m"},
    )
    gate_angle_rad: float = Field(
        default=0.0,
        ge=0,
        description="... this much turning); 0 and 0 = every time",
        json_schema_extra={"unit": "rad"},
    )
    fit_tol_m: float = Field(
        default=0.3,
        gt=0,
        description="a beam agrees with the estimate within this",
        json_schema_extra={"unit": "m"},
    )
    fit_ema_alpha: float = Field(
        default=0.3,
        gt=0,
        le=1,
        description="rate of the fit's moving average (the share of beams agreeing with the estimate)",
    )
    converge_confidence: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="converged at this confidence (estimate mass × fit) or more, with a tight cloud",
    )
    converge_hold_updates: int = Field(default=1, ge=1, description="updates the confidence must hold first")
    lose_confidence: float = Field(
        default=0.25, ge=0, le=1, description="no longer converged below this confidence (hysteresis)"
    )
    converge_max_std_xy_m: float = Field(
        default=0.25,
        gt=0,
        description="converged only with the estimate's x and y σ at most this",
        json_schema_extra={"unit": "m"},
    )
    converge_max_std_theta_rad: float = Field(
        default=0.25,
        gt=0,
        description="converged only with the estimate's heading σ at most this",
        json_schema_extra={"unit": "rad"},
    )
    lose_jump_m: float | None = Field(
        default=None,
        gt=0,
        description="the flag drops when the estimate lands this far from where odometry carried it "
        "(another mode took over); None = off",
        json_schema_extra={"unit": "m"},
    )
    relocalize_lost_updates: int = Field(
        default=0, ge=0, description="re-spread after this many poor fits; 0 = off"
    )
    relocalize_fit: float = Field(
        default=0.6, ge=0, le=1, description="a fit (beam agreement EMA) below is poor"
    )
    relocalize_random_frac: float = Field(default=0.5, ge=0, le=1, description="share re-spread uniformly")
    # The ambiguity test behind the converged flag (ambiguity.py).
    ambiguity_test: bool = Field(default=False, description="converge only ahead of the map's mirror poses")
    ambiguity_history_updates: int = Field(default=25, ge=1, description="updates of beams kept (history)")
    ambiguity_exclusion_m: float = Field(
        default=1.0, gt=0, description="a rival pose is this far off ...", json_schema_extra={"unit": "m"}
    )
    ambiguity_exclusion_rad: float = Field(
        default=0.8, gt=0, description="... or turned this far", json_schema_extra={"unit": "rad"}
    )
    ambiguity_candidates: int = Field(default=5, ge=1, description="best rivals refined on offsets")
    ambiguity_margin: float = Field(
        default=0.05, ge=0, le=1, description="history fit the estimate must lead every rival by"
    )
    ambiguity_replace_margin: float = Field(
        default=0.05, ge=0, le=1, description="a rival leading by this takes over part of the belief"
    )
    ambiguity_replace_margin_converged: float = Field(
        default=0.05, ge=0, le=1, description="... while the flag is up: and clears it"
    )
    ambiguity_converged_checks: int = Field(
        default=1,
        ge=1,
        description="... on this many tests in a row (a crowd in sonar view gives a right pose's image a "
        "chance lead that comes and goes; a wrong mode's rival keeps leading)",
    )
    ambiguity_min_votes: int = Field(
        default=2, ge=2, description="corners a symmetry must carry onto corners"
    )
    ambiguity_check_every: int = Field(
        default=4, ge=1, description="updates between tests (and at converging)"
    )
    ambiguity_min_history: int = Field(default=10, ge=1, description="updates of history before converging")
    ambiguity_replace_frac: float = Field(default=0.5, ge=0, le=1, description="share moved to the rival")
    # The other robots (bodies.py).
    other_robots: bool = Field(
        default=False,
        description="the other robots' converged published poses are round bodies the sonar can see",
    )
    other_robot_radius_m: float | None = Field(
        default=None,
        gt=0,
        description="their radius; None = this robot model's (a fleet of one type)",
        json_schema_extra={"unit": "m"},
    )
    other_robot_max_age_s: float = Field(
        default=0.5,
        gt=0,
        description="a published pose older than this (by stamp) is not used",
        json_schema_extra={"unit": "s"},
    )
    link_loss_s: float = Field(
        default=1.0, gt=0, description="odometry gap treated as link loss", json_schema_extra={"unit": "s"}
    )
    reappear_random_frac: float = Field(default=0.5, ge=0, le=1, description="share re-spread after a loss")
    reappear_sigma_xy_m: float = Field(
        default=0.3,
        ge=0,
        description="after a link loss: σ of the blur of every particle in x and y",
        json_schema_extra={"unit": "m"},
    )
    reappear_sigma_theta_rad: float = Field(
        default=0.3,
        ge=0,
        description="after a link loss: σ of the blur of every particle's heading",
        json_schema_extra={"unit": "rad"},
    )
    max_speed_mps: float = Field(
        default=2.2,
        gt=0,
        description="odometry faster than this is a jump/reset",
        json_schema_extra={"unit": "m/s"},
    )
    max_turn_radps: float = Field(
        default=8.8,
        gt=0,
        description="odometry turning faster than this is a jump/reset",
        json_schema_extra={"unit": "rad/s"},
    )


PROFILES: dict[str, dict[str, object]] = {
    "paper": {},
    # Best measured (services/localizer/README.md has each switch's effect on the simulator).
    "default": {
        "n_particles": 3000,
        "sonar_set": "all",
        "sonar_cone": True,
        "max_incidence_rad": 0.87,
        "sonar_cycle_s": 0.04,
        "beam_model": "mixture",
        "beam_exponent": 0.3,
        "resampler": "systematic",
        "recovery": "augmented",
        "relocalize_lost_updates": 15,
        "relocalize_fit": 0.45,
        "free_clearance_m": 0.15,
        "converge_hold_updates": 3,
        "ambiguity_test": True,
        "ambiguity_replace_margin_converged": 0.1,
        "estimate_centre": "heaviest_cell",
        "lose_jump_m": 0.5,
        "ambiguity_converged_checks": 2,
        "other_robots": True,
    },
}


def profile_config(profile: str, **overrides: object) -> FilterConfig:
    """The named profile's configuration with field overrides applied."""
    if profile not in PROFILES:
        raise ValueError(f"unknown localizer profile {profile!r} (known: {', '.join(PROFILES)})")
    return FilterConfig(**{**PROFILES[profile], **overrides})


@dataclass(frozen=True)
class Estimate:
    """The filter's pose estimate and how much of the belief supports it."""

    x_m: float
    y_m: float
    theta_rad: float
    covariance: np.ndarray  # 3 x 3 over (x, y, θ)
    mass: float  # probability within estimate_radius_m of the most probable particle


def wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    a = np.asarray(angle_rad)
    return a - TWO_PI * np.floor((a + math.pi) * (1.0 / TWO_PI))  # 5x faster than % on floats


def gaussian_kernel_lut(sigma_m: float, step_m: float, max_m: float) -> np.ndarray:
    """The 1-D Gaussian kernel exp(−d² / 2σ²) tabulated at d = 0, step, 2·step, … up to max_m."""
    d = step_m * np.arange(int(math.ceil(max_m / step_m)) + 1)
    return np.exp(-0.5 * (d / sigma_m) ** 2)


class ParticleFilter:
    """Particles (x m, y m, θ rad) with weights, on one map's free space, with one ray caster."""

    def __init__(
        self,
        config: FilterConfig,
        free_space: FreeSpace,
        caster: Caster,
        rng: np.random.Generator,
        body_caster: BodyCaster | None = None,
    ):
        self.config = config
        self.free_space = free_space
        self.caster = caster
        self.body_caster = body_caster
        self.rng = rng
        self.max_range_m = caster.max_range_m
        # The 1-D Gaussian kernel per millimetre of range difference, and the mixture's hit term from it.
        self.kernel_lut = gaussian_kernel_lut(config.kernel_sigma_m, 0.001, self.max_range_m + 0.002)
        self.hit_lut = config.z_hit * self.kernel_lut / (config.kernel_sigma_m * math.sqrt(TWO_PI))
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.last_beam_likelihood = 0.0  # mean per-beam likelihood of the last update
        self.initialize_uniform()

    @property
    def n(self) -> int:
        """Current number of particles."""
        return len(self.particles)

    def initialize_uniform(self) -> None:
        """Uniform belief over free space and heading (global localization)."""
        self.particles = self.free_space.sample(self.rng, self.config.n_particles)
        self.weights = np.full(self.n, 1.0 / self.n)
        self.w_slow = self.w_fast = 0.0

    def initialize_at(
        self, x_m: float, y_m: float, theta_rad: float, sigma_xy_m: float, sigma_theta_rad: float
    ):
        """Gaussian belief around a known pose."""
        n = self.config.n_particles
        self.particles = np.column_stack(
            [
                self.rng.normal(x_m, sigma_xy_m, n),
                self.rng.normal(y_m, sigma_xy_m, n),
                wrap(self.rng.normal(theta_rad, sigma_theta_rad, n)),
            ]
        )
        self.weights = np.full(n, 1.0 / n)

    def scatter(self, random_frac: float, sigma_xy_m: float, sigma_theta_rad: float) -> None:
        """Widen the belief after the robot may have moved unseen: blur every particle, re-spread a share."""
        n = self.n
        self.particles[:, :2] += self.rng.normal(0.0, sigma_xy_m, (n, 2))
        self.particles[:, 2] = wrap(self.particles[:, 2] + self.rng.normal(0.0, sigma_theta_rad, n))
        n_random = int(round(random_frac * n))
        if n_random:
            pick = self.rng.choice(n, size=n_random, replace=False)
            self.particles[pick] = self.free_space.sample(self.rng, n_random)
        self.weights = np.full(n, 1.0 / n)
        self.w_slow = self.w_fast = 0.0

    # ------------------------------------------------------------------------------------------- drift
    def drift(self, dx_m: float, dy_m: float, dtheta_rad: float) -> None:
        """Move each particle by the odometry delta (dx, dy in the robot frame at the previous update)."""
        c = self.config
        dist = math.hypot(dx_m, dy_m)
        sigma_t = c.drift_noise_trans_per_m * dist
        sigma_r = c.drift_noise_rot_per_rad * abs(dtheta_rad) + c.drift_noise_rot_per_m * dist
        noise = self.rng.standard_normal((3, self.n))
        ddx = dx_m + sigma_t * noise[0]
        ddy = dy_m + sigma_t * noise[1]
        dth = dtheta_rad + sigma_r * noise[2]
        th = self.particles[:, 2]
        th32 = th.astype(np.float32)  # float32 trig is ~3x faster and exact enough for a delta
        cos_t, sin_t = np.cos(th32), np.sin(th32)
        self.particles[:, 0] += cos_t * ddx - sin_t * ddy
        self.particles[:, 1] += sin_t * ddx + cos_t * ddy
        self.particles[:, 2] = wrap(th + dth)

    # ------------------------------------------------------------------------------------------ update
    def expected_ranges(
        self, poses: np.ndarray, mounts: np.ndarray, bodies: np.ndarray | None = None
    ) -> np.ndarray:
        """Ray-cast ranges in metres (P, B) for poses (P, 3) and sonar mounting poses (B, 3), robot frame;
        the nearer of the map and the known round `bodies` (K, 3: x, y, radius m) when given."""
        expected = self.caster.cast_poses(poses, mounts)
        if self._has_bodies(bodies):
            expected = np.minimum(expected, self.body_caster.cast_poses(poses, mounts, bodies))
        return expected

    def update(self, mounts: np.ndarray, ranges_m: np.ndarray, bodies: np.ndarray | None = None) -> float:
        """Weight particles by the sonar readings (the map's ranges, or a known body's where nearer); returns
        the mean per-beam likelihood (for recovery).

        Ranges are compared in whole millimetres, so |measured − expected| indexes the kernel table directly.
        """
        expected_mm = self.caster.cast_poses_mm(self.particles, mounts)
        if self._has_bodies(bodies):
            expected_mm = np.minimum(
                expected_mm, self.body_caster.cast_poses_mm(self.particles, mounts, bodies)
            )
        measured_mm = np.rint(np.clip(ranges_m, 0.0, self.max_range_m) * 1000.0).astype(np.int32)
        diff_mm = expected_mm.astype(np.int32)
        diff_mm -= measured_mm
        np.abs(diff_mm, out=diff_mm)
        if self.config.beam_model == "kernel_sum":
            raw, per_beam = self._kernel_sum(diff_mm)
        else:
            raw, per_beam = self._mixture(diff_mm, expected_mm, measured_mm)
        raw = np.where(self.free_space.contains(self.particles[:, 0], self.particles[:, 1]), raw, 0.0)
        total = raw.sum()
        if not np.isfinite(total) or total <= 0:
            self.weights = np.full(self.n, 1.0 / self.n)  # no particle explains the readings
        else:
            self.weights = raw / total
        self.last_beam_likelihood = float(per_beam)
        return self.last_beam_likelihood

    def _has_bodies(self, bodies: np.ndarray | None) -> bool:
        return self.body_caster is not None and bodies is not None and len(bodies) > 0

    def _kernel_sum(self, diff_mm: np.ndarray) -> tuple[np.ndarray, float]:
        """Paper: Σ over beams of the kernel LUT at |measured − expected|."""
        score = np.take(self.kernel_lut, diff_mm).sum(axis=1)
        return score, float(score.mean() / max(1, diff_mm.shape[1]))

    def _mixture(
        self, diff_mm: np.ndarray, expected_mm: np.ndarray, measured_mm: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """AMCL beam model: z_hit·N(z; ẑ, σ) + z_short·λe^(−λz) [z < ẑ] + z_max·[z = max] + z_rand/max, ∏ beams."""
        c = self.config
        z_m = measured_mm * 0.001
        short_term = c.z_short * c.lambda_short_per_m * np.exp(-c.lambda_short_per_m * z_m)  # per beam
        at_max = np.where(measured_mm >= round(self.max_range_m * 1000) - 1, c.z_max, 0.0)  # per beam
        p = np.take(self.hit_lut, diff_mm) + (at_max + c.z_rand / self.max_range_m)
        p += np.where(measured_mm < expected_mm, short_term, 0.0)
        log_p = np.log(p)
        total = log_p.sum(axis=1) * c.beam_exponent
        raw = np.exp(total - total.max())
        per_beam = np.exp(log_p.mean(axis=1))  # geometric mean: independent of the number of beams
        return raw, float(per_beam.mean())

    # ---------------------------------------------------------------------------------------- estimate
    def estimate(self) -> Estimate:
        """Probability-weighted mean of the particles within estimate_radius_m of the centre: the most probable
        particle, or (estimate_centre = heaviest_cell) the most probable one of the heaviest cell."""
        best = self.particles[self._centre_index()]
        d2 = (self.particles[:, 0] - best[0]) ** 2 + (self.particles[:, 1] - best[1]) ** 2
        near = d2 <= self.config.estimate_radius_m**2
        p, w = np.compress(near, self.particles, axis=0), np.compress(near, self.weights)
        mass = float(w.sum())
        w = w / mass if mass > 0 else np.full(len(w), 1.0 / len(w))
        # einsum, not @: BLAS threads on these thin products cost far more than they save on a busy machine.
        x, y = float(np.einsum("i,i", w, p[:, 0])), float(np.einsum("i,i", w, p[:, 1]))
        theta = math.atan2(
            float(np.einsum("i,i", w, np.sin(p[:, 2]))), float(np.einsum("i,i", w, np.cos(p[:, 2])))
        )
        resid = np.column_stack([p[:, 0] - x, p[:, 1] - y, wrap(p[:, 2] - theta)])
        cov = np.einsum("ni,n,nj->ij", resid, w, resid)
        return Estimate(x, y, theta, cov, min(1.0, mass))

    def _centre_index(self) -> int:
        if self.config.estimate_centre == "best_particle":
            return int(np.argmax(self.weights))
        cell_m = self.config.estimate_radius_m
        ix = np.floor(self.particles[:, 0] / cell_m).astype(np.int64)
        iy = np.floor(self.particles[:, 1] / cell_m).astype(np.int64)
        cells, which = np.unique(ix * 1_000_003 + iy, return_inverse=True)
        heaviest = int(np.argmax(np.bincount(which, weights=self.weights, minlength=len(cells))))
        return int(np.argmax(np.where(which == heaviest, self.weights, -1.0)))

    # ---------------------------------------------------------------------------------------- resample
    def resample(self) -> None:
        """Draw the next particle set: resampled by weight, plus a share uniform over free space."""
        c = self.config
        n_out = self._kld_count() if c.kld else c.n_particles
        n_random = self._n_random(n_out)
        n_keep = n_out - n_random
        if c.resampler == "roulette":
            spins = np.sort(self.rng.random(n_keep))  # sorted spins: same draw, faster search
            idx = np.searchsorted(np.cumsum(self.weights), spins * self.weights.sum())
        else:
            positions = (self.rng.random() + np.arange(n_keep)) / n_keep
            idx = np.searchsorted(np.cumsum(self.weights), positions * self.weights.sum())
        idx = np.minimum(idx, self.n - 1)
        kept = np.take(self.particles, idx, axis=0)  # faster than fancy indexing
        self.particles = (
            np.concatenate([kept, self.free_space.sample(self.rng, n_random)]) if n_random else kept
        )
        self.weights = np.full(n_out, 1.0 / n_out)

    def _n_random(self, n_out: int) -> int:
        """How many particles go uniform: a fixed share, or augmented MCL's max(0, 1 − w_fast / w_slow)."""
        c = self.config
        if c.recovery == "fixed":
            return int(round(c.random_frac * n_out))
        w_avg = self.last_beam_likelihood
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = w_avg
        self.w_slow += c.alpha_slow * (w_avg - self.w_slow)
        self.w_fast += c.alpha_fast * (w_avg - self.w_fast)
        p_random = 0.0 if self.w_slow <= 0 else max(0.0, 1.0 - self.w_fast / self.w_slow)
        return int(self.rng.binomial(n_out, min(p_random, c.random_frac_max)))

    def _kld_count(self) -> int:
        """KLD sampling: particles needed so the sample's KL error stays below ε with probability 1 − δ.

        n(k) = (k − 1) / 2ε · (1 − 2/(9(k − 1)) + √(2/(9(k − 1))) · z)³ for k occupied (x, y, θ) bins,
        evaluated on a weight-proportional draw in random order; the first n with n ≥ n(k(n)) is taken.
        """
        c = self.config
        n_max = c.n_particles
        draw = self.rng.choice(self.n, size=n_max, p=self.weights)
        p = self.particles[draw]
        bins = np.column_stack(
            [
                np.floor(p[:, 0] / c.kld_bin_xy_m),
                np.floor(p[:, 1] / c.kld_bin_xy_m),
                np.floor((p[:, 2] + math.pi) / c.kld_bin_theta_rad),
            ]
        ).astype(np.int64)
        key = (bins[:, 0] * 100_003 + bins[:, 1]) * 1009 + bins[:, 2]
        _, first = np.unique(key, return_index=True)
        new_bin = np.zeros(n_max, dtype=np.int64)
        new_bin[first] = 1
        k = np.cumsum(new_bin)
        km1 = np.maximum(k - 1, 1).astype(np.float64)
        a = 2.0 / (9.0 * km1)
        needed = km1 / (2 * c.kld_epsilon) * (1 - a + np.sqrt(a) * c.kld_z) ** 3
        needed = np.where(k > 1, needed, 1.0)
        n = np.arange(1, n_max + 1)
        ok = np.nonzero(n >= np.maximum(needed, c.kld_n_min))[0]
        return int(n[ok[0]]) if len(ok) else n_max

    # ----------------------------------------------------------------------------------------- diffuse
    def diffuse(self) -> None:
        """Independent normal noise on x, y and θ of every particle."""
        c = self.config
        sigma = np.array([c.diffuse_sigma_xy_m, c.diffuse_sigma_xy_m, c.diffuse_sigma_theta_rad])
        self.particles += self.rng.standard_normal((self.n, 3)) * sigma
        self.particles[:, 2] = wrap(self.particles[:, 2])

    # -------------------------------------------------------------------------------------- one cycle
    def step(
        self,
        odom_delta: tuple[float, float, float],
        mounts: np.ndarray,
        ranges_m: np.ndarray,
        bodies: np.ndarray | None = None,
    ) -> Estimate:
        """One cycle of the method: drift, update, estimate, resample, diffuse."""
        self.drift(*odom_delta)
        self.update(mounts, ranges_m, bodies)
        est = self.estimate()
        self.resample()
        self.diffuse()
        return est
