"""GNSS fusion into a nav-model filter, one epoch at a time (docs/aiding.md).

:meth:`GnssFusion.epoch` takes the belief at the epoch's start, the epoch's IMU samples and
the fixes that arrived, and returns the belief at the epoch's end. Each fix is fused at its
measurement time t_m = t_rx − ``delay_s``: the epoch is cut at t_m
(:func:`sinsd.aiding.timing.cut_epoch`), the belief predicted to t_m and updated, and the rest
of the epoch predicted. A fix whose t_m falls after the epoch waits for the next one; a fix
at the belief's own time is fused there; one before it (it arrived after its epoch closed)
is counted ``late`` and dropped.

Per fix, in order:

1. The receiver's quality checks (:class:`sinsd.aiding.checks.GnssQuality`); a fix that does
   not pass, or a receiver not yet trusted, is not fused (counted by check).
2. The position and the velocity, each a measurement with the lever arm
   (:class:`sinsd.aiding.gnss.NavGnssMeasurement`) and noise from the reported accuracies
   with floors, each gated on its own: the test ratio r = νᵀ S⁻¹ ν / (gate² · 3) of its block
   of the innovation must be ≤ 1, else it is discarded and counted ``rejected.<kind>``. When
   both pass they are fused in one 6-D update; when one fails, the other is fused alone.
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

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.aiding.checks import GnssCheckLimits, GnssQuality
from sinsd.aiding.gnss import (
    GnssNoise,
    NavGnssMeasurement,
    StackedMeasurement,
    fix_to_ned,
    innovation_test_ratio,
)
from sinsd.aiding.rest import RestLimits, at_rest
from sinsd.aiding.timing import cut_epoch, gyro_at
from sinsd.aiding.zupt import ZeroRate, ZeroVelocity
from sinsd.earth import earth_rate_ned, normal_gravity
from sinsd.filters.base import Filter
from sinsd.models.nav import DP, DV, ImuEpoch, NavModel
from sinsd.models.nav import P as POS
from sinsd.models.nav import Q as QUAT
from sinsd.models.nav import V as VEL

Array = NDArray[np.float64]

KINDS = ("position", "velocity")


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
    ("position" | "velocity" | "zupt" | "zaru"), ν (3,), the diagonal of S (3,), the test
    ratio, the NIS νᵀ S⁻¹ ν, and whether it was rejected."""

    t: float
    kind: str
    innovation: Array
    variance: Array
    test_ratio: float
    rejected: bool
    nis: float = 0.0


