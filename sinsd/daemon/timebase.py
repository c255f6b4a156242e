"""Putting a second link's times on the IMU's time base (docs/daemon.md, "Two time bases").

The runtime works on the IMU's sensor time (the bridge's clock, or the autopilot's when the
IMU comes over MAVLink). A GNSS receiver on a separate MAVLink link stamps its fixes with
another clock (GPS_RAW_INT's ``time_usec``: the autopilot's boot time or Unix time). Both
links are received by this host, so each clock is related to the host's monotonic clock by
the time an item was received::

    host_rx = t_link + offset_link + latency,   latency ≥ 0

:class:`OffsetTracker` estimates ``offset_link`` as the smallest ``host_rx − t_link`` seen —
the item that waited least. The minimum may rise by at most ``drift_rate`` seconds per second
of host time (clocks drift by some ppm; an estimate stuck on one early minimum would not
follow), and a rise of more than ``jump_s`` in one observation re-anchors it at once (the
link's clock was reset). :class:`TimeBaseMap` keeps one tracker for the IMU and one for the
other link and maps a time of the other link onto the IMU's::

    t_imu = t_link + offset_link − offset_imu

Its error is the difference between the two links' smallest latencies (about a millisecond on
a host reading both links), far below a receiver's own delay. Until both offsets are known a
time cannot be mapped (``None``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

DRIFT_RATE = 2e-4  # s/s: the largest clock drift followed upwards (200 ppm)
JUMP_S = 1.0  # a rise this large in one observation is a clock reset: re-anchor


class OffsetTracker:
    """offset = min(host_rx − t_link), allowed to rise by ``drift_rate`` per host second and
    re-anchored by a rise of more than ``jump_s`` (module docstring)."""

    def __init__(self, drift_rate: float = DRIFT_RATE, jump_s: float = JUMP_S) -> None:
        self.drift_rate, self.jump_s = drift_rate, jump_s
        self.offset: float | None = None
        self._at: float | None = None  # host time of the last observation
        self.resets = 0

    def observe(self, t_link: float, host_rx: float) -> None:
        """One item of the link stamped ``t_link`` (s) received at host time ``host_rx`` (s)."""
        if not (math.isfinite(t_link) and math.isfinite(host_rx)):
            return
        obs = host_rx - t_link
        if self.offset is None:
            self.offset, self._at = obs, host_rx
            return
        allowed = self.offset + self.drift_rate * max(host_rx - self._at, 0.0)
        if obs > allowed + self.jump_s:
            self.resets += 1
            self.offset = obs
        else:
            self.offset = min(obs, allowed)
        self._at = host_rx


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
        the IMU's time base; dropped (counted ``unmapped``) while an offset is unknown."""
        timed = [it for it in items if hasattr(it, "t_s")]
        for it in timed:
            self.link.observe(float(it.t_s), host_rx)
        if self.imu.offset is None or self.link.offset is None:
            self.unmapped += len(timed)
            return [it for it in items if not hasattr(it, "t_s")]
        shift = self.link.offset - self.imu.offset
        return [dataclasses.replace(it, t_s=it.t_s + shift) if hasattr(it, "t_s") else it
                for it in items]

    @property
    def shift_s(self) -> float | None:
        """offset_link − offset_imu (s): what is added to a link time; None until known."""
        if self.imu.offset is None or self.link.offset is None:
            return None
        return self.link.offset - self.imu.offset
