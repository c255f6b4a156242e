"""Autopilot log files: which format a file is, the record accounting shared by the ULog and
DataFlash readers, and a finite source over a whole log read at once.

Formats (``log_format``), by magic bytes first and the file name second:

- ``"ulog"``: PX4 ULog, starts with ``b"ULog"`` then ``0x01 0x12 0x35`` (``.ulg``);
- ``"dataflash"``: ArduPilot DataFlash binary log, records start with ``0xA3 0x95`` (``.bin``);
- ``"tlog"``: MAVLink telemetry log, an 8-byte big-endian µs time then a MAVLink 1 (``0xFE``)
  or 2 (``0xFD``) packet (``.tlog``);
- ``"can"``: a python-can log (``.asc .blf .log .trc .csv``, optionally ``.gz``).

Accounting (``Gate``): every record of a log counts once under ``received`` and once under
exactly one of ``accepted``, ``ignored`` (a valid record the reader does not use) or
``rejected.<reason>``, so ``received == accepted + ignored + sum(rejected)`` when a reader
returns. See ``docs/logs.md``.
"""

from __future__ import annotations

import bisect
import functools
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from drivers.samples import AttitudePrior, Counters, GnssFix, ImuSample, Item

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
AUTOPILOT_FORMATS = ("ulog", "dataflash")
# 1-σ per axis given to the attitude priors read from a log's own attitude solution (the
# records carry none); the same as the MAVLink decoder's for ATTITUDE_QUATERNION.
ATTITUDE_PRIOR_SD_RAD = math.radians(2.0)
# ... and to those the autopilot logged before it called its heading aligned in flight (PX4's
# estimator_status_flags.cs_mag_aligned_in_flight): on the ground the heading is the
# magnetometer's near the motors, and flight stacks re-align it once airborne, by up to ~20°
# (PX4 by 18° in the shipped ULog). Below the 20° at which the runtime aligns with its yaw
# bank instead; roll and pitch share the one σ.
UNALIGNED_ATTITUDE_PRIOR_SD_RAD = math.radians(10.0)
PACE_SLACK_S = 1e-9  # a paced item this close to its due time (log s) is due (float rounding)
_log = logging.getLogger(__name__)


def log_format(path: str | Path) -> str:
    """``"ulog"``, ``"dataflash"``, ``"tlog"`` or ``"can"``: the magic bytes decide for ULog
    and DataFlash, else the name (``.ulg``, ``.bin``, ``.tlog``, a python-can suffix; a
    trailing ``.gz`` is looked through). An unreadable file raises OSError; a name no format
    claims raises ValueError listing the known ones."""
    p = Path(path)
    with p.open("rb") as f:
        head = f.read(16)
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    name = p.name.lower()
    if name.endswith(".ulg"):
        return "ulog"
    if name.endswith(".bin"):
        return "dataflash"
    if len(head) > 8 and head[8] in (0xFE, 0xFD):
        return "tlog"
    from drivers.replay import log_kind

    try:
        return log_kind(p)
    except ValueError:
        raise ValueError(f"{path}: unknown log format; expected a PX4 ULog (.ulg), an "
                         "ArduPilot DataFlash log (.bin), a MAVLink .tlog or a python-can log"
                         ) from None


