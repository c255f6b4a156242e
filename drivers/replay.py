"""Log replay: python-can logs (.asc .blf .log .trc .csv, optionally .gz where python-can
supports it) through ``BridgeDecoder``, MAVLink .tlog (``drivers.tlog``) through
``MavlinkDecoder`` — the same decoders as live, so a replay is bit-for-bit the live run's
input."""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from drivers.bridge import BridgeDecoder
from drivers.samples import Counters, Item, without_imu

if TYPE_CHECKING:  # imported on use: replaying a CAN log does not import pymavlink
    from drivers.mavlink import MavlinkDecoder

class TimeMap(Protocol):
    """What a replay needs of a map from the GNSS link's times to the IMU's."""

    unmapped: int

    def observe_imu(self, items: list[Item], host_rx: float) -> None: ...

    def to_imu_time(self, items: list[Item], host_rx: float) -> list[Item]: ...


CAN_LOG_SUFFIXES = (".asc", ".blf", ".log", ".trc", ".csv")
# Largest gap (s) between the starts of a main log and its GNSS log: beyond it the two are
# on different time bases (an .asc's relative times against a .tlog's host times).
MAX_LOG_OFFSET_S = 1e6
_log = logging.getLogger(__name__)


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


TEXT_SUFFIXES = (".asc", ".log", ".csv")  # readers that iterate their file line by line


