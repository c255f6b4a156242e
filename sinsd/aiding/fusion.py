"""GNSS fusion into a filter of either model, one epoch at a time (docs/aiding.md).

:meth:`GnssFusion.epoch` takes the belief at the epoch's start, the epoch's IMU samples and
the fixes that arrived, and returns the belief at the epoch's end. Each fix is fused at its
measurement time t_m = t_rx − ``delay_s``: the epoch is cut at t_m, the belief advanced to
t_m and updated, and the rest of the epoch advanced. A fix whose t_m falls after the epoch
waits for the next one; a fix at the belief's own time is fused there; one before it (it
arrived after its epoch closed) is counted ``late`` and dropped.

How a span of the epoch advances the belief depends on the model (:class:`NavSteps`,
:class:`PaperSteps`):

- **nav** (the IMU is the input): the input :class:`~sinsd.models.nav.ImuEpoch` is cut at t_m
  (:func:`sinsd.aiding.timing.cut_epoch`) and each part predicted with its samples;
- **paper** (the epoch's mean IMU reading is the model's observation): the span
  :class:`~sinsd.aiding.timing.MeanSpan` is cut at t_m into the samples up to t_m and those
  after; each part is predicted over its duration and updated with the mean reading of its
  own samples, R = the per-sample noise / count (floored) plus the random walk's spread
  between the span's mean and the state at its end (:func:`span_mean_cov`); an epoch without
  a fix is one prediction and one update with the epoch's mean.

Per fix, in order:

1. The receiver's quality checks (:class:`sinsd.aiding.checks.GnssQuality`); a fix that does
   not pass, or a receiver not yet trusted, is not fused (counted by check).
2. The position and the velocity, each a measurement with the lever arm
   (:class:`sinsd.aiding.gnss.NavGnssMeasurement`, :class:`~sinsd.aiding.gnss.
   PaperGnssMeasurement`) and noise from the reported accuracies with floors, each gated on
   its own: the test ratio r = νᵀ S⁻¹ ν / (gate² · 3) of its block of the innovation must be
   ≤ 1, else it is discarded and counted ``rejected.<kind>``. When both pass they are fused in
   one update (6-D); when one fails, the other is fused alone. A fix whose down velocity is
   unknown (NaN: GPS_RAW_INT's ground speed and course) but whose north and east are known
   gives a 2-D horizontal velocity (``velocity_ne``, the first two rows of the velocity's
   h and H, noise from vel_acc with the floor), gated on m = 2 and counted as a velocity; the
   joint update is then 5-D.
3. After ``reset_after_s`` of continuous rejections of one kind (fix time), the position (or
   velocity) is reset to the fix: its mean set to what the fix says, its covariance to the
   fix's, its cross-covariances zeroed; counted ``reset.<kind>``.

At rest (:func:`sinsd.aiding.rest.at_rest`, with the GNSS speed when a fix is at hand) the
epoch ends with a zero-velocity and a zero-rate update (``zupt``, ``zaru``).

Counters (names under ``aiding.`` in the daemon): ``received``, ``fused.position``,
``fused.velocity``, ``rejected.position``, ``rejected.velocity``, ``reset.position``,
``reset.velocity``, ``late``, ``not_trusted``, the quality checks' ``check.*`` and ``zupt``.
Every fix received is exactly one of: fused or gated (position), not trusted / failed a check,
late, or still pending for the next epoch.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.aiding.checks import GnssCheckLimits, GnssQuality
from sinsd.aiding.gnss import (
    GnssNoise,
    NavGnssMeasurement,
    PaperGnssMeasurement,
    StackedMeasurement,
    fix_to_ned,
    innovation_test_ratio,
)
from sinsd.aiding.rest import RestLimits, at_rest
from sinsd.aiding.timing import MeanSpan, cut_epoch, gyro_at
from sinsd.aiding.zupt import PaperZeroRate, PaperZeroVelocity, ZeroRate, ZeroVelocity
from sinsd.earth import earth_rate_ned, normal_gravity
from sinsd.filters.base import Filter, StepDiagnostics
from sinsd.models.base import Measurement
from sinsd.models.nav import DP, DV, ImuEpoch, NavModel
from sinsd.models.nav import P as POS
from sinsd.models.nav import Q as QUAT
from sinsd.models.nav import V as VEL
from sinsd.models.paper import SinsModel
from sinsd.models.paper_span import SpanSinsModel
from sinsd.state import R as PAPER_R
from sinsd.state import V as PAPER_V

Array = NDArray[np.float64]

KINDS = ("position", "velocity")
DEFAULT_NOISE_RATE_HZ = 819.2  # the rate the sensor table's per-sample SDs hold at


@dataclass(frozen=True)
class AidingSettings:
    """What the fusion needs of the configuration (``gnss.*`` keys, docs/aiding.md)."""

    delay_s: float = 0.11
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise: GnssNoise = field(default_factory=GnssNoise)
    position_gate_sd: float = 5.0
    velocity_gate_sd: float = 5.0
    reset_after_s: float = 7.0
    checks: GnssCheckLimits = field(default_factory=GnssCheckLimits)
    zero_velocity: bool = True
    # Four samples suffice for the rest test's spreads: an autopilot streaming its IMU at a
    # few hertz over MAVLink gives 4–10 per 1-s epoch, and its gyro bias (hence its heading
    # at rest) is only observable through the zero-rate update.
    rest: RestLimits = field(default_factory=lambda: RestLimits(min_samples=4))
    zupt_velocity_sd: float = 0.02  # m/s


@dataclass(frozen=True, slots=True)
class Innovation:
    """One measurement's innovation record: ``t`` its measurement time (s), ``kind``
    ("position" | "velocity" | "velocity_ne" | "zupt" | "zaru"), ν (m,), the diagonal of S
    (m,) with m = 2 for ``velocity_ne`` (north, east) and 3 otherwise, the test
    ratio, the NIS νᵀ S⁻¹ ν, and whether it was rejected."""

    t: float
    kind: str
    innovation: Array
    variance: Array
    test_ratio: float
    rejected: bool
    nis: float = 0.0


class NavSteps:
    """How the fusion advances and measures a nav belief: the epoch's input is an
    :class:`~sinsd.models.nav.ImuEpoch`, cut at a fix's time and predicted part by part."""

    def __init__(self, model: NavModel) -> None:
        self.model = model
        self.w_ie = earth_rate_ned(model.params.lat0_rad)

    @staticmethod
    def bounds(u: ImuEpoch) -> tuple[float, float]:
        return float(u.t0), float(u.t[-1])

    def cut(self, u: ImuEpoch, t_m: float) -> tuple[ImuEpoch, ImuEpoch]:
        return cut_epoch(u, t_m, self.model.params.sample_kind)

    @staticmethod
    def advance(filt: Filter, belief: object, u: ImuEpoch, rng, imu_update: bool
                ) -> tuple[object, Array | None, StepDiagnostics | None]:
        """(belief at the part's end, the gyro reading there, None)."""
        return filt.predict(belief, u.duration, u=u, rng=rng), u.gyro[-1], None

    @staticmethod
    def rate_at(u: ImuEpoch, t_m: float) -> Array:
        return gyro_at(u, t_m)

    def gnss(self, kind: str, ell: Array, gyro: Array | None) -> Measurement:
        return NavGnssMeasurement(kind, ell, gyro, self.w_ie)

    @staticmethod
    def zero_velocity() -> Measurement:
        return ZeroVelocity()

    def zero_rate(self, mean_gyro: Array) -> tuple[Array, Measurement]:
        """(z, h): the mean gyro reading measures (1 + s_g) ⊙ Rᵀ ω_ie + b_g."""
        return mean_gyro, ZeroRate(self.w_ie)

    @staticmethod
    def velocity_down_var(x: Array, P: Array) -> float:
        """Variance of the NED down velocity, (C P_v Cᵀ)[2, 2] with P_v the body-frame
        tangent block, m²/s²."""
        C = quat.dcm(x[QUAT])
        return float((C @ P[DV, DV] @ C.T)[2, 2])

    @staticmethod
    def reset_block(kind: str, x: Array, R: Array) -> tuple[slice, slice, Array]:
        """(tangent block, state block, the block's covariance): the fix's NED covariance in
        the body-frame tangent, Cᵀ R C with C = C(q)."""
        C = quat.dcm(x[QUAT])
        blk, sl = (DP, POS) if kind == "position" else (DV, VEL)
        return blk, sl, C.T @ R @ C