class Gate:
    """Counts records into ``counters`` and checks each stream's time: a record is accepted
    only if its time and values are finite and its time is later than the last accepted time
    of the same stream (else ``rejected.invalid`` / ``rejected.time_backwards``)."""

    def __init__(self, counters: Counters) -> None:
        self.counters = counters
        self._last: dict[str, float] = {}
        self._index: dict[str, int] = {}

    def ignore(self, n: int = 1) -> None:
        """``n`` valid records the reader does not use."""
        self.counters.inc("received", n)
        self.counters.inc("ignored", n)

    def reject(self, reason: str, n: int = 1) -> None:
        self.counters.inc("received", n)
        self.counters.reject(reason, n)

    def _admit(self, stream: str, t_s: float, values: np.ndarray) -> int | None:
        """The stream's running index of an accepted record, or None (rejection counted)."""
        if not (math.isfinite(t_s) and np.all(np.isfinite(values))):
            self.reject("invalid")
            return None
        if t_s <= self._last.get(stream, -math.inf):
            self.reject("time_backwards")
            return None
        self._last[stream] = t_s
        self.counters.inc("received")
        self.counters.inc("accepted")
        i = self._index.get(stream, 0) + 1
        self._index[stream] = i
        return i

    def imu(self, out: list[Item], stream: str, t_s: float, accel: np.ndarray,
            gyro: np.ndarray, *, temperature_c: float = math.nan,
            flags: frozenset[str] = frozenset()) -> None:
        """Append an ``ImuSample`` (FRD specific force m/s², rate rad/s) if admitted."""
        i = self._admit(stream, t_s, np.concatenate((accel, gyro)))
        if i is None:
            return
        self.counters.inc("samples")
        for f in flags:
            self.counters.flag(f)
        out.append(ImuSample(t_s, accel, gyro, temperature_c, flags, i, stream))

    def fix(self, out: list[Item], stream: str, fix: GnssFix) -> None:
        """Append a ``GnssFix`` if its fix type is ≥ 2 (else ``no_fix``), its position is in
        range (|lat| ≤ 90°, |lon| ≤ 180°, finite height; else ``invalid``) and admitted."""
        if fix.fix_type < 2:
            self.reject("no_fix")
            return
        if not (abs(fix.lat_deg) <= 90 and abs(fix.lon_deg) <= 180):
            self.reject("invalid")
            return
        if self._admit(stream, fix.t_s, np.array([fix.alt_m])) is None:
            return
        self.counters.inc("fixes")
        out.append(fix)

    def attitude(self, out: list[Item], stream: str, t_s: float, q: np.ndarray,
                 sigma_rad: float = ATTITUDE_PRIOR_SD_RAD) -> None:
        """Append an ``AttitudePrior`` (quaternion body→NED, scalar first, normalised, sign
        chosen so q0 ≥ 0) if its norm is in (0.5, 1.5) (else ``invalid``) and admitted."""
        q = np.asarray(q, dtype=float)
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        if not 0.5 < n < 1.5:
            self.reject("invalid")
            return
        if self._admit(stream, t_s, q) is None:
            return
        self.counters.inc("attitudes")
        q = q / n
        out.append(AttitudePrior(t_s, -q if q[0] < 0 else q, sigma_rad))


def quaternion_from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) body→NED quaternions, scalar first, of roll, pitch, yaw (rad, ZYX):
    q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def imu_rate_hz(items: list[Item]) -> float:
    """The IMU's sample rate (Hz): 1 / the median interval between consecutive samples
    (NaN with fewer than two)."""
    t = np.array([it.t_s for it in items if isinstance(it, ImuSample)])
    if len(t) < 2:
        return math.nan
    return float(1.0 / np.median(np.diff(t)))


def in_time_order(items: list[Item]) -> list[Item]:
    """Items sorted by time (stable: equal times keep reading order)."""
    return sorted(items, key=lambda it: it.t_s)


def pick_instance(kind: str, path: str | Path, available: list[int],
                  requested: int | None) -> int:
    """The instance to read: ``requested`` if given (ValueError naming the available ones if
    absent), else the lowest (the autopilot's primary); the choice is logged."""
    if not available:
        raise ValueError(f"{path}: no {kind} records in the log")
    if requested is None:
        chosen = min(available)
        _log.info("%s: %s instance %d (first of %s)", path, kind, chosen, sorted(available))
        return chosen
    if requested not in available:
        raise ValueError(f"{path}: {kind} instance {requested} not in the log; available: "
                         f"{', '.join(map(str, sorted(available)))}")
    _log.info("%s: %s instance %d (requested)", path, kind, requested)
    return requested


def read_autopilot_log(path: str | Path, *, counters: Counters,
                       imu_instance: int | None = None, attitude: bool = False,
                       info: dict[str, str] | None = None) -> list[Item]:
    """The IMU samples and GNSS fixes (and with ``attitude`` the attitude priors) of a ULog or
    DataFlash log, in boot-time order. ``info`` receives the reader's choices (``format``,
    ``imu``, ``gnss``, ``attitude``, ``time``, ``gnss_accuracy``) as text."""
    fmt = log_format(path)
    if info is not None:
        info["format"] = {"ulog": "PX4 ULog", "dataflash": "ArduPilot DataFlash"}.get(fmt, fmt)
    if fmt == "ulog":
        from drivers.ulog import read_ulog

        return read_ulog(path, counters=counters, imu_instance=imu_instance, attitude=attitude,
                         info=info)
    if fmt == "dataflash":
        from drivers.dataflash import read_dataflash

        return read_dataflash(path, counters=counters, imu_instance=imu_instance,
                              attitude=attitude, info=info)
    raise ValueError(f"{path}: a {fmt} log, not one of {', '.join(AUTOPILOT_FORMATS)}")


