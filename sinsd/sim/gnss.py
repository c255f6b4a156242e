"""A simulated GNSS receiver of a truth trajectory: fixes at a rate, with noise, a receive
delay, outages and glitches (docs/scenarios.md).

Fix i is measured at t_i = i / rate and arrives at t_i + ``delay_s``; its ``t_s`` is the
arrival time, as a receiver's message stamped by the host would be (the fusion subtracts the
configured delay). The reported position is the truth's antenna position (the IMU's position
plus R ℓ) plus N(0, diag(σ_h², σ_h², σ_v²)) and the velocity the antenna's velocity plus
N(0, σ_s² I); the reported accuracies are those σ. No fix is measured inside an outage; inside
a glitch the reported position is offset by the glitch's NED vector (m) while the accuracies
still claim σ — a receiver that does not know it is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drivers.samples import GnssFix
from sinsd import quat
from sinsd.earth import ned_to_geodetic

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GnssSimSettings:
    """Rate (Hz), 1-σ noise (m, m, m/s), delay (s), lever arm (body, m), outages
    [(start, end)] and glitches [(start, end, (dN, dE, dD))], times in truth seconds."""

    rate_hz: float = 5.0
    h_sigma_m: float = 1.5
    v_sigma_m: float = 1.5
    vel_sigma_mps: float = 0.1
    delay_s: float = 0.0
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    satellites: int = 12
    outages: Sequence[tuple[float, float]] = field(default_factory=tuple)
    glitches: Sequence[tuple[float, float, tuple[float, float, float]]] = field(
        default_factory=tuple)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0 (got {self.rate_hz})")
        for a, b in self.outages:
            if not b > a:
                raise ValueError(f"an outage must end after it starts (got {a}, {b})")


class GnssSim:
    """Fixes of ``truth_at`` (a callable t (K,) → :class:`sinsd.sim.truth.Truth`) with the
    origin (lat0 deg, lon0 deg, h0 m); noise from ``rng``."""

    def __init__(self, truth_at: Callable, origin: tuple[float, float, float],
                 rng: np.random.Generator, settings: GnssSimSettings | None = None) -> None:
        self.truth_at, self.origin, self.rng = truth_at, origin, rng
        self.settings = settings or GnssSimSettings()
        self._next = 0

    def in_outage(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.settings.outages)

    def glitch(self, t: float) -> Array:
        off = np.zeros(3)
        for a, b, d in self.settings.glitches:
            if a <= t < b:
                off += np.asarray(d, float)
        return off

    def fixes_until(self, t_arrival_end: float) -> list[GnssFix]:
        """The fixes arriving before ``t_arrival_end`` not returned before, in order."""
        s = self.settings
        out: list[GnssFix] = []
        while True:
            t_m = self._next / s.rate_hz
            if t_m + s.delay_s >= t_arrival_end:
                return out
            self._next += 1
            noise = self.rng.standard_normal(6)  # drawn for every epoch: outages keep the stream
            if self.in_outage(t_m):
                continue
            out.append(self._fix(t_m, noise))

    def _fix(self, t_m: float, noise: Array) -> GnssFix:
        s = self.settings
        tr = self.truth_at(np.array([t_m]))
        R = quat.dcm(tr.q[0])
        ell = np.asarray(s.lever_arm_m, float)
        w_eb = tr.w_ib_b[0]  # the Earth-rate part of ω × ℓ is below 1e-4 m/s for ℓ < 1 m
        r = tr.r_ned[0] + R @ ell + noise[:3] * [s.h_sigma_m, s.h_sigma_m, s.v_sigma_m]
        r = r + self.glitch(t_m)
        v = tr.v_ned[0] + R @ np.cross(w_eb, ell) + noise[3:] * s.vel_sigma_mps
        lat0, lon0, h0 = self.origin
        lat, lon, h = ned_to_geodetic(r, math.radians(lat0), math.radians(lon0), h0)
        return GnssFix(t_m + s.delay_s, math.degrees(float(np.squeeze(lat))),
                       math.degrees(float(np.squeeze(lon))), float(np.squeeze(h)), v,
                       s.h_sigma_m, s.v_sigma_m, s.vel_sigma_mps, 3, s.satellites)
