"""A block-reading slcan bus for python-can (interface name ``sinsd_slcan`` in ``[imu.can]``).

python-can's own ``slcan`` reads its serial port one byte per call (a ``select`` and a
``read`` each): at the bridge's 1,700 frames/s that is ~37,000 system calls a second and, in
a profile of the daemon on a pty, 80 % of its CPU. This bus reads whatever is waiting in one
``os.read`` and splits the lines, so the cost is per block, not per byte. Same wire format
(Lawicel ASCII: ``tIIILDD…\\r``, ``TIIIIIIIILDD…\\r``, ``r``/``R`` remote frames), same
``C``/``S<n>``/``O`` opening sequence, no answers expected.

Lines that are not frames (acknowledgements, bells, garbage) are skipped and counted as
``malformed`` in the bus's ``counters`` (a :class:`drivers.samples.Counters`, given by the
caller so the count survives reconnects); a frame whose length or hex is wrong is skipped and
counted too — the bridge decoder never sees a frame the wire did not carry.
"""

from __future__ import annotations

import collections
import os
import select
import time
from typing import Any

import can

from drivers.samples import Counters

BITRATE_CODES = {10_000: 0, 20_000: 1, 50_000: 2, 100_000: 3, 125_000: 4, 250_000: 5,
                 500_000: 6, 800_000: 7, 1_000_000: 8}
MAX_LINE = 64  # longest classic slcan line is 1 + 8 + 1 + 16 = 26 characters


class BufferedSlcanBus(can.BusABC):
    """slcan on a tty or pty path (``channel``), read in blocks."""

    def __init__(self, channel: str, *, bitrate: int | None = None,
                 tty_baudrate: int = 115200, counters: Counters | None = None,
                 **kwargs: Any) -> None:
        import serial

        self.channel_info = f"sinsd_slcan {channel}"
        self._ser = serial.Serial(channel, baudrate=tty_baudrate, timeout=0)
        self._fd = self._ser.fileno()
        self._buf = b""
        self._frames: collections.deque[can.Message] = collections.deque()
        self.counters = Counters(("malformed",)) if counters is None else counters
        self.counters.inc("malformed", 0)
        self._write(b"C")
        if bitrate is not None:
            if bitrate not in BITRATE_CODES:
                raise ValueError(f"bitrate {bitrate} not in {sorted(BITRATE_CODES)}")
            self._write(b"S%d" % BITRATE_CODES[bitrate])
        self._write(b"O")
        super().__init__(channel=channel, **kwargs)

    @property
    def malformed(self) -> int:
        """Lines skipped because they are not frames."""
        return self.counters["malformed"]

    def _write(self, cmd: bytes) -> None:
        os.write(self._fd, cmd + b"\r")

    def _fill(self, timeout: float | None) -> None:
        r, _, _ = select.select([self._fd], [], [], timeout)
        if not r:
            return
        try:
            data = os.read(self._fd, 1 << 16)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO once the pty's other side is gone
            raise can.CanOperationError(f"slcan read failed: {exc}") from exc
        if not data:  # the other end closed: python-can reports it as a bus error
            raise can.CanOperationError("slcan channel closed")
        now = time.time()
        lines = (self._buf + data).split(b"\r")
        self._buf = lines.pop()
        if len(self._buf) > MAX_LINE:  # no terminator for too long: garbage
            self._buf = b""
            self.counters.inc("malformed")
        for line in lines:
            m = _parse(line, now)
            if m is None:
                if line not in (b"", b"\x07", b"z", b"Z"):
                    self.counters.inc("malformed")
            else:
                self._frames.append(m)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._frames:
            self._fill(timeout)
        return (self._frames.popleft() if self._frames else None), False

    def drain(self, timeout: float | None, limit: int, out: list) -> list:
        """The frames ``recv(timeout)`` and then ``recv(0.0)`` until None or ``limit`` frames
        would return, appended to ``out`` (also returned; frames taken before a read error
        stay in it), without python-can's per-call overhead: wait up to ``timeout`` s (None:
        indefinitely) for a first frame, then take what is waiting, reading again each time
        the parsed frames run out. With software filters set it is that ``recv`` loop."""
        if self._filters:
            m = self.recv(timeout)
            while m is not None:
                out.append(m)
                if len(out) >= limit:
                    break
                m = self.recv(0.0)
            return out
        frames = self._frames
        if not frames:
            start = time.time()
            left = timeout
            while True:
                self._fill(left)
                if frames or timeout is None:
                    if frames:
                        break
                    continue
                left = timeout - (time.time() - start)
                if left <= 0:
                    return out
        while len(out) < limit:
            if not frames:
                self._fill(0.0)
                if not frames:
                    break
            out.append(frames.popleft())
        return out

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        head = (b"T%08X" if msg.is_extended_id else b"t%03X") % msg.arbitration_id
        if msg.is_remote_frame:
            line = head.replace(b"t", b"r", 1).replace(b"T", b"R", 1) + b"%d" % msg.dlc
        else:
            line = head + b"%d" % len(msg.data) + bytes(msg.data).hex().upper().encode()
        os.write(self._fd, line + b"\r")

    def shutdown(self) -> None:
        try:
            self._write(b"C")
        except OSError:
            pass
        self._ser.close()
        super().shutdown()


def _parse(line: bytes, t: float) -> can.Message | None:
    if not line:
        return None
    kind = line[:1]
    try:
        if kind in (b"t", b"r"):
            cid, n, body, ext = int(line[1:4], 16), int(line[4:5]), line[5:], False
        elif kind in (b"T", b"R"):
            cid, n, body, ext = int(line[1:9], 16), int(line[9:10]), line[10:], True
        else:
            return None
        if not 0 <= n <= 8:
            return None
        if kind in (b"r", b"R"):
            return can.Message(timestamp=t, arbitration_id=cid, is_extended_id=ext,
                               is_remote_frame=True, dlc=n)
        if len(body) != 2 * n:
            return None
        return can.Message(timestamp=t, arbitration_id=cid, is_extended_id=ext,
                           data=bytearray.fromhex(body.decode("ascii")), dlc=n)
    except ValueError:
        return None


def make_bus(*, interface: str, channel: str, counters: Counters | None = None,
             **kwargs: Any) -> can.BusABC:
    """A ``bus_factory`` for the CAN source: ``sinsd_slcan`` here (counting its malformed
    lines in ``counters``), anything else python-can (``kwargs`` are its bus options)."""
    if interface == "sinsd_slcan":
        return BufferedSlcanBus(channel, counters=counters, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)
