"""Across processes, loopback only: slcan over a pty, and MAVLink over UDP with and without
signing. The simulated bridge/autopilot runs in a second process (``python -m sinsd.cli.sim``).
No timed assertions: every wait is bounded and only guards against a hang."""

from __future__ import annotations

import subprocess
import time

import numpy as np

from drivers.bridge import BridgeDecoder
from drivers.can_source import CanBridgeSource
from drivers.mavlink import MavlinkDecoder
from drivers.mavlink_source import MavlinkSource
from drivers.samples import GnssFix, ImuSample
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.sim.bridge import SimBridge
from tests.conftest import PYTHON

KEY = bytes(range(100, 132))


def _spawn(args, env):
    return subprocess.Popen([PYTHON, "-m", "sinsd.cli.sim", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def test_slcan_over_pty_from_a_second_process(subprocess_env):
    import serial  # noqa: F401 - a dependency (python-can's slcan needs it); fail if absent
    proc = _spawn(["--pty", "--scenario", "circle", "--seed", "4", "--duration", "3",
                   "--speed", "3", "--ctr0", "4294967000", "--faults", "crc=0.002"],
                  subprocess_env)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), (path, proc.stderr.read() if proc.poll() else "")
        src = CanBridgeSource(interface="slcan", channel=path, bitrate=1_000_000,
                              backoff_initial_s=0.05, backoff_max_s=0.2)
        src.open()
        assert src.bus is not None
        items = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            items += src.poll(0.1)
        items += src.poll(0.2)
        # the sim has exited and closed the pty: polling keeps counting, never raises
        for _ in range(3):
            items += src.poll(0.05)
        src.close()
    finally:
        _, err = _stop(proc)
    assert proc.returncode == 0, err
    samples = [s for s in items if isinstance(s, ImuSample)]
    c = src.counters
    assert len(samples) > 2000, (c, err)
    assert c.rejected.get("crc", 0) > 0
    # bit-for-bit the same values as the same simulation decoded in this process
    sb = SimBridge(scenario="circle", seed=4, ctr0=4294967000, faults=None)
    ref = {s.sample_index: s for s in BridgeDecoder().feed_messages(sb.messages_until(3.0))}
    for s in samples:
        r = ref[s.sample_index]
        assert s.t_s == r.t_s
        assert np.array_equal(s.accel_mps2, r.accel_mps2)
        assert np.array_equal(s.gyro_radps, r.gyro_radps)


def _mavlink_run(env, tmp_path, *, sender_key: bytes | None, receiver_key: bytes | None,
                 record: bool = False):
    src = MavlinkSource(url="udpin:127.0.0.1:0",
                        decoder=MavlinkDecoder(signing_key=receiver_key),
                        record_path=str(tmp_path / "rec.tlog") if record else None)
    src.open()
    port = src.local_address[1]
    args = ["--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "2", "--speed", "4",
            "--imu-rate", "100", "--gnss-rate", "5"]
    if sender_key is not None:
        kf = tmp_path / "sender.key"
        kf.write_bytes(sender_key)
        args += ["--signing-key", str(kf)]
    proc = _spawn(args, env)
    items = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            items += src.poll(0.1)
        items += src.poll(0.3)
    finally:
        _, err = _stop(proc)
        src.close()
    assert proc.returncode == 0, err
    return src, items


def test_mavlink_udp_unsigned(subprocess_env, tmp_path):
    src, items = _mavlink_run(subprocess_env, tmp_path, sender_key=None, receiver_key=None,
                              record=True)
    imu = [s for s in items if isinstance(s, ImuSample)]
    fixes = [f for f in items if isinstance(f, GnssFix)]
    assert len(imu) >= 150 and len(fixes) >= 10
    assert imu[0].source == "SCALED_IMU"
    assert np.all(np.diff([s.t_s for s in imu]) > 0)
    assert abs(fixes[0].lat_deg - DEFAULT_ORIGIN.lat_deg) < 1e-3 and fixes[0].fix_type == 3
    assert not src.counters.rejected
    # what was recorded replays to the same samples
    from drivers.replay import ReplaySource

    rp = ReplaySource(path=tmp_path / "rec.tlog")
    rp.open()
    again = []
    while not rp.eof:
        again += rp.poll()
    a = [s for s in again if isinstance(s, ImuSample)]
    assert [s.t_s for s in a] == [s.t_s for s in imu]
    assert all(np.array_equal(x.accel_mps2, y.accel_mps2) for x, y in zip(a, imu, strict=True))


def test_mavlink_udp_signed(subprocess_env, tmp_path):
    src, items = _mavlink_run(subprocess_env, tmp_path, sender_key=KEY, receiver_key=KEY)
    assert sum(isinstance(s, ImuSample) for s in items) >= 150
    assert not src.counters.rejected


def test_mavlink_udp_unsigned_rejected_when_key_set(subprocess_env, tmp_path):
    src, items = _mavlink_run(subprocess_env, tmp_path, sender_key=None, receiver_key=KEY)
    assert items == []
    assert src.counters.rejected["signature"] >= 150


def test_mavlink_udp_wrong_key_rejected(subprocess_env, tmp_path):
    src, items = _mavlink_run(subprocess_env, tmp_path, sender_key=bytes(32), receiver_key=KEY)
    assert items == []
    assert src.counters.rejected["signature"] >= 150


def test_mavlink_tcp_from_a_second_process_and_peer_hangup(subprocess_env):
    src = MavlinkSource(url="tcpin:127.0.0.1:0")
    src.open()
    port = src.local_address[1]
    proc = _spawn(["--mavlink", f"tcp:127.0.0.1:{port}", "--duration", "1", "--speed", "4"],
                  subprocess_env)
    items = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            items += src.poll(0.1)
        for _ in range(5):
            items += src.poll(0.05)  # the peer has gone: counted, no busy loop, no raise
    finally:
        _, err = _stop(proc)
        src.close()
    assert proc.returncode == 0, err
    assert sum(isinstance(s, ImuSample) for s in items) >= 90
    assert src.counters["disconnects"] == 1 and not src.counters.rejected


def test_mavlink_serial_over_a_pty_with_garbage_and_hangup():
    """A serial MAVLink link (pymavlink's mavserial through pyserial) on a pseudo-terminal,
    given as ``device,baud``: every packet arrives in order through line garbage, and a
    hang-up (the other end closes) is counted as a bus error and retried, never raised."""
    import os
    import tty

    from drivers.mavlink import mavlink

    master, slave = os.openpty()
    tty.setraw(master)
    src = MavlinkSource(url=f"{os.ttyname(slave)},57600", backoff_initial_s=0.01)
    src.open()
    mav = mavlink.MAVLink(None, 1, 1)
    items = []
    try:
        for i in range(300):
            msg = mavlink.MAVLink_scaled_imu_message(1000 + 10 * i, 10, -20, -1000, 5, -6, 7,
                                                     0, 0, 0, 3150)
            os.write(master, bytes(msg.pack(mav)) + (b"\x00\xfe\x55" if i % 7 == 3 else b""))
            mav.seq = (mav.seq + 1) % 256
            if i % 10 == 9:
                items += src.poll(0.05)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(items) < 300:
            items += src.poll(0.05)
        imu = [s for s in items if isinstance(s, ImuSample)]
        assert [round(s.t_s * 1000) for s in imu] == [1000 + 10 * i for i in range(300)]
        assert src.counters.accepted == 300 and src.counters["bus_errors"] == 0
        assert src._conn is not None and src._conn.port.baudrate == 57600
        os.close(master)
        master = -1
        for _ in range(5):
            assert src.poll(0.05) == []
        assert src.counters["bus_errors"] >= 1
    finally:
        src.close()
        if master >= 0:
            os.close(master)
        os.close(slave)
