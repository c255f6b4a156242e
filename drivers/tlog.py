"""MAVLink telemetry logs (.tlog): reading and writing.

A .tlog is a sequence of records ``[8-byte big-endian µs wall time][one raw MAVLink packet]``
with nothing between them (what pymavlink and ground stations write). The time is the
recorder's host clock at receipt; the decoders never use it (sample times are the autopilot's
own), replay uses it only to pace and to merge two logs. See ``docs/mavlink.md``.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from drivers.mavlink import frame_len, mavlink, packet_ok

_TLOG_TS = struct.Struct(">Q")


class TlogWriter:
    """Writes a .tlog: each ``write(packet)`` appends one record stamped with ``clock()``
    (seconds, default the wall clock) or the given ``t_s``."""

    def __init__(self, path: str | os.PathLike, *, clock: Callable[[], float] = time.time
                 ) -> None:
        self._f = open(path, "wb")
        self._clock = clock

    def write(self, packet: bytes, t_s: float | None = None) -> None:
        t = self._clock() if t_s is None else t_s
        self._f.write(_TLOG_TS.pack(round(t * 1e6)) + packet)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def iter_tlog(data: bytes) -> Iterator[tuple[float | None, bytes]]:
    """Split a .tlog into (log time s, packet bytes). Where the record framing is broken, the
    bytes up to the next record whose packet passes its CRC come out with time None, so the
    decoder finds any intact packet inside them and counts the rest as bad data."""
    checker = mavlink.MAVLink(None, 0, 0)
    n = len(data)
    i = 0
    while i < n:
        flen = frame_len(data, i + 8) if i + 8 < n else None
        if flen is not None and i + 8 + flen <= n:
            j = i + 8 + flen
            nxt = frame_len(data, j + 8) if j + 8 < n else None
            if j == n or nxt is not None or packet_ok(checker, data[i + 8:j]):
                yield _TLOG_TS.unpack_from(data, i)[0] * 1e-6, data[i + 8:j]
                i = j
                continue
        # resynchronise: the next offset whose record holds a CRC-valid packet
        k = i + 1
        while k < n:
            fl = frame_len(data, k + 8) if k + 8 < n else None
            if fl is not None and k + 8 + fl <= n and packet_ok(checker, data[k + 8:k + 8 + fl]):
                break
            k += 1
        yield None, data[i:k]
        i = k


def read_tlog(path: str | os.PathLike) -> Iterator[tuple[float | None, bytes]]:
    """The (host time s, packet) records of a .tlog file, optionally gzip-compressed (.gz)."""
    path = Path(path)
    data = path.read_bytes()
    if path.name.lower().endswith(".gz"):
        import gzip
        import zlib

        try:
            data = gzip.decompress(data)
        except (EOFError, OSError, zlib.error) as exc:
            raise ValueError(f"{path}: not a readable gzip file ({exc})") from None
    return iter_tlog(data)