class GnssFusion:
    """The fusion's state between epochs (see the module docstring)."""

    def __init__(self, model: NavModel, filt: Filter, origin: tuple[float, float, float],
                 settings: AidingSettings | None = None,
                 counters: dict[str, int] | None = None,
                 quality: GnssQuality | None = None) -> None:
        self.model, self.filter, self.origin = model, filt, origin
        self.settings = s = settings or AidingSettings()
        self.counters: dict[str, int] = {} if counters is None else counters
        for k in ("received", "late", "not_trusted", "zupt", "zaru",
                  *(f"{a}.{b}" for a in ("fused", "rejected", "reset") for b in KINDS)):
            self.counters.setdefault(k, 0)
        # The receiver's checks may have run before the filter started (and earned trust).
        self.quality = quality or GnssQuality(s.checks, Prefixed(self.counters, "check."))
        self._w_ie = earth_rate_ned(model.params.lat0_rad)
        self._g = float(normal_gravity(model.params.lat0_rad, model.params.h0_m))
        self._pending: list = []
        self._rejecting_since: dict[str, float | None] = dict.fromkeys(KINDS)
        self.last_fused_t: float | None = None  # measurement time of the last fused fix
        self.innovations: list[Innovation] = []  # of the last epoch
        sensor = model.params.sensor
        self._noise_sd = (float(np.max(sensor.accel_noise_sd)), float(np.max(
            sensor.gyro_noise_sd)), model.params.sample_rate_hz)

    # ------------------------------------------------------------------ epochs
    def offer(self, fixes: list) -> None:
        """Fixes received (arrival order); fused by the epochs their measurement times fall in."""
        self.counters["received"] += len(fixes)
        self._pending.extend(fixes)

    def epoch(self, belief: object, u: ImuEpoch, *, rng: np.random.Generator | None = None
              ) -> object:
        """``belief`` at ``u.t0`` → the belief at ``u.t[-1]``, fusing the pending fixes whose
        measurement times fall inside the epoch (module docstring)."""
        self.innovations = []
        d = self.settings.delay_s
        t_end = float(u.t[-1])
        due, keep = [], []
        for f in self._pending:
            t_m = f.t_s - d
            if t_m < u.t0 - 1e-9:
                self.counters["late"] += 1
            elif t_m <= t_end:
                due.append((t_m, f))
            else:
                keep.append(f)
        self._pending = keep
        due.sort(key=lambda p: p[0])
        kind = self.model.params.sample_kind
        rest: ImuEpoch | None = u
        last_fix = None
        for t_m, fix in due:
            if rest is not None and rest.t0 < t_m < rest.t[-1]:
                part, rest = cut_epoch(rest, t_m, kind)
                belief = self.filter.predict(belief, part.duration, u=part, rng=rng)
                gyro = part.gyro[-1]
            elif rest is not None and t_m >= rest.t[-1]:
                belief = self.filter.predict(belief, rest.duration, u=rest, rng=rng)
                gyro, rest = rest.gyro[-1], None
            else:  # at the time the belief is already at
                gyro = gyro_at(u, t_m)
            belief = self._fuse(belief, fix, t_m, gyro, rng)
            last_fix = fix
        if rest is not None:
            belief = self.filter.predict(belief, rest.duration, u=rest, rng=rng)
        if self.settings.zero_velocity:
            belief = self._rest(belief, u, last_fix, rng)
        return belief

    # ------------------------------------------------------------------ one fix
    def _fuse(self, belief: object, fix, t_m: float, gyro: Array, rng) -> object:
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
        parts = [(kind, y, R, gate, NavGnssMeasurement(kind, ell, gyro, self._w_ie))
                 for kind, y, R, gate in (("position", y_p, R_p, s.position_gate_sd),
                                          ("velocity", y_v, R_v, s.velocity_gate_sd))
                 if np.all(np.isfinite(y))]
        if len(parts) == 2:
            joint = self._joint(belief, parts, t_m, rng)
            if joint is not None:
                return joint
        for kind, y, R, gate, h in parts:
            nb, d = self.filter.update(belief, y, R, rng=rng, measurement=h)
            r = innovation_test_ratio(d.innovation, d.innovation_cov, gate)
            rejected = r > 1.0
            self.innovations.append(Innovation(t_m, kind, d.innovation,
                                               np.diag(d.innovation_cov).copy(), r, rejected,
                                               float(d.nis)))
            if not rejected:
                belief = nb
                c[f"fused.{kind}"] += 1
                self._rejecting_since[kind] = None
                if kind == "position":
                    self.last_fused_t = t_m
                continue
            c[f"rejected.{kind}"] += 1
            since = self._rejecting_since[kind]
            if since is None:
                self._rejecting_since[kind] = t_m
            elif t_m - since >= s.reset_after_s:
                belief = self._reset(belief, kind, y, R, h, rng)
                c[f"reset.{kind}"] += 1
                self._rejecting_since[kind] = None
                if kind == "position":
                    self.last_fused_t = t_m
        return belief

    def _joint(self, belief: object, parts: list, t_m: float, rng) -> object | None:
        """Position and velocity in one update when both pass their gates (each gated on its
        own block of the joint innovation covariance), else None: the caller then updates
        with each in turn, so a rejected one does not hold back the other."""
        ys = np.concatenate([p[1] for p in parts])
        Rj = np.zeros((6, 6))
        Rj[:3, :3], Rj[3:, 3:] = parts[0][2], parts[1][2]
        h = StackedMeasurement(tuple(p[4] for p in parts))
        nb, d = self.filter.update(belief, ys, Rj, rng=rng, measurement=h)
        recs = []
        for i, (kind, _, _, gate, _) in enumerate(parts):
            sl = slice(3 * i, 3 * i + 3)
            nu, S = d.innovation[sl], d.innovation_cov[sl, sl]
            r = innovation_test_ratio(nu, S, gate)
            if r > 1.0:
                return None
            recs.append(Innovation(t_m, kind, nu.copy(), np.diag(S).copy(), r, False,
                                   float(nu @ np.linalg.solve(S, nu))))
        self.innovations.extend(recs)
        for kind, *_ in parts:
            self.counters[f"fused.{kind}"] += 1
            self._rejecting_since[kind] = None
        self.last_fused_t = t_m
        return nb

    def _reset(self, belief: object, kind: str, y: Array, R: Array, h: NavGnssMeasurement,
               rng) -> object:
        """The belief with its position (or velocity) set to what the fix says (the state's
        prediction moved by the innovation), that block's covariance the fix's NED covariance
        in the body-frame tangent, Cᵀ R C with C = C(q), and its cross-covariances zero."""
        x, P = self.filter.mean_cov(belief)
        x = x.copy()
        P = P.copy()
        blk, sl = (DP, POS) if kind == "position" else (DV, VEL)
        x[sl] += y - h.observe(x)
        C = quat.dcm(x[QUAT])
        P[blk, :] = 0.0
        P[:, blk] = 0.0
        P[blk, blk] = C.T @ R @ C
        return self.filter.initialize(x, P, rng=rng)

    # ------------------------------------------------------------------ rest
    def _rest(self, belief: object, u: ImuEpoch, fix, rng) -> object:
        sa, sg, f_ref = self._noise_sd
        rate = (u.t.size - 1) / max(float(u.t[-1] - u.t[0]), 1e-9) if u.t.size > 1 else f_ref
        k = math.sqrt(rate / f_ref)  # per-sample SD at this rate from the table's
        speed = None
        if fix is not None:
            v = np.asarray(fix.velocity_ned_mps, float)
            speed = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else None
        if not at_rest(u.gyro, u.accel, gravity=self._g, accel_noise_sd=sa * k,
                       gyro_noise_sd=sg * k, speed_mps=speed, limits=self.settings.rest):
            return belief
        t = float(u.t[-1])
        zv = self.settings.zupt_velocity_sd
        belief = self._pseudo(belief, "zupt", t, np.zeros(3), np.eye(3) * zv**2,
                              ZeroVelocity(), rng)
        R = np.eye(3) * (sg * k) ** 2 / u.t.size
        return self._pseudo(belief, "zaru", t, u.gyro.mean(axis=0), R, ZeroRate(self._w_ie), rng)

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
