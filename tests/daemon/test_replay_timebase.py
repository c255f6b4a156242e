"""A replay of a live run's two recordings — the IMU's CAN log and a separate GNSS link's
.tlog — puts the fixes on the IMU's time base as the live daemon did, from the host receive
times the two logs hold (sinsd/daemon/timebase.py, drivers/replay.py)."""

from __future__ import annotations

import logging

import can
import numpy as np
import pytest

from drivers.mavlink import mavlink
from drivers.replay import ReplaySource
from drivers.samples import GnssFix, ImuSample
from drivers.tlog import TlogWriter
from sinsd.cli.replay import replay_config
from sinsd.config import load_config
from sinsd.daemon.inputs import Inputs, make_sources
from sinsd.daemon.timebase import SETTLE_S, TimeBaseMap
from sinsd.sim.bridge import FaultPlan, SimBridge

T_HOST0 = 1.7e9  # host wall clock at sim time 0, s
BOOT_S = 777.0  # the GNSS link's clock at sim time 0, s
DURATION_S, GNSS_HZ, DELAY_S = 4.0, 5.0, 0.11
IMU_LAT_S, GNSS_LAT_S = 0.002, 0.003  # the links' smallest host receive latencies


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """(IMU .blf, GNSS .tlog, the fixes' arrival times on the IMU's clock): the bridge's
    frames received at T_HOST0 + t + latency, the receiver's GPS_RAW_INT stamped
    ``time_usec`` = arrival + BOOT_S and received at T_HOST0 + arrival + latency; latencies
    their minimum plus an exponential wait (mean 1 ms) — what the recorders write."""
    tmp = tmp_path_factory.mktemp("rec")
    rng = np.random.default_rng(4)
    msgs = SimBridge(scenario="static", seed=3, faults=FaultPlan()).messages_until(DURATION_S)
    for m in msgs:
        m.timestamp = T_HOST0 + m.timestamp + IMU_LAT_S + rng.exponential(1e-3)
    blf = tmp / "sinsd-imu.blf"
    with can.Logger(str(blf)) as log:
        for m in msgs:
            log(m)
    mav = mavlink.MAVLink(None, 1, 1)
    arrivals = np.arange(1, int(DURATION_S * GNSS_HZ)) / GNSS_HZ + DELAY_S
    tlog = tmp / "sinsd-gnss.tlog"
    with TlogWriter(tlog) as w:
        for ta in arrivals:
            gps = mavlink.MAVLink_gps_raw_int_message(
                round((ta + BOOT_S) * 1e6), 3, 564700000, 849500000, 150_000, 120, 180, 0, 0,
                10, alt_ellipsoid=150_000, h_acc=1500, v_acc=2500, vel_acc=100)
            w.write(bytes(gps.pack(mav)), t_s=T_HOST0 + ta + GNSS_LAT_S + rng.exponential(1e-3))
    return blf, tlog, arrivals


def _drain(src) -> list:
    out = []
    while not src.eof:
        out += src.poll()
    return out


def test_replayed_fixes_land_at_their_imu_times(recordings):
    """Each fix replayed is at its arrival time on the IMU's clock, to within the links'
    latency difference (1 ms here) plus their jitter; those that came before both clocks'
    offsets settled are dropped and counted, as live. Without the map a fix keeps the
    receiver's clock, 777 s away."""
    blf, tlog, arrivals = recordings
    src = ReplaySource(path=blf, gnss_path=tlog, time_map=TimeBaseMap())
    src.open()
    got = _drain(src)
    fixes = [f for f in got if isinstance(f, GnssFix)]
    unmapped = src.counters["gnss.time_unmapped"]
    assert len(fixes) + unmapped == arrivals.size
    assert 1 <= unmapped <= (SETTLE_S + 0.5) * GNSS_HZ
    t = np.array([f.t_s for f in fixes])
    np.testing.assert_allclose(t, arrivals[unmapped:], atol=3e-3)
    assert src.time_map.shift_s == pytest.approx(-BOOT_S + GNSS_LAT_S - IMU_LAT_S, abs=1e-3)
    imu = [s.t_s for s in got if isinstance(s, ImuSample)]
    assert imu[0] < t[0] and imu[-1] > t[-1]  # the same clock as the samples
    plain = ReplaySource(path=blf, gnss_path=tlog)
    plain.open()
    raw = [f.t_s for f in _drain(plain) if isinstance(f, GnssFix)]
    np.testing.assert_allclose(raw, arrivals + BOOT_S, atol=1e-6)


def test_sinsd_replay_with_a_gnss_log_maps_its_times(recordings, caplog):
    """``sinsd replay IMU.blf --gnss GNSS.tlog``'s sources map the fixes and log the shift."""
    blf, tlog, arrivals = recordings
    cfg = replay_config(load_config(None), str(blf), "max", str(tlog))
    inp = Inputs(make_sources(cfg))
    inp.sources[0][1].open()
    with caplog.at_level(logging.INFO, logger="sinsd.daemon.inputs"):
        got = []
        while not inp.eof:
            got += inp.poll(0.0)
    fixes = [f for f in got if isinstance(f, GnssFix)]
    unmapped = inp.counters()["imu.replay.gnss.time_unmapped"]
    assert fixes and len(fixes) + unmapped == arrivals.size
    np.testing.assert_allclose([f.t_s for f in fixes], arrivals[unmapped:], atol=3e-3)
    lines = [r.getMessage() for r in caplog.records if "onto the IMU's" in r.getMessage()]
    assert len(lines) == 1 and "(host receive times recorded in the logs)" in lines[0]
    assert abs(float(lines[0].split(":")[-1].split()[0]) + BOOT_S) < 0.01
    inp.close()


def test_a_time_map_needs_a_gnss_log(recordings):
    with pytest.raises(ValueError, match="time_map"):
        ReplaySource(path=recordings[0], time_map=TimeBaseMap())
