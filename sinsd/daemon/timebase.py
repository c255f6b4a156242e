"""Putting a second link's times on the IMU's time base (docs/daemon.md, "Two time bases").

The runtime works on the IMU's sensor time (the bridge's clock, or the autopilot's when the
IMU comes over MAVLink). A GNSS receiver on a separate MAVLink link stamps its fixes with
another clock (GPS_RAW_INT's ``time_usec``: the autopilot's boot time or Unix time). Both
links are received by this host, so each clock is related to the host's monotonic clock by
the time an item was received::

    host_rx = t_link + offset_link + latency,   latency ≥ 0

:class:`OffsetTracker` estimates ``offset_link`` as the smallest ``host_rx − t_link`` seen —
the item that waited least, so a reader that falls behind (items waiting in a buffer) does
not move it. The minimum may rise by at most ``drift_rate`` seconds per second of host time
(clocks drift by some ppm; an estimate stuck on one early minimum would not follow). A link
clock that steps — backwards by more than ``jump_s``, or forwards by that much beyond the
host time elapsed (the link's clock was reset) — re-anchors the estimate at once.
:class:`TimeBaseMap` keeps one tracker for the IMU and one for the other link and maps a
time of the other link onto the IMU's::

    t_imu = t_link + offset_link − offset_imu

Its error is the difference between the two links' smallest latencies (about a millisecond on
a host reading both links), far below a receiver's own delay. A time is mapped only once both
estimates have *settled* — not improved by more than ``SETTLE_TOL_S`` for ``SETTLE_S`` of host
time: a daemon that starts behind its input (a backlog at start) first sees latencies that
only shrink as it catches up, and a map taken then would be wrong by the backlog. Once
settled an estimate stays in use (and keeps being refined) until its clock steps.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

DRIFT_RATE = 2e-4  # s/s: the largest clock drift followed upwards (200 ppm)
JUMP_S = 1.0  # a rise this large in one observation is a clock reset: re-anchor
SETTLE_S = 1.0  # host seconds without an improvement before an offset is used
SETTLE_TOL_S = 2e-3  # an improvement smaller than this does not restart the settling


class OffsetTracker:
    """offset = min(host_rx − t_link), allowed to rise by ``drift_rate`` per host second and
    re-anchored by a rise of more than ``jump_s`` (module docstring)."""

    def __init__(self, drift_rate: float = DRIFT_RATE, jump_s: float = JUMP_S) -> None:
        self.drift_rate, self.jump_s = drift_rate, jump_s
        self.offset: float | None = None
        self._at: float | None = None  # host time of the last observation
        self._t: float | None = None  # the link's time at it
        self._improved_at: float | None = None  # host time of the last real improvement
        self._settled = False
        self.resets = 0

    def settled(self, settle_s: float = SETTLE_S) -> bool:
        """The estimate has gone ``settle_s`` of host time without improving by more than
        ``SETTLE_TOL_S``; once so it stays settled (later improvements refine it) until the
        link's clock steps."""
        if not self._settled:
            self._settled = (self._improved_at is not None and self._at is not None
                             and self._at - self._improved_at >= settle_s)
        return self._settled

    def observe(self, t_link: float, host_rx: float) -> None:
        """One item of the link stamped ``t_link`` (s) received at host time ``host_rx`` (s)."""
        if not (math.isfinite(t_link) and math.isfinite(host_rx)):
            return
        obs = host_rx - t_link
        if self.offset is None:
            self.offset, self._at, self._t = obs, host_rx, t_link
            self._improved_at = host_rx
            return
        elapsed = max(host_rx - self._at, 0.0)
        step = t_link - self._t
        if step < -self.jump_s or step > elapsed + self.jump_s:
            self.resets += 1  # the link's clock stepped
            self.offset = obs
            self._improved_at = host_rx
            self._settled = False
        else:
            if obs < self.offset - SETTLE_TOL_S:
                self._improved_at = host_rx
            self.offset = min(obs, self.offset + self.drift_rate * elapsed)
        self._at, self._t = host_rx, t_link


class TimeBaseMap:
    """The IMU link's and another link's offsets, and the map between their times."""

    def __init__(self) -> None:
        self.imu = OffsetTracker()
        self.link = OffsetTracker()
        self.unmapped = 0  # items dropped: no offset yet

    def observe_imu(self, items: Iterable, host_rx: float) -> None:
        """The IMU source's items of one poll, received at ``host_rx``: its newest sample
        waited least."""
        t = max((it.t_s for it in items if hasattr(it, "accel_mps2")), default=None)
        if t is not None:
            self.imu.observe(float(t), host_rx)

    def to_imu_time(self, items: list, host_rx: float) -> list:
        """The other link's items of one poll (received at ``host_rx``) with their ``t_s`` on
        the IMU's time base; dropped (counted ``unmapped``) until both offsets have settled."""
        timed = [it for it in items if hasattr(it, "t_s")]
        for it in timed:
            self.link.observe(float(it.t_s), host_rx)
        if self.shift_s is None:
            self.unmapped += len(timed)
            return [it for it in items if not hasattr(it, "t_s")]
        shift = self.link.offset - self.imu.offset
        return [dataclasses.replace(it, t_s=it.t_s + shift) if hasattr(it, "t_s") else it
                for it in items]

    @property
    def shift_s(self) -> float | None:
        """offset_link − offset_imu (s): what is added to a link time; None until both
        offsets have settled."""
        if not (self.imu.settled() and self.link.settled()):
            return None
        return self.link.offset - self.imu.offset
