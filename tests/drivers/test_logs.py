"""Logs: every python-can format and .tlog read back to the live decode; recording a live
source and replaying it gives the same samples bit for bit; paced replay; ``sinsd decode``."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from drivers.bridge import BridgeDecoder
from drivers.can_source import CanBridgeSource
from drivers.replay import ReplaySource, log_kind
from drivers.samples import GnssFix, ImuSample
from sinsd.sim.bridge import FaultPlan, SimBridge

FORMATS = [".asc", ".blf", ".log", ".trc", ".csv", ".asc.gz", ".log.gz"]


def sim_msgs(seconds=1.0, faults=None):
    sb = SimBridge(scenario="accel", seed=2, faults=faults or FaultPlan(crc=0.01, dlc=0.005))
    return sb.messages_until(seconds)


def as_array(samples):
    return np.array([[s.t_s, s.sample_index, *s.accel_mps2, *s.gyro_radps] for s in samples
                     if isinstance(s, ImuSample)])


def replay_all(path, **kw):
    src = ReplaySource(path=path, **kw)
    src.open()
    out = []
    while not src.eof:
        out += src.poll()
    src.close()
    return out, src.counters


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_can_log_format_reads_back(tmp_path, suffix):
    msgs = sim_msgs()
    path = tmp_path / f"bridge{suffix}"
    with can.Logger(str(path)) as log:
        for m in msgs:
            log(m)
    live = BridgeDecoder()
    ref = live.feed_messages(msgs)
    live.flush()
    got, counters = replay_all(path)
    assert as_array(got).tobytes() == as_array(ref).tobytes()
    assert dict(counters) == dict(live.counters)


def test_tlog_reads_back_through_replay(tmp_path, subprocess_env):
    import subprocess
    import sys

    path = tmp_path / "sim.tlog"
    subprocess.run([sys.executable, "-m", "sinsd.cli.sim", "--out", str(path), "--duration",
                    "2", "--imu-message", "HIGHRES_IMU"], check=True, env=subprocess_env,
                   timeout=120)
    got, counters = replay_all(path)
    imu = [s for s in got if isinstance(s, ImuSample)]
    assert len(imu) == 200 and imu[0].source == "HIGHRES_IMU"
    assert sum(isinstance(f, GnssFix) for f in got) == 20  # GPS_RAW_INT + GPS_INPUT at 5 Hz
    assert not counters.rejected


def test_live_recording_replays_bit_for_bit(tmp_path):
    msgs = sim_msgs(2.0)
    rec = tmp_path / "live.blf"
    tx = can.Bus(interface="virtual", channel="rec-test")
    rx = can.Bus(interface="virtual", channel="rec-test")
    src = CanBridgeSource(bus=rx, record_path=str(rec))
    src.open()
    live = []
    for i in range(0, len(msgs), 500):
        for m in msgs[i:i + 500]:
            tx.send(m)
        live += src.poll(0.0)
    live += src.poll(0.0)
    src.close()
    tx.shutdown()
    rx.shutdown()
    assert len(live) > 1500
    replayed, _ = replay_all(rec)
    n = len(live)  # the replay also flushes (finalises) at its end
    assert as_array(replayed[:n]).tobytes() == as_array(live).tobytes()


def test_paced_replay_follows_recorded_time_with_injected_clock(tmp_path):
    path = tmp_path / "paced.log"
    msgs = sim_msgs(1.0, faults=FaultPlan())
    with can.Logger(str(path)) as log:
        for m in msgs:
            log(m)
    now = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    src = ReplaySource(path=path, speed=2.0, clock=lambda: now[0], sleep=sleep)
    src.open()
    first = src.poll(0.1)  # 0.1 s of wall time at 2x = 0.2 s of log
    assert 0 < len(first) and all(s.t_s <= 0.2 + 1e-9 for s in first)
    total = list(first)
    while not src.eof:
        total += src.poll(0.1)
    assert now[0] - 100.0 == pytest.approx(0.5, abs=0.01)
    assert len(total) == len(BridgeDecoder().feed_messages(msgs))


def test_log_kind():
    assert log_kind("a.BLF") == "can" and log_kind("x.tlog") == "tlog"
    assert log_kind("x.asc.gz") == "can"
    with pytest.raises(ValueError, match=r"\.tlog"):
        log_kind("x.mp4")


def test_decode_cli_json_lines(tmp_path, capsys):
    from sinsd.cli.decode import main

    path = tmp_path / "d.asc"
    with can.Logger(str(path)) as log:
        for m in sim_msgs(0.2, faults=FaultPlan(crc=0.02)):
            log(m)
    assert main([str(path), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    samples, summary = lines[:-1], lines[-1]
    assert set(samples[0]) == {"t", "sample", "accel_mps2", "gyro_radps", "flags", "message"}
    assert samples[0]["message"] == "BRIDGE" and len(samples[0]["accel_mps2"]) == 3
    s = summary["summary"]
    assert set(s) == {"received", "accepted", "rejected", "flagged", "missing_samples"}
    assert s["rejected"]["crc"] > 0 and len(samples) == 164 - s["rejected"]["crc"]


def test_decode_cli_tlog_gnss_and_human_output(tmp_path, capsys, subprocess_env):
    import subprocess
    import sys

    from sinsd.cli.decode import main

    path = tmp_path / "g.tlog"
    subprocess.run([sys.executable, "-m", "sinsd.cli.sim", "--out", str(path), "--duration",
                    "1"], check=True, env=subprocess_env, timeout=120)
    assert main([str(path), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    g = [x["gnss"] for x in lines if "gnss" in x]
    assert g and set(g[0]) == {"t", "lat_deg", "lon_deg", "alt_m", "velocity_ned_mps",
                               "h_acc_m", "v_acc_m", "fix_type", "satellites"}
    assert g[0]["satellites"] > 0  # GPS_RAW_INT's satellites_visible
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "GNSS fix 3" in text and text.splitlines()[-3].startswith("received")
    assert main([str(tmp_path / "missing.asc")]) == 2


@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv", ".trc"])
def test_corrupt_text_log_loses_only_the_bad_lines(tmp_path, suffix):
    msgs = sim_msgs(0.5, faults=FaultPlan())
    path = tmp_path / f"bad{suffix}"
    with can.Logger(str(path)) as log:
        for m in msgs:
            log(m)
    lines = path.read_text().splitlines(keepends=True)
    mid = len(lines) // 2
    lines.insert(mid, "garbage line !!! 0x12 zz\n")
    lines[mid + 5] = lines[mid + 5][: len(lines[mid + 5]) // 2] + "\n"  # truncated record
    path.write_text("".join(lines))
    got, counters = replay_all(path)
    ref = BridgeDecoder().feed_messages(msgs)
    assert len(ref) - 1 <= len(got) <= len(ref)  # at most the truncated frame's sample
    if suffix != ".trc":  # python-can's TRC reader skips bad lines itself (it only logs them)
        assert counters.received >= len(msgs) and counters.rejected["bad_data"] >= 1
    assert counters.received == counters.accepted + sum(counters.rejected.values())


def test_split_links_replay_merged_by_recorded_time(tmp_path):
    """IMU over CAN and GNSS over its own MAVLink link, recorded side by side: the replay
    hands the fixes over between the IMU samples they were received among, drops (and
    counts) the GNSS link's IMU messages, and reports that decoder's counters as gnss.*."""
    from drivers.mavlink import mavlink
    from drivers.tlog import TlogWriter

    msgs = SimBridge(scenario="static", seed=1, faults=FaultPlan()).messages_until(2.0)
    t_host0 = 1.7e9
    for m in msgs:  # host receive time = bridge time + a fixed offset
        m.timestamp = t_host0 + m.timestamp if m.timestamp else t_host0
    can_path = tmp_path / "imu.blf"
    with can.Logger(str(can_path)) as log:
        for m in msgs:
            log(m)
    mav = mavlink.MAVLink(None, 1, 1)
    tlog = tmp_path / "gnss.tlog"
    fix_host = [t_host0 + 0.55, t_host0 + 1.35]
    with TlogWriter(tlog) as w:
        for k, th in enumerate(fix_host):
            gps = mavlink.MAVLink_gps_raw_int_message(
                int((th - t_host0) * 1e6), 3, 564700000, 849500000, 150_000, 120, 180, 0, 0,
                10, h_acc=1500, v_acc=2500, vel_acc=100)
            w.write(bytes(gps.pack(mav)), t_s=th)
            imu = mavlink.MAVLink_scaled_imu_message(k, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0)
            w.write(bytes(imu.pack(mav)), t_s=th + 0.01)
    got, counters = replay_all(can_path, gnss_path=tlog)
    fixes = [i for i, it in enumerate(got) if isinstance(it, GnssFix)]
    assert len(fixes) == 2
    imu = [it for it in got if isinstance(it, ImuSample)]
    assert all(it.source == "BRIDGE" for it in imu)
    alone, _ = replay_all(can_path)
    assert as_array(imu).tobytes() == as_array(alone).tobytes()  # IMU stream unchanged
    # each fix comes after the samples received before it and before those received after
    t_rx = {round(m.timestamp - t_host0, 6) for m in msgs}
    assert min(t_rx) < 0.55 < max(t_rx)
    for i, th in zip(fixes, fix_host, strict=True):
        before = [it.t_s for it in got[:i] if isinstance(it, ImuSample)]
        after = [it.t_s for it in got[i + 1:] if isinstance(it, ImuSample)]
        assert before and after
        assert max(before) <= th - t_host0 + 0.01 and min(after) >= th - t_host0 - 0.01
    assert counters["gnss.fixes"] == 2 and counters["gnss.imu_ignored"] == 2
    assert counters["samples"] == len(imu)
    with pytest.raises(ValueError, match="tlog"):
        ReplaySource(path=can_path, gnss_path=can_path)


def _gnss_tlog(path, t_host):
    from drivers.mavlink import mavlink
    from drivers.tlog import TlogWriter

    mav = mavlink.MAVLink(None, 1, 1)
    with TlogWriter(path) as w:
        gps = mavlink.MAVLink_gps_raw_int_message(1_000_000, 3, 564700000, 849500000, 150_000,
                                                  120, 180, 0, 0, 10, h_acc=1500)
        w.write(bytes(gps.pack(mav)), t_s=t_host)
    return path


def test_split_replay_keeps_the_main_logs_rejections(tmp_path):
    """Bad records of the CAN log are counted with a GNSS log merged in, as without one."""
    msgs = sim_msgs(0.5, faults=FaultPlan())
    path = tmp_path / "bad.log"
    with can.Logger(str(path)) as log:
        for m in msgs:
            log(m)
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(len(lines) // 2, "garbage line !!! 0x12 zz\n")
    path.write_text("".join(lines))
    alone, c_alone = replay_all(path)
    got, c = replay_all(path, gnss_path=_gnss_tlog(tmp_path / "g.tlog", msgs[10].timestamp))
    assert c_alone.rejected["bad_data"] >= 1
    assert c["rejected.bad_data"] == c_alone.rejected["bad_data"]
    assert c["received"] == c_alone["received"] and c["gnss.fixes"] == 1
    assert len(got) == len(alone) + 1


def test_split_replay_rejects_logs_on_different_time_bases(tmp_path, caplog):
    msgs = sim_msgs(0.5, faults=FaultPlan())
    asc = tmp_path / "imu.asc"  # python-can's ASC reader gives times relative to the start
    with can.Logger(str(asc)) as log:
        for m in msgs:
            m.timestamp += 1.7e9
            log(m)
    src = ReplaySource(path=asc, gnss_path=_gnss_tlog(tmp_path / "g.tlog", 1.7e9 + 0.2))
    with pytest.raises(ValueError, match="not on one time base"):
        src.open()
    # a truncated gzip: a clear error, not EOFError
    gz = tmp_path / "g.tlog.gz"
    import gzip

    gz.write_bytes(gzip.compress((tmp_path / "g.tlog").read_bytes())[:-6])
    with pytest.raises(ValueError, match="gzip"):
        ReplaySource(path=asc, gnss_path=gz).open()
    # an empty GNSS log: a warning, and the IMU log replays as alone
    empty = tmp_path / "e.tlog"
    empty.write_bytes(b"")
    got, c = replay_all(asc, gnss_path=empty)
    assert "no timed record" in caplog.text
    assert c["gnss.fixes"] == 0 and len(got) == len(replay_all(asc)[0])


def test_replay_decoder_must_match_the_log_format(tmp_path):
    from drivers.bridge import BridgeDecoder
    from drivers.mavlink import MavlinkDecoder

    with pytest.raises(ValueError, match=r"MavlinkDecoder for a \.tlog"):
        ReplaySource(path=tmp_path / "x.tlog", decoder=BridgeDecoder())
    with pytest.raises(ValueError, match="BridgeDecoder for a CAN log"):
        ReplaySource(path=tmp_path / "x.asc", decoder=MavlinkDecoder())
