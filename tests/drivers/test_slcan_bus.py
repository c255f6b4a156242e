"""The block-reading slcan bus on a real pty: opening sequence, frames of every shape, lines
that are not frames skipped and counted, sending, and the channel closing."""

from __future__ import annotations

import os
import tty

import can
import pytest

from drivers.slcan_bus import BufferedSlcanBus, make_bus


@pytest.fixture
def pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _recv_all(bus, n):
    out = []
    for _ in range(50):
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
        if len(out) == n:
            break
    return out


def test_open_receive_and_send(pty):
    master, path = pty
    bus = make_bus(interface="sinsd_slcan", channel=path, bitrate=1_000_000)
    assert isinstance(bus, BufferedSlcanBus)
    assert os.read(master, 100) == b"C\rS8\rO\r"
    # split across writes, with junk lines between the frames
    os.write(master, b"t0A08DEADBEEF0011223")
    os.write(master, b"3\rz\r\x07\rT1234567820102\rr0B13\rt0B2\rnonsense\rt0A19ZZ\r")
    got = _recv_all(bus, 3)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame)
            for m in got] == [(0x0A0, bytes.fromhex("DEADBEEF00112233"), False, False),
                              (0x12345678, b"\x01\x02", True, False),
                              (0x0B1, b"", False, True)]
    assert bus.malformed == 3  # "t0B2" (length), "nonsense", "t0A19ZZ" (dlc 9)
    bus.send(can.Message(arbitration_id=0x0A1, data=b"\x01\xab", is_extended_id=False))
    assert os.read(master, 100) == b"t0A1201AB\r"
    bus.shutdown()


def test_closed_channel_is_a_bus_error(pty):
    master, path = pty
    bus = BufferedSlcanBus(path)
    os.read(master, 100)
    os.close(master)
    with pytest.raises(can.CanOperationError):
        for _ in range(10):
            bus.recv(0.05)
    bus.shutdown()


def test_drain_hands_over_what_recv_would_one_by_one(pty):
    master, path = pty
    bus = BufferedSlcanBus(path)
    os.read(master, 100)
    assert bus.drain(0.01, 10, []) == []  # nothing waiting: back after the timeout
    lines = b"".join(b"t0A08%016X\r" % i for i in range(5)) + b"nonsense\rt0B2\r"
    os.write(master, lines[:17])  # a frame split across writes
    os.write(master, lines[17:])
    got = bus.drain(0.5, 3, [])
    got = bus.drain(0.5, 10, got)
    assert [int.from_bytes(m.data, "big") for m in got] == list(range(5))
    assert bus.malformed == 2
    os.write(master, b"t0A08DEADBEEF00112233\rt0B1201AB\r")
    bus.set_filters([{"can_id": 0x0B1, "can_mask": 0x7FF}])  # software filter: recv's path
    assert [m.arbitration_id for m in bus.drain(0.5, 10, [])] == [0x0B1]
    bus.shutdown()
