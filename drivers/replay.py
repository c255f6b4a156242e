"""Log replay: python-can logs (.asc .blf .log .trc .csv, optionally .gz where python-can
supports it) through ``BridgeDecoder``, MAVLink .tlog through ``MavlinkDecoder`` — the same
decoders as live, so a replay is bit-for-bit the live run's input."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from numpy.typing import ArrayLike

from drivers.adis16354 import AdisScale
from drivers.bridge import BridgeDecoder
from drivers.types import Counters, Item

CAN_LOG_SUFFIXES = (".asc", ".blf", ".log", ".trc", ".csv")


def log_kind(path: str | Path) -> str:
    """``"can"`` or ``"tlog"`` from the file name (a trailing .gz is looked through)."""
    name = Path(path).name.lower()
    if name.endswith(".gz"):
        name = name[:-3]
    if name.endswith(".tlog"):
        return "tlog"
    if name.endswith(CAN_LOG_SUFFIXES):
        return "can"
    raise ValueError(f"{path}: unknown log format; expected .tlog or one of "
                     f"{', '.join(CAN_LOG_SUFFIXES)}")


def iter_can_log(path: str | Path) -> Iterator:
    """python-can messages of a log, in file order. A log that stops mid-record ends there
    (python-can's readers raise on some truncations; the tail is lost, not the run)."""
    import can

    reader = can.LogReader(str(path))
    try:
        yield from reader
    except Exception:
        return
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()


class ReplaySource:
    """A recorded log as a source. ``speed`` None = as fast as possible (``batch`` frames or
    packets per poll), else ``speed`` × the recorded timing (clock and sleep injected).
    ``eof`` becomes True after the last item has been returned. Bridge options (``scale``,
    ``mounting``, ``sample_rate_sps``) and MAVLink options (``signing_key``, ``imu_message``,
    ``source_system``, ``source_component``) are those of the live sources."""

    kind = "replay"

    def __init__(self, *, path: str | Path, speed: float | None = None,
                 scale: AdisScale | None = None, mounting: ArrayLike | None = None,
                 sample_rate_sps: float | None = None, signing_key: bytes | None = None,
                 imu_message: str | None = None, source_system: int | None = None,
                 source_component: int | None = None,
                 attitude_sigma_rad: float = math.radians(2.0), batch: int = 4096,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.path = Path(path)
        self.format = log_kind(self.path)
        self.speed = speed
        self.batch = batch
        self._clock, self._sleep = clock, sleep
        if self.format == "can":
            self.decoder = BridgeDecoder(scale=scale, mounting=mounting,
                                         sample_rate_sps=sample_rate_sps)
        else:
            from drivers.mavlink import MavlinkDecoder

            self.decoder = MavlinkDecoder(signing_key=signing_key, imu_message=imu_message,
                                          source_system=source_system,
                                          source_component=source_component,
                                          mounting=mounting,
                                          attitude_sigma_rad=attitude_sigma_rad)
        self._it: Iterator | None = None
        self._held = None  # an item read but not yet due (paced replay)
        self._t0_wall: float | None = None
        self._t0_log: float | None = None
        self.eof = False

    @property
    def counters(self) -> Counters:
        return self.decoder.counters

    def open(self) -> None:
        if self.format == "can":
            self._it = ((m.timestamp, m) for m in iter_can_log(self.path))
        else:
            from drivers.mavlink import iter_tlog

            data = self.path.read_bytes()
            if self.path.name.lower().endswith(".gz"):
                import gzip

                data = gzip.decompress(data)
            self._it = iter_tlog(data)

    def _feed(self, item) -> list[Item]:
        if self.format == "can":
            return self.decoder.feed_messages((item,))
        return self.decoder.feed(item)

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        if self._it is None or self.eof:
            return []
        out: list[Item] = []
        deadline = self._clock() + timeout_s
        n = 0
        while n < self.batch:
            if self._held is not None:
                t, item = self._held
                self._held = None
            else:
                try:
                    t, item = next(self._it)
                except StopIteration:
                    self.eof = True
                    out += self.decoder.flush()
                    return out
            if self.speed is not None and t is not None:
                if self._t0_wall is None:
                    self._t0_wall, self._t0_log = self._clock(), t
                due = self._t0_wall + (t - self._t0_log) / self.speed
                now = self._clock()
                if due > now:
                    if out or due > deadline:
                        self._held = (t, item)
                        if not out:
                            self._sleep(max(0.0, deadline - now))
                        return out
                    self._sleep(due - now)
            out += self._feed(item)
            n += 1
        return out

    def close(self) -> None:
        self._it = None
        self.eof = True