def span_mean_cov(q_accel: float, q_gyro: float, t: Array, t_end: float) -> Array:
    """Covariance (6 × 6, diagonal; accel then gyro) of a span's mean reading about the
    reading at the span's end, under the paper model's random-walk prior on the specific force
    and the rate (PSDs ``q_accel`` (m/s²)²/s, ``q_gyro`` (rad/s)²/s). For the n sample times
    t_i (s) and τ_i = t_end − t_i,

        Var(mean_i W(t_i) − W(t_end)) = q / n² · Σ_i Σ_j min(τ_i, τ_j)
                                       = q / n² · Σ_k τ_(k) (2 (n − 1 − k) + 1)

    with τ sorted ascending (about q T / 3 for samples spread over a span T)."""
    tau = np.sort(np.maximum(t_end - np.asarray(t, float), 0.0))
    n = tau.size
    if n == 0:
        return np.zeros((6, 6))
    k = np.arange(n)
    v = float(np.dot(tau, 2 * (n - 1 - k) + 1)) / n**2
    return np.diag([q_accel * v] * 3 + [q_gyro * v] * 3)


class PaperSteps:
    """How the fusion advances and measures a paper belief: the epoch's input is a
    :class:`~sinsd.aiding.timing.MeanSpan`; each part is predicted over its duration and
    updated with its own samples' mean reading (the model's observation). The model observes
    the specific force and rate at the span's end; the reading is their mean over the span,
    so its covariance is ``obs_cov(count)`` plus :func:`span_mean_cov` (the random walk's
    spread between the two; without it a manoeuvre's change within a span is learnt as a
    sensor bias)."""

    def __init__(self, model: SinsModel, obs_cov: Callable[[int], Array]) -> None:
        self.model = model
        self.obs_cov = obs_cov

    @staticmethod
    def bounds(u: MeanSpan) -> tuple[float, float]:
        return float(u.t0), float(u.t_end)

    @staticmethod
    def cut(u: MeanSpan, t_m: float) -> tuple[MeanSpan, MeanSpan]:
        return u.cut(t_m)

    def advance(self, filt: Filter, belief: object, u: MeanSpan, rng, imu_update: bool
                ) -> tuple[object, Array | None, StepDiagnostics | None]:
        """(belief at the part's end, None, the observation update's diagnostics or None)."""
        if isinstance(self.model, SpanSinsModel):
            for piece in u.pieces(self.model.max_span_s):
                belief, _, d = self._advance_span(filt, belief, piece, rng, imu_update)
            return belief, None, d
        return self._advance_span(filt, belief, u, rng, imu_update)

    def _advance_span(self, filt: Filter, belief: object, u: MeanSpan, rng,
                      imu_update: bool) -> tuple[object, None, StepDiagnostics | None]:
        """One predict over the span and one update with its mean reading."""
        belief = filt.predict(belief, u.duration, rng=rng)
        y = u.y
        if y is None or not imu_update:
            return belief, None, None
        p = self.model.params
        if isinstance(self.model, SpanSinsModel):
            R = self.obs_cov(u.count) + self.model.reading_cov(u.t, u.t0, u.t_end)
        else:
            R = self.obs_cov(u.count) + span_mean_cov(p.q_accel, p.q_gyro, u.t, u.t_end)
        belief, d = filt.update(belief, y, R, rng=rng)
        return belief, None, d

    @staticmethod
    def rate_at(u: MeanSpan, t_m: float) -> Array | None:
        return None

    @staticmethod
    def gnss(kind: str, ell: Array, gyro: Array | None) -> Measurement:
        return PaperGnssMeasurement(kind, ell)

    @staticmethod
    def zero_velocity() -> Measurement:
        return PaperZeroVelocity()

    @staticmethod
    def zero_rate(mean_gyro: Array) -> tuple[Array, Measurement]:
        """(z, h): the body's rate relative to NED, ω = 0."""
        return np.zeros(3), PaperZeroRate()

    @staticmethod
    def velocity_down_var(x: Array, P: Array) -> float:
        """Variance of the down velocity state, m²/s²."""
        return float(P[PAPER_V, PAPER_V][2, 2])

    @staticmethod
    def reset_block(kind: str, x: Array, R: Array) -> tuple[slice, slice, Array]:
        """(block, block, R): the paper state's NED position (or velocity) takes the fix's
        covariance as it is."""
        sl = PAPER_R if kind == "position" else PAPER_V
        return sl, sl, R