class AutopilotLogSource:
    """A ULog or DataFlash log as a finite source (``open``/``poll``/``close``/``counters``/
    ``eof``): ``open`` reads the whole file, ``poll`` hands out items in boot-time order —
    up to ``batch`` per poll, and at most ``batch_s`` seconds of boot time when given, when
    ``speed`` is None (as fast as possible), else paced at
    ``speed`` × the log's boot time on the injected ``clock``/``sleep``, as ``ReplaySource``
    paces a recorded log. ``attitude``: also hand out the log's own attitude solution as
    ``AttitudePrior``s (ULog ``vehicle_attitude``, DataFlash ``ATT``).

    After ``open``: ``info`` holds the reader's choices (format, IMU and GNSS streams,
    attitude stream, time base, GNSS accuracy) and ``sample_rate_hz`` the IMU's rate
    (:func:`imu_rate_hz`); ``first_t_s``/``last_t_s`` the boot-time span of the items (s)."""

    kind = "autopilot_log"

    def __init__(self, *, path: str | Path, imu_instance: int | None = None,
                 attitude: bool = False, speed: float | None = None, batch: int = 4096,
                 batch_s: float | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be > 0 or None (got {speed!r})")
        self.path = Path(path)
        self.imu_instance = imu_instance
        self.attitude = attitude
        self.speed = speed
        self.batch = batch
        self.batch_s = batch_s
        self._clock, self._sleep = clock, sleep
        self.counters = Counters()
        self.info: dict[str, str] = {}
        self.sample_rate_hz = math.nan
        self.first_t_s = self.last_t_s = math.nan
        self._items: list[Item] = []
        self._pos = 0
        self._t0: tuple[float, float] | None = None  # (wall, log) time of the first item
        self.eof = False

    def open(self) -> None:
        self._items = read_autopilot_log(self.path, counters=self.counters,
                                         imu_instance=self.imu_instance,
                                         attitude=self.attitude, info=self.info)
        self._pos = 0
        self.sample_rate_hz = imu_rate_hz(self._items)
        if self._items:
            self.first_t_s, self.last_t_s = self._items[0].t_s, self._items[-1].t_s
        else:
            self.eof = True

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        if self.speed is None:
            end = min(len(self._items), self._pos + self.batch)
            if self.batch_s is not None and self._pos < end:
                end = max(self._pos + 1, bisect.bisect_right(
                    self._times, self._times[self._pos] + self.batch_s, lo=self._pos, hi=end))
            out = self._items[self._pos:end]
        else:
            out = self._due(timeout_s)
        self._pos += len(out)
        if self._pos >= len(self._items):
            self.eof = True
        return out

    def _due(self, timeout_s: float) -> list[Item]:
        """The items due by now on the paced clock; waits (at most ``timeout_s``) for the
        next one when none is."""
        if self._pos >= len(self._items):
            return []
        now = self._clock()
        if self._t0 is None:
            self._t0 = (now, self._items[self._pos].t_s)
        wall0, log0 = self._t0
        due_log = log0 + (now - wall0) * self.speed
        nxt = self._items[self._pos].t_s
        if nxt > due_log:
            wait = (nxt - due_log) / self.speed
            self._sleep(min(wait, max(0.0, timeout_s)))
            due_log = log0 + (self._clock() - wall0) * self.speed
        end = bisect.bisect_right(self._times, due_log + PACE_SLACK_S, lo=self._pos,
                                  hi=min(len(self._items), self._pos + self.batch))
        return self._items[self._pos:end]

    @functools.cached_property
    def _times(self) -> list[float]:
        return [it.t_s for it in self._items]

    def close(self) -> None:
        self._items = []
        self.eof = True