class _Lines:
    """A file-like object over a list of lines that remembers how many it has handed out, so
    a reader that raises on a bad line can be restarted just after it."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines
        self.pos = 0

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        if self.pos >= len(self.lines):
            raise StopIteration
        self.pos += 1
        return self.lines[self.pos - 1]

    def readline(self) -> str:
        return next(self, "")

    def read(self, n: int = -1) -> str:  # some readers sniff the header with read()
        rest = "".join(self.lines[self.pos:])
        self.pos = len(self.lines)
        return rest

    def close(self) -> None:
        pass


def iter_can_log(path: str | Path, on_bad_record: Callable[[], None] | None = None
                 ) -> Iterator:
    """python-can messages of a log, in file order. Opening errors raise here (OSError,
    ValueError). In a text log (.asc .log .csv, optionally .gz) a line python-can cannot parse
    is skipped (``on_bad_record`` is called) and reading resumes after it, with the file's
    header replayed to the new reader; a binary log that is corrupt ends where it breaks."""
    import can

    name = Path(path).name.lower()
    base = name[:-3] if name.endswith(".gz") else name
    if not base.endswith(TEXT_SUFFIXES):
        reader = can.LogReader(str(path))

        def gen_binary() -> Iterator:
            try:
                yield from reader
            except Exception:
                if on_bad_record is not None:
                    on_bad_record()
            finally:
                reader.stop()

        return gen_binary()

    if name.endswith(".gz"):
        import gzip

        text = gzip.decompress(Path(path).read_bytes()).decode("utf-8", "replace")
    else:
        text = Path(path).read_text("utf-8", "replace")
    lines = text.splitlines(keepends=True)
    suffix = Path(base).suffix
    cls = {".asc": can.ASCReader, ".log": can.CanutilsLogReader, ".csv": can.CSVReader}[suffix]

    def gen_text() -> Iterator:
        header: list[str] = []
        start = 0
        while start < len(lines):
            hlen = len(header)
            src = _Lines(header + lines[start:])
            reader = cls(src)
            first = True
            try:
                for msg in reader:
                    if first and not header:
                        # the lines consumed before the first message are the header
                        header = lines[:max(0, src.pos - 1)]
                    first = False
                    yield msg
                return
            except Exception:
                bad = start + src.pos - hlen - 1  # index of the line that raised
                if on_bad_record is not None:
                    on_bad_record()
                if first and not header:
                    header = lines[:max(0, bad)]
                start = max(bad + 1, start + 1)

    return gen_text()


class ReplaySource:
    """A recorded log as a source. ``speed`` None = as fast as possible (``batch`` frames or
    packets per poll), else ``speed`` × the recorded timing (clock and sleep injected).
    ``eof`` becomes True after the last item has been returned.

    ``decoder``: a ``BridgeDecoder`` for a CAN log, a ``MavlinkDecoder`` for a .tlog,
    configured as the live source's (default: one with default options).

    ``gnss_path``: a .tlog recorded from a separate GNSS link (``[record]`` writes the IMU
    log and this one side by side), merged with the main log by the recorded host times —
    both are wall-clock receive times — and decoded by ``gnss_decoder`` (default: a
    ``MavlinkDecoder()``), so its fixes and attitude priors reach the daemon in recorded
    order. As live, IMU messages on that link are dropped and counted (``gnss.imu_ignored``);
    its decoder's counters appear under ``gnss.``.

    ``time_map``: puts the GNSS link's times on the IMU's time base as the live daemon did —
    an object with ``observe_imu(items, host_rx)``, ``to_imu_time(items, host_rx) -> items``
    and ``unmapped`` (the daemon's ``sinsd.daemon.timebase.TimeBaseMap``). It is given each
    record's decoded items with the record's host receive time (a .tlog's per-packet time,
    a CAN log's frame timestamp): the receive times the live map was built from, so the
    replay rebuilds the live run's offsets and drops (``gnss.time_unmapped``) the fixes that
    came before both settled. Without it the GNSS log's times are used as they are."""

    kind = "replay"

    def __init__(self, *, path: str | Path, speed: float | None = None,
                 decoder: BridgeDecoder | MavlinkDecoder | None = None,
                 gnss_path: str | Path | None = None,
                 gnss_decoder: MavlinkDecoder | None = None, batch: int = 4096,
                 time_map: TimeMap | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.path = Path(path)
        self.format = log_kind(self.path)
        self.speed = speed
        self.batch = batch
        self._clock, self._sleep = clock, sleep
        self.decoder = _decoder_for(self.format, decoder, f"{self.path}: decoder")
        self.gnss_path = Path(gnss_path) if gnss_path else None
        self.gnss_decoder = None
        if self.gnss_path is not None:
            if log_kind(self.gnss_path) != "tlog":
                raise ValueError(f"{self.gnss_path}: a GNSS log must be a MAVLink .tlog")
            self.gnss_decoder = _decoder_for("tlog", gnss_decoder,
                                             f"{self.gnss_path}: gnss_decoder")
        elif gnss_decoder is not None:
            raise ValueError("gnss_decoder is given without a gnss_path")
        if time_map is not None and self.gnss_path is None:
            raise ValueError("time_map is given without a gnss_path")
        self.time_map = time_map
        self._rx: float | None = None  # the latest recorded host receive time
        self._imu_ignored = 0
        self._it: Iterator | None = None
        self._held = None  # an item read but not yet due (paced replay)
        self._t0_wall: float | None = None
        self._t0_log: float | None = None
        self.eof = False

    @property
    def counters(self) -> Counters:
        if self.gnss_decoder is None:
            return self.decoder.counters
        c = Counters()
        c.merge(self.decoder.counters)
        c.merge(self.gnss_decoder.counters, prefix="gnss.")
        c.inc("gnss.imu_ignored", self._imu_ignored)
        if self.time_map is not None:
            c.inc("gnss.time_unmapped", self.time_map.unmapped)
        return c

    def open(self) -> None:
        from drivers.tlog import read_tlog

        if self.format == "can":
            main = ((m.timestamp, m) for m in iter_can_log(self.path, self._bad_record))
        else:
            main = read_tlog(self.path)
        if self.gnss_path is None:
            self._it = main
            return
        gnss = list(read_tlog(self.gnss_path))
        g0 = next((t for t, _ in gnss if t is not None), None)
        if g0 is None:
            _log.warning("%s: the GNSS log holds no timed record; no fix will be replayed",
                         self.gnss_path)
        first = next(main, None)
        if first is not None:
            if g0 is not None and first[0] is not None and \
                    abs(first[0] - g0) > MAX_LOG_OFFSET_S:
                raise ValueError(
                    f"{self.gnss_path}: starts at t = {g0:.3f} s but {self.path} at "
                    f"{first[0]:.3f} s: the logs are not on one time base (both must hold "
                    "host receive times; an .asc log's times are relative to its start)")
            main = itertools.chain([first], main)
        # Merge by recorded host time; records without a time keep their place in their own
        # log (they sort with the previous time), and ties go to the main log first.
        tagged = heapq.merge(_timed(main, 0), _timed(iter(gnss), 1),
                             key=lambda r: (r[0], r[1]))
        self._it = ((t, (tag, item)) for _, tag, t, item in tagged)

    def _gnss_items(self, items: list[Item]) -> list[Item]:
        kept, dropped = without_imu(items)
        self._imu_ignored += dropped
        return kept

    def _bad_record(self) -> None:
        self.decoder.counters.inc("received")
        self.decoder.counters.reject("bad_data")

    def _feed(self, item, t: float | None = None) -> list[Item]:
        """The items of one record; ``t`` its recorded host time (None: not recorded, the
        previous record's is used for the time map)."""
        if t is not None:
            self._rx = t
        tm = self.time_map
        if self.gnss_decoder is not None:
            tag, item = item
            if tag == 1:
                got = self._gnss_items(self.gnss_decoder.feed(item))
                if tm is not None and got:
                    got = tm.to_imu_time(got, self._host_rx())
                return got
        if self.format == "can":
            got = self.decoder.feed_messages((item,))
        else:
            got = self.decoder.feed(item)
        if tm is not None and got:
            tm.observe_imu(got, self._host_rx())
        return got

    def _host_rx(self) -> float:
        """The latest recorded host receive time, NaN before the first (the map then
        observes nothing and maps nothing)."""
        return math.nan if self._rx is None else self._rx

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
                    if isinstance(self.decoder, BridgeDecoder):
                        self.decoder.flush()  # finalises waiting halves; emits no sample
                    else:
                        out += self.decoder.flush()
                    if self.gnss_decoder is not None:
                        got = self._gnss_items(self.gnss_decoder.flush())
                        if self.time_map is not None and got:
                            got = self.time_map.to_imu_time(got, self._host_rx())
                        out += got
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
            out += self._feed(item, t)
            n += 1
        return out

    def close(self) -> None:
        self._it = None
        self.eof = True


def _decoder_for(fmt: str, decoder, what: str):
    """``decoder`` checked against the log format (``"can"``/``"tlog"``), or a default one."""
    if fmt == "can":
        cls, log = BridgeDecoder, "a CAN log"
    else:
        from drivers.mavlink import MavlinkDecoder

        cls, log = MavlinkDecoder, "a .tlog"
    if decoder is None:
        return cls()
    if not isinstance(decoder, cls):
        raise ValueError(f"{what} must be a {cls.__name__} for {log}, "
                         f"not {type(decoder).__name__}")
    return decoder


def _timed(records: Iterator[tuple[float | None, object]], tag: int
           ) -> Iterator[tuple[float, int, float | None, object]]:
    """(sort time, tag, recorded time, item): a missing time sorts with the last one seen."""
    last = -math.inf
    for t, item in records:
        if t is not None:
            last = t
        yield last, tag, t, item