class GnssFusion:
    """The fusion's state between epochs (see the module docstring).

    ``obs_cov(count)``: the paper model's observation covariance for a mean of ``count``
    samples (default ``model.obs_noise_cov``); ``noise_rate_hz``: the rate at which the
    sensor table's per-sample SDs hold (rest detection scales them to the samples' rate)."""

    def __init__(self, model: NavModel | SinsModel, filt: Filter,
                 origin: tuple[float, float, float],
                 settings: AidingSettings | None = None,
                 counters: dict[str, int] | None = None,
                 quality: GnssQuality | None = None, *,
                 obs_cov: Callable[[int], Array] | None = None,
                 noise_rate_hz: float | None = None) -> None:
        self.model, self.filter, self.origin = model, filt, origin
        self.settings = s = settings or AidingSettings()
        self.counters: dict[str, int] = {} if counters is None else counters
        for k in ("received", "late", "not_trusted", "zupt", "zaru",
                  *(f"{a}.{b}" for a in ("fused", "rejected", "reset") for b in KINDS)):
            self.counters.setdefault(k, 0)
        # The receiver's checks may have run before the filter started (and earned trust).
        self.quality = quality or GnssQuality(s.checks, Prefixed(self.counters, "check."))
        if isinstance(model, NavModel):
            self.steps: NavSteps | PaperSteps = NavSteps(model)
            rate = model.params.sample_rate_hz if noise_rate_hz is None else noise_rate_hz
        elif isinstance(model, SinsModel):
            self.steps = PaperSteps(model, obs_cov or model.obs_noise_cov)
            rate = DEFAULT_NOISE_RATE_HZ if noise_rate_hz is None else noise_rate_hz
        else:
            raise TypeError(f"GNSS fusion needs the nav or the paper model, not "
                            f"{type(model).__name__}")
        self._g = float(normal_gravity(model.params.lat0_rad, model.params.h0_m))
        self._pending: list = []
        self._rejecting_since: dict[str, float | None] = dict.fromkeys(KINDS)
        self.last_fused_t: float | None = None  # measurement time of the last fused fix
        self.innovations: list[Innovation] = []  # of the last epoch
        self.model_updates: list[StepDiagnostics] = []  # paper: the last epoch's IMU updates
        sensor = model.params.sensor
        self._noise_sd = (float(np.max(sensor.accel_noise_sd)), float(np.max(
            sensor.gyro_noise_sd)), float(rate))

    # ------------------------------------------------------------------ epochs
    def offer(self, fixes: list) -> None:
        """Fixes received (arrival order); fused by the epochs their measurement times fall in."""
        self.counters["received"] += len(fixes)
        self._pending.extend(fixes)

    def epoch(self, belief: object, u: ImuEpoch | MeanSpan, *,
              rng: np.random.Generator | None = None, imu_update: bool = True) -> object:
        """``belief`` at the epoch's start → the belief at its end (nav: ``u.t0`` →
        ``u.t[-1]``; paper: ``u.t0`` → ``u.t_end``), fusing the pending fixes whose
        measurement times fall inside the epoch (module docstring). ``imu_update`` False
        (paper): the parts are predicted only (a skipped update); the fixes are still fused."""
        self.innovations = []
        self.model_updates = []
        steps = self.steps
        d = self.settings.delay_s
        t_start, t_end = steps.bounds(u)
        due, keep = [], []
        for f in self._pending:
            t_m = f.t_s - d
            if t_m < t_start - 1e-9:
                self.counters["late"] += 1
            elif t_m <= t_end:
                due.append((t_m, f))
            else:
                keep.append(f)
        self._pending = keep
        due.sort(key=lambda p: p[0])
        rest: ImuEpoch | MeanSpan | None = u
        last_fix = None
        for t_m, fix in due:
            if rest is not None and steps.bounds(rest)[0] < t_m < steps.bounds(rest)[1]:
                part, rest = steps.cut(rest, t_m)
                belief, gyro = self._advance(belief, part, rng, imu_update)
            elif rest is not None and t_m >= steps.bounds(rest)[1]:
                belief, gyro = self._advance(belief, rest, rng, imu_update)
                rest = None
            else:  # at the time the belief is already at
                gyro = steps.rate_at(u, t_m)
            belief = self._fuse(belief, fix, t_m, gyro, rng)
            last_fix = fix
        if rest is not None:
            belief, _ = self._advance(belief, rest, rng, imu_update)
        if self.settings.zero_velocity:
            belief = self._rest(belief, u, last_fix, rng)
        return belief

    def _advance(self, belief: object, part, rng, imu_update: bool
                 ) -> tuple[object, Array | None]:
        belief, gyro, diag = self.steps.advance(self.filter, belief, part, rng, imu_update)
        if diag is not None:
            self.model_updates.append(diag)
        return belief, gyro

    # ------------------------------------------------------------------ one fix
    def _fuse(self, belief: object, fix, t_m: float, gyro: Array | None, rng) -> object:
        c = self.counters
        if not self.quality.offer(fix):
            c["not_trusted"] += 1
            return belief
        s = self.settings
        ell = np.asarray(s.lever_arm_m, float)
        y_p = fix_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m, self.origin)
        R_p = np.diag(s.noise.position_sd(fix.h_acc_m, fix.v_acc_m) ** 2)
        y_v = np.asarray(fix.velocity_ned_mps, float)
        R_v = np.diag(s.noise.velocity_sd(fix.vel_acc_mps) ** 2)
        cand = [("position", y_p, R_p, s.position_gate_sd)]
        if np.all(np.isfinite(y_v)):
            cand.append(("velocity", y_v, R_v, s.velocity_gate_sd))
        elif np.all(np.isfinite(y_v[:2])):  # ground speed and course, no vertical speed
            cand.append(("velocity_ne", y_v[:2], R_v[:2, :2], s.velocity_gate_sd))
        parts = [(kind, y, R, gate, self.steps.gnss(kind, ell, gyro))
                 for kind, y, R, gate in cand if np.all(np.isfinite(y))]
        if len(parts) == 2:
            joint = self._joint(belief, parts, t_m, rng)
            if joint is not None:
                return joint
        for kind, y, R, gate, h in parts:
            key = _counted_as(kind)
            nb, d = self.filter.update(belief, y, R, rng=rng, measurement=h)
            r = innovation_test_ratio(d.innovation, d.innovation_cov, gate)
            rejected = r > 1.0
            self.innovations.append(Innovation(t_m, kind, d.innovation,
                                               np.diag(d.innovation_cov).copy(), r, rejected,
                                               float(d.nis)))
            if not rejected:
                belief = nb
                c[f"fused.{key}"] += 1
                self._rejecting_since[key] = None
                if kind == "position":
                    self.last_fused_t = t_m
                continue
            c[f"rejected.{key}"] += 1
            since = self._rejecting_since[key]
            if since is None:
                self._rejecting_since[key] = t_m
            elif t_m - since >= s.reset_after_s:
                belief = self._reset(belief, kind, y, R, h, rng)
                c[f"reset.{key}"] += 1
                self._rejecting_since[key] = None
                if kind == "position":
                    self.last_fused_t = t_m
        return belief

    def _joint(self, belief: object, parts: list, t_m: float, rng) -> object | None:
        """Position and velocity in one update when both pass their gates (each gated on its
        own block of the joint innovation covariance), else None: the caller then updates
        with each in turn, so a rejected one does not hold back the other."""
        ys = np.concatenate([p[1] for p in parts])
        m = ys.size
        Rj = np.zeros((m, m))
        ends = np.cumsum([0] + [p[1].size for p in parts])
        blocks = [slice(int(a), int(b)) for a, b in itertools.pairwise(ends)]
        for sl, p in zip(blocks, parts, strict=True):
            Rj[sl, sl] = p[2]
        h = StackedMeasurement(tuple(p[4] for p in parts))
        nb, d = self.filter.update(belief, ys, Rj, rng=rng, measurement=h)
        recs = []
        for sl, (kind, _, _, gate, _) in zip(blocks, parts, strict=True):
            nu, S = d.innovation[sl], d.innovation_cov[sl, sl]
            r = innovation_test_ratio(nu, S, gate)
            if r > 1.0:
                return None
            recs.append(Innovation(t_m, kind, nu.copy(), np.diag(S).copy(), r, False,
                                   float(nu @ np.linalg.solve(S, nu))))
        self.innovations.extend(recs)
        for kind, *_ in parts:
            self.counters[f"fused.{_counted_as(kind)}"] += 1
            self._rejecting_since[_counted_as(kind)] = None
        self.last_fused_t = t_m
        return nb

    def _reset(self, belief: object, kind: str, y: Array, R: Array, h: Measurement,
               rng) -> object:
        """The belief with its position (or velocity) set to what the fix says (the state's
        prediction moved by the innovation), that block's covariance the fix's (nav: in the
        body-frame tangent, Cᵀ R C with C = C(q)), its cross-covariances zero. A horizontal
        velocity (``velocity_ne``) resets north and east; the down component keeps its mean
        and its current variance."""
        x, P = self.filter.mean_cov(belief)
        x = x.copy()
        P = P.copy()
        nu = y - h.observe(x)
        if kind == "velocity_ne":
            nu = np.append(nu, 0.0)
            R = np.pad(R, ((0, 1), (0, 1)))
            R[2, 2] = self.steps.velocity_down_var(x, P)
            kind = "velocity"
        blk, sl, R_blk = self.steps.reset_block(kind, x, R)
        x[sl] += nu
        P[blk, :] = 0.0
        P[:, blk] = 0.0
        P[blk, blk] = R_blk
        return self.filter.initialize(x, P, rng=rng)

    # ------------------------------------------------------------------ rest
    def _rest(self, belief: object, u: ImuEpoch | MeanSpan, fix, rng) -> object:
        if u.t.size < 2:
            return belief
        sa, sg, f_ref = self._noise_sd
        rate = (u.t.size - 1) / max(float(u.t[-1] - u.t[0]), 1e-9)
        k = math.sqrt(rate / f_ref)  # per-sample SD at this rate from the table's
        speed = None
        if fix is not None:
            v = np.asarray(fix.velocity_ned_mps, float)
            if not np.isfinite(v[2]):  # ground speed only: the horizontal speed
                v = v[:2]
            speed = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else None
        if not at_rest(u.gyro, u.accel, gravity=self._g, accel_noise_sd=sa * k,
                       gyro_noise_sd=sg * k, speed_mps=speed, limits=self.settings.rest):
            return belief
        t = self.steps.bounds(u)[1]
        zv = self.settings.zupt_velocity_sd
        belief = self._pseudo(belief, "zupt", t, np.zeros(3), np.eye(3) * zv**2,
                              self.steps.zero_velocity(), rng)
        R = np.eye(3) * (sg * k) ** 2 / u.t.size
        y, h = self.steps.zero_rate(u.gyro.mean(axis=0))
        return self._pseudo(belief, "zaru", t, y, R, h, rng)

    def _pseudo(self, belief, kind, t, y, R, h, rng):
        nb, d = self.filter.update(belief, y, R, rng=rng, measurement=h)
        r = innovation_test_ratio(d.innovation, d.innovation_cov, self.settings.velocity_gate_sd)
        rejected = r > 1.0
        self.innovations.append(Innovation(t, kind, d.innovation,
                                           np.diag(d.innovation_cov).copy(), r, rejected,
                                           float(d.nis)))
        if rejected:
            return belief
        self.counters[kind] += 1
        return nb

    def seconds_since_fused(self, t: float) -> float | None:
        """Sensor seconds from the last fused (or reset) position fix to ``t``; None if none."""
        return None if self.last_fused_t is None else t - self.last_fused_t


def _counted_as(kind: str) -> str:
    """The counter a measurement kind is counted under: a horizontal velocity as a velocity."""
    return "velocity" if kind == "velocity_ne" else kind


class Prefixed(dict):
    """A view of ``target`` that stores every key under ``prefix``."""

    def __init__(self, target: dict[str, int], prefix: str) -> None:
        super().__init__()
        self._t, self._p = target, prefix

    def __setitem__(self, k: str, v: int) -> None:
        self._t[self._p + k] = v

    def __getitem__(self, k: str) -> int:
        return self._t[self._p + k]

    def get(self, k: str, default: int | None = None) -> int | None:
        return self._t.get(self._p + k, default)

    def setdefault(self, k: str, default: int = 0) -> int:
        return self._t.setdefault(self._p + k, default)
