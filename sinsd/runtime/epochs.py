"""Epochs on sensor time (``docs/daemon.md``): samples in, closed epochs out. No I/O, no
clock of its own.

Epoch ``k`` covers sensor time ``[k/rate, (k+1)/rate)``. It closes when the first sample at or
after its end arrives; its observation is the mean of its valid samples, ``y = [accel (3)
m/s², gyro (3) rad/s]`` (the paper model's), and it carries the valid samples themselves
(times, gyro, accel) with the last valid sample before them (``prev``) for the nav model's
input (:meth:`Epoch.imu_epoch`). ``prev`` is None for the first epoch and after a restart of
the grid (time reset or jump); across a gap or an epoch without valid samples it is the
newest valid sample of the time base, so consecutive inputs chain without a hole. A sample
is anything with ``t_s``, ``accel_mps2``, ``gyro_radps`` and ``flags``
(``drivers.samples.ImuSample``, or a test's stand-in).

Bad input is counted, never raised:

=====================  =============================================================
counter                what
=====================  =============================================================
``samples``            samples offered
``rejected.nonfinite`` a NaN/inf time or reading: dropped
``rejected.flagged``   a sample carrying one of ``invalid_flags`` (alarm, saturated)
``rejected.malformed`` a reading that is not 3 numbers
``time_backwards``     a sample older than the newest one seen: dropped
``time_resets``        after ``reanchor_after`` consecutive backwards samples the grid is
                       re-anchored on the new time base (a sensor/autopilot restart)
``time_jumps``         a forward jump longer than ``max_jump_s``: the grid restarts there
``gaps``               two consecutive samples further apart than ``gap_s``
=====================  =============================================================

Per-sample work is kept to a comparison and three appends (819.2 SPS for an hour replays in
seconds); the arrays, the mean and the finiteness check are vectorised at the epoch's close.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd.models.nav import ImuEpoch

Array = NDArray[np.float64]

INVALID_FLAGS = frozenset({"alarm", "saturated"})


@dataclass(frozen=True, slots=True)
class Epoch:
    """One closed epoch. ``y`` is None when no sample in it was valid.

    ``index``: grid index k (sensor time ``t_end = (k+1)/rate``); ``count``: valid samples;
    ``rejected``: samples of this epoch dropped as invalid; ``partial``: the epoch did not
    start with a sample near its start (first epoch, after a gap or a restart of the grid);
    ``restart``: the time base changed before this epoch (reset or jump) — the estimate's
    previous time does not apply; ``gap``: a gap between samples ended in it;
    ``closed_at``: monotonic time of the close (s).

    ``times`` (count,) s, ``gyro`` (count, 3) rad/s, ``accel`` (count, 3) m/s²: the valid
    samples in arrival order; ``prev`` = (time s, gyro (3,), accel (3,)) of the last valid
    sample before them on the same time base, or None (see the module docstring)."""

    index: int
    t_start: float
    t_end: float
    y: Array | None
    count: int
    rejected: int
    partial: bool
    restart: bool
    gap: bool
    closed_at: float
    times: Array = field(default_factory=lambda: np.zeros(0))
    gyro: Array = field(default_factory=lambda: np.zeros((0, 3)))
    accel: Array = field(default_factory=lambda: np.zeros((0, 3)))
    prev: tuple[float, Array, Array] | None = None

    @property
    def last_t(self) -> float | None:
        """Time of the newest valid sample (s), None without one."""
        return float(self.times[-1]) if self.count else None

    def imu_epoch(self) -> ImuEpoch:
        """The nav model's input: the valid samples from ``prev`` (its time ``t0`` and its
        sample) to the last one. Without ``prev`` (first epoch, restarted grid) ``t0`` is the
        first sample's time and no sample at ``t0`` is given, so the input covers
        [first, last] sample time. Raises ValueError for an epoch without valid samples."""
        if not self.count:
            raise ValueError(f"epoch {self.index} has no valid samples")
        if self.prev is None:
            return ImuEpoch(self.times, self.gyro, self.accel, float(self.times[0]))
        t0, g0, a0 = self.prev
        return ImuEpoch(self.times, self.gyro, self.accel, t0, g0, a0)


@dataclass
class _Open:
    index: int
    first_t: float
    restart: bool
    ts: list = field(default_factory=list)
    acc: list = field(default_factory=list)
    gyr: list = field(default_factory=list)
    rejected: int = 0
    gap: bool = False


class EpochBuilder:
    """Groups samples into epochs of ``1/rate_hz`` seconds of sensor time."""

    def __init__(self, rate_hz: float, *, invalid_flags: frozenset[str] = INVALID_FLAGS,
                 gap_s: float = 0.05, max_jump_s: float = 60.0, reanchor_after: int = 50
                 ) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        self.rate_hz = float(rate_hz)
        self.invalid_flags = invalid_flags
        self.gap_s, self.max_jump_s, self.reanchor_after = gap_s, max_jump_s, reanchor_after
        self.counters: dict[str, int] = dict.fromkeys(
            ("samples", "rejected.nonfinite", "rejected.flagged", "rejected.malformed",
             "time_backwards",
             "time_resets", "time_jumps", "gaps"), 0)
        self._open: _Open | None = None
        self._last_t: float | None = None
        self._backwards_run = 0
        self._restart_next = False
        self._prev: tuple[float, Array, Array] | None = None  # newest valid sample closed
        self.last_sample_at: float | None = None  # monotonic time of the newest valid sample

    @property
    def newest_t(self) -> float | None:
        """Sensor time of the newest sample placed on the grid (s), None before one."""
        return self._last_t

    def _index(self, t: float) -> int:
        return math.floor(t * self.rate_hz)

    def add(self, samples: Iterable, now: float) -> list[Epoch]:
        """Offer samples (in arrival order) received at monotonic time ``now``; returns the
        epochs they close, oldest first."""
        out: list[Epoch] = []
        c = self.counters
        bad_flags = self.invalid_flags
        placed = False
        for s in samples:
            c["samples"] += 1
            t = s.t_s
            if not (t == t and abs(t) != math.inf):  # NaN or inf time: cannot be placed
                c["rejected.nonfinite"] += 1
                continue
            last = self._last_t
            if last is not None and t < last:
                c["time_backwards"] += 1
                self._backwards_run += 1
                if self._backwards_run < self.reanchor_after:
                    continue
                c["time_resets"] += 1
                self._restart(t)
            gap = False
            if last is not None and t - last > self.gap_s:
                if t - last > self.max_jump_s:
                    c["time_jumps"] += 1
                    self._restart(t)
                else:
                    c["gaps"] += 1
                    gap = True
            self._backwards_run = 0
            self._last_t = t
            placed = True
            op = self._open
            k = self._index(t)
            if op is None or k != op.index:
                if op is not None:
                    out.append(self._close(op, now))
                op = self._open = _Open(k, t, self._restart_next)
                self._restart_next = False
            if gap:
                op.gap = True
            if s.flags and not bad_flags.isdisjoint(s.flags):
                c["rejected.flagged"] += 1
                op.rejected += 1
                continue
            op.ts.append(t)
            op.acc.append(s.accel_mps2)
            op.gyr.append(s.gyro_radps)
        if placed:
            self.last_sample_at = now
        return out

    def _restart(self, t: float) -> None:
        """Drop the open epoch: its samples belong to a time base that no longer holds."""
        self._open = None
        self._restart_next = True
        self._last_t = t
        self._prev = None

    def _close(self, op: _Open, now: float) -> Epoch:
        y = None
        count = 0
        Y = np.zeros((0, 6))
        T = np.zeros(0)
        if op.acc:
            try:
                Y = np.hstack([np.asarray(op.acc, dtype=float),
                               np.asarray(op.gyr, dtype=float)])
                T = np.asarray(op.ts, dtype=float)
            except (ValueError, TypeError):  # a reading that is not 3 numbers: drop it
                Y, T = self._regular(op)
            ok = np.isfinite(Y).all(axis=1)
            count = int(ok.sum())
            bad = len(ok) - count
            if bad:
                self.counters["rejected.nonfinite"] += bad
                op.rejected += bad
                Y, T = Y[ok], T[ok]
            if count:
                y = Y.mean(axis=0)
        t_start = op.index / self.rate_hz
        partial = op.first_t - t_start > self.gap_s
        prev = self._prev
        gyro, accel = Y[:, 3:], Y[:, :3]
        if count:
            self._prev = (float(T[-1]), gyro[-1], accel[-1])
        return Epoch(op.index, t_start, (op.index + 1) / self.rate_hz, y, count, op.rejected,
                     partial, op.restart, op.gap, now, T, gyro, accel, prev)

    def _regular(self, op: _Open) -> tuple[Array, Array]:
        """Rows of the epoch whose readings are 3 numbers each, with their times; the rest
        counted malformed."""
        rows, ts = [], []
        for t, a, g in zip(op.ts, op.acc, op.gyr, strict=True):
            try:
                r = np.concatenate([np.asarray(a, dtype=float).reshape(3),
                                    np.asarray(g, dtype=float).reshape(3)])
            except (ValueError, TypeError):
                self.counters["rejected.malformed"] += 1
                op.rejected += 1
                continue
            rows.append(r)
            ts.append(t)
        return np.asarray(rows, dtype=float).reshape(-1, 6), np.asarray(ts, dtype=float)
