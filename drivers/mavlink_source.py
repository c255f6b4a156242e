"""MAVLink IMU/GNSS/attitude from a live pymavlink link, decoded by ``MavlinkDecoder``."""

from __future__ import annotations

import logging
import os
import select
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from drivers.backoff import Backoff
from drivers.mavlink import MavlinkDecoder, mavutil
from drivers.samples import Counters, Item
from drivers.tlog import TlogWriter, read_tlog

_log = logging.getLogger(__name__)


class MavlinkSource:
    """MAVLink from any pymavlink connection string: ``udpin:HOST:PORT``, ``udpout:``,
    ``tcp:``, ``tcpin:``, a serial device (``baud``), or a file (a .tlog, read at full speed;
    for paced replay use ``ReplaySource``), through ``decoder`` (default: a
    ``MavlinkDecoder()`` that accepts every system, unsigned).

    ``poll(timeout_s)`` waits at most ``timeout_s`` for data, then drains what is there.
    Errors on the link close it and reopen it with exponential back-off from
    ``backoff_initial_s`` to ``backoff_max_s`` (``drivers.backoff``; counters ``reconnects``,
    ``bus_errors``), never raise. ``record_path`` writes every well-framed packet to a .tlog
    (through the decoder's ``on_packet`` hook, which must then be free).
    """

    kind = "mavlink"

    def __init__(self, *, url: str, decoder: MavlinkDecoder | None = None, baud: int = 115200,
                 record_path: str | None = None, backoff_initial_s: float = 0.1,
                 backoff_max_s: float = 5.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.url = url
        self.baud = baud
        self.record_path = record_path
        self.decoder = decoder if decoder is not None else MavlinkDecoder()
        if record_path and self.decoder.on_packet is not None:
            raise ValueError("record_path: the decoder's on_packet hook is already taken")
        self._recorder: TlogWriter | None = None
        self._conn = None
        self._file_records: Iterator[tuple[float | None, bytes]] | None = None
        self._backoff = Backoff(initial_s=backoff_initial_s, max_s=backoff_max_s, clock=clock)
        self._sleep = sleep
        self._opened_once = False
        self.eof = False

    @property
    def counters(self) -> Counters:
        return self.decoder.counters

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a udpin/tcpin link (useful with port 0)."""
        port = getattr(self._conn, "listen", None) or getattr(self._conn, "port", None)
        try:
            return port.getsockname() if port is not None else None
        except OSError:
            return None

    def _file_path(self) -> str | None:
        u = self.url[5:] if self.url.startswith("file:") else self.url
        return u if os.path.isfile(u) else None

    def open(self) -> None:
        if self.record_path and self._recorder is None:
            self._recorder = TlogWriter(self.record_path)
            self.decoder.on_packet = self._recorder.write
        self._connect()

    def _connect(self) -> bool:
        try:
            path = self._file_path()
            if path is not None:
                self._file_records = read_tlog(Path(path))
                self._conn = None
            else:
                self._conn = mavutil.mavlink_connection(self.url, baud=self.baud,
                                                        source_system=255, autoreconnect=False)
        except Exception as e:
            self.counters.inc("bus_errors")
            self._conn = None
            if self._backoff.failed():
                _log.warning("MAVLink %s cannot be opened (%s: %s); retrying with back-off "
                             "(failure %d)", self.url, type(e).__name__, e,
                             self._backoff.failures)
            return False
        if self._backoff.succeeded():
            _log.info("MAVLink %s open", self.url)
        if self._opened_once:
            self.counters.inc("reconnects")
        self._opened_once = True
        return True

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        if self._file_records is not None:
            out: list[Item] = []
            for _t, packet in self._file_records:
                out += self.decoder.feed(packet)
                if len(out) >= 4096:
                    return out
            self._file_records = None
            self.eof = True
            out += self.decoder.flush()
            return out
        if self._conn is None:
            if self.eof:
                return []
            wait = self._backoff.wait_s()
            if wait > 0:
                self._sleep(min(wait, timeout_s))
                return []
            if not self._connect():
                return []
            if self._file_records is not None:
                return self.poll(timeout_s)
        out = []
        conn = self._conn
        try:
            fd = getattr(conn, "fd", None)
            ready = True
            if fd is not None:
                ready = bool(select.select([fd], [], [], max(timeout_s, 0.0))[0])
                if not ready:
                    return out
            had_peer = getattr(conn, "port", None) is not None
            for i in range(4096):
                data = self._read()
                if not data:
                    if i == 0 and ready and had_peer and self._tcp_eof(conn):
                        return out
                    break
                out += self.decoder.feed(data)
        except Exception:
            self.counters.inc("bus_errors")
            self._drop_link()
        return out

    def _tcp_eof(self, conn) -> bool:
        """Readable but empty on TCP: the peer closed. A tcpin link waits for the next peer;
        a tcp client reconnects with back-off."""
        if isinstance(conn, mavutil.mavtcpin):
            conn.port.close()
            conn.port = None
            conn.fd = conn.listen.fileno()
            self.counters.inc("disconnects")
            return True
        if isinstance(conn, mavutil.mavtcp):
            self.counters.inc("disconnects")
            self._drop_link()
            return True
        return False

    def _read(self) -> bytes:
        conn = self._conn
        if isinstance(conn, mavutil.mavserial):
            n = conn.port.in_waiting
            data = conn.recv(n) if n else b""
        elif isinstance(conn, mavutil.mavtcp | mavutil.mavtcpin):
            data = conn.recv(65536)  # not pymavlink's bytes_needed(): we frame ourselves
        else:
            data = conn.recv()
        if isinstance(data, str):
            data = data.encode("latin-1")
        return data

    def _drop_link(self) -> None:
        try:
            if self._conn is not None:
                self._conn.close()
        except Exception:
            pass
        self._conn = None
        self._backoff.failed()

    def close(self) -> None:
        if self._conn is not None:
            self._drop_link()
        self.eof = True
        if self._recorder is not None:
            self.decoder.on_packet = None
            self._recorder.close()
            self._recorder = None
