"""Cutting an epoch's IMU samples at a measurement's time (docs/aiding.md).

A GNSS fix is fused at its measurement time t_m (receive time minus the receiver's delay), not
at the epoch boundary: the epoch [t₀, t_K] is cut into [t₀, t_m] and [t_m, t_K], the belief
is predicted to t_m, updated, and predicted on. The cut needs a sample at t_m:

- ``kind="point"`` (instantaneous samples, the trapezoid between them): the sample linearly
  interpolated between its neighbours, which leaves the piecewise-linear rate and specific
  force — and so the increments over the whole epoch, up to the coning and sculling terms of
  the interval that was cut — unchanged;
- ``kind="mean"`` (each sample the mean over the interval it ends): the sample that ends the
  interval containing t_m, so both parts keep the interval's mean.

The first part ends with the synthetic sample at t_m; the second starts from it.

The paper model's epoch (:class:`MeanSpan`: the belief's time t₀, the epoch's end and the
samples in between) is cut by its samples' times: those at or before t_m make the first
part's mean reading, the others the second's; no sample is synthesised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd.models.nav import ImuEpoch

Array = NDArray[np.float64]


def cut_epoch(u: ImuEpoch, t_m: float, kind: str = "point") -> tuple[ImuEpoch, ImuEpoch]:
    """(before, after): ``u`` cut at time ``t_m`` with ``u.t0 < t_m < u.t[-1]`` (see the
    module docstring). Raises ValueError for a time outside the epoch. The parts are
    memoised on ``u``: filters that share an epoch share its parts and their increments."""
    t = u.t
    if not (u.t0 < t_m < t[-1]):
        raise ValueError(f"cut time {t_m} is outside the epoch ({u.t0}, {t[-1]})")
    key = ("cut", float(t_m), kind)
    got = u._memo.get(key)
    if got is None:
        got = u._memo[key] = _cut(u, float(t_m), kind)
    return got


def _cut(u: ImuEpoch, t_m: float, kind: str) -> tuple[ImuEpoch, ImuEpoch]:
    t = u.t
    j = int(np.searchsorted(t, t_m, side="left"))  # first sample at or after t_m
    if t[j] == t_m:  # a sample at t_m: cut there, no synthetic sample
        return (ImuEpoch(t[:j + 1], u.gyro[:j + 1], u.accel[:j + 1], u.t0, u.gyro0, u.accel0),
                ImuEpoch(t[j + 1:], u.gyro[j + 1:], u.accel[j + 1:], float(t_m), u.gyro[j],
                         u.accel[j]))
    if kind == "mean":
        g_m, a_m = u.gyro[j], u.accel[j]
    else:
        if j == 0:
            t_prev = u.t0
            g_prev = u.gyro0 if u.gyro0 is not None else u.gyro[0]
            a_prev = u.accel0 if u.accel0 is not None else u.accel[0]
        else:
            t_prev, g_prev, a_prev = t[j - 1], u.gyro[j - 1], u.accel[j - 1]
        w = (t_m - t_prev) / (t[j] - t_prev)
        g_m = (1.0 - w) * np.asarray(g_prev, float) + w * u.gyro[j]
        a_m = (1.0 - w) * np.asarray(a_prev, float) + w * u.accel[j]
    before = ImuEpoch(np.append(t[:j], t_m), np.vstack([u.gyro[:j], g_m]),
                      np.vstack([u.accel[:j], a_m]), u.t0, u.gyro0, u.accel0)
    after = ImuEpoch(t[j:], u.gyro[j:], u.accel[j:], float(t_m), g_m, a_m)
    return before, after


def gyro_at(u: ImuEpoch, t_m: float) -> Array:
    """The gyro reading at ``t_m`` (rad/s), linearly interpolated over the epoch's samples
    (held beyond its ends)."""
    t = u.t if u.gyro0 is None else np.append(u.t0, u.t)
    g = u.gyro if u.gyro0 is None else np.vstack([u.gyro0, u.gyro])
    return np.array([np.interp(t_m, t, g[:, i]) for i in range(3)])


@dataclass(frozen=True)
class MeanSpan:
    """The paper model's input to one span of an epoch: the belief's time ``t0`` (s), the
    span's end ``t_end`` (s) and the samples taken in it: ``t`` (K,) s, ``gyro`` (K, 3)
    rad/s, ``accel`` (K, 3) m/s²; their mean is the span's observation."""

    t0: float
    t_end: float
    t: Array
    gyro: Array
    accel: Array

    @property
    def duration(self) -> float:
        return self.t_end - self.t0

    @property
    def count(self) -> int:
        return int(self.t.size)

    @property
    def y(self) -> Array | None:
        """The mean reading [accel (3), gyro (3)], None without samples."""
        if not self.count:
            return None
        return np.concatenate([self.accel.mean(axis=0), self.gyro.mean(axis=0)])

    def pieces(self, max_s: float) -> list[MeanSpan]:
        """The span cut at sample times into pieces of at most ``max_s`` seconds where the
        samples allow (a piece ends at the last sample within ``max_s`` of its start, and
        holds at least one sample): the whole span if it is no longer, or has < 2 samples."""
        out: list[MeanSpan] = []
        span = self
        lim = max_s + 1e-9 * max(1.0, max_s)  # sample times a rounding error past the limit
        while span.duration > lim and span.count > 1:
            j = int(np.searchsorted(span.t, span.t0 + lim, side="right"))
            j = min(max(j, 1), span.count - 1)  # ≥ 1 sample in each part
            if not span.t0 < float(span.t[j - 1]) < span.t_end:
                break  # samples at the span's ends: no cut inside it
            head, span = span.cut(float(span.t[j - 1]))
            out.append(head)
        out.append(span)
        return out

    def cut(self, t_m: float) -> tuple[MeanSpan, MeanSpan]:
        """(before, after) at ``t_m`` with ``t0 < t_m < t_end``: the samples at or before
        ``t_m`` and those after. Raises ValueError for a time outside the span."""
        if not (self.t0 < t_m < self.t_end):
            raise ValueError(f"cut time {t_m} is outside the span ({self.t0}, {self.t_end})")
        j = int(np.searchsorted(self.t, t_m, side="right"))
        return (MeanSpan(self.t0, float(t_m), self.t[:j], self.gyro[:j], self.accel[:j]),
                MeanSpan(float(t_m), self.t_end, self.t[j:], self.gyro[j:], self.accel[j:]))
