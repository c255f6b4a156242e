"""PX4 ULog: the format sniffer and bad files on synthetic bytes (pyulog cannot write logs);
units, record accounting, rates and agreement with PX4's own solution on the real log."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.logformat import (
    ATTITUDE_PRIOR_SD_RAD,
    UNALIGNED_ATTITUDE_PRIOR_SD_RAD,
    AutopilotLogSource,
    log_format,
)
from drivers.reference import read_reference
from drivers.samples import AttitudePrior, Counters, GnssFix, ImuSample
from drivers.ulog import _attitude_sd, read_ulog

from .conftest import accounted, real_log

PX4 = "px4_pixhawk6c_quad_62s.ulg"


def test_sniffed_by_magic_then_name(tmp_path):
    p = tmp_path / "x.log"
    p.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(8))
    assert log_format(p) == "ulog"
    q = tmp_path / "y.ulg"
    q.write_bytes(b"")
    assert log_format(q) == "ulog"
    r = tmp_path / "z.txt"
    r.write_bytes(b"hello")
    with pytest.raises(ValueError, match="unknown log format"):
        log_format(r)


def test_a_file_that_is_not_a_ulog_is_a_value_error(tmp_path):
    p = tmp_path / "bad.ulg"
    p.write_bytes(b"not a ulog at all" * 10)
    with pytest.raises(ValueError, match="not a readable ULog"):
        read_ulog(p, counters=Counters())


def test_attitude_prior_sd_follows_the_in_flight_heading_alignment():
    flags = {"timestamp": np.array([2_000_000, 1_000_000, 3_000_000], dtype=np.uint64),
             "cs_mag_aligned_in_flight": np.array([1, 0, 0], dtype=np.uint8)}
    sd = _attitude_sd(flags, np.array([0.5, 1.5, 2.0, 2.5, 3.5]))
    lo, hi = ATTITUDE_PRIOR_SD_RAD, UNALIGNED_ATTITUDE_PRIOR_SD_RAD
    np.testing.assert_array_equal(sd, [hi, hi, lo, lo, hi])
    np.testing.assert_array_equal(_attitude_sd(None, np.array([1.0])), [lo])


@pytest.mark.realdata
def test_real_px4_attitude_priors_loose_until_ekf2_aligns_its_heading(real_logs):
    """EKF2 re-aligned its heading in flight at t = 94.55 s (and reset it by 18° at 94.69 s):
    the priors before carry the unaligned σ, those after the aligned one."""
    items = read_ulog(real_log(real_logs, PX4), counters=Counters(), attitude=True)
    att = [x for x in items if isinstance(x, AttitudePrior)]
    before = {x.sigma_rad for x in att if x.t_s < 94.5}
    after = {x.sigma_rad for x in att if 95.0 < x.t_s < 110.0}
    assert before == {UNALIGNED_ATTITUDE_PRIOR_SD_RAD} and after == {ATTITUDE_PRIOR_SD_RAD}


@pytest.fixture(scope="module")
def px4(real_logs):
    from pyulog import ULog

    p = real_log(real_logs, PX4)
    c = Counters()
    got = read_ulog(p, counters=c)
    return p, ULog(str(p)), got, c


@pytest.mark.realdata
def test_real_px4_imu_rate_time_and_gravity(px4):
    _, _, got, _ = px4
    s = [x for x in got if isinstance(x, ImuSample)]
    t = np.array([x.t_s for x in s])
    assert len(s) == 13511 and np.all(np.diff(t) > 0)
    assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(218, rel=0.02)
    assert t[-1] - t[0] == pytest.approx(62, abs=1.0)
    assert 60 < t[0] < 100  # seconds since boot, not since the log's start
    rest = np.linalg.norm([x.accel_mps2 for x in s if x.t_s < t[0] + 3.0], axis=1)
    assert np.mean(rest) == pytest.approx(9.81, abs=0.3)
    assert np.mean([x.accel_mps2[2] for x in s if x.t_s < t[0] + 3.0]) < -9.0  # FRD: z down


@pytest.mark.realdata
def test_real_px4_gnss_units_and_reference(px4):
    p, ulog, got, _ = px4
    g = [x for x in got if isinstance(x, GnssFix)]
    raw = ulog.get_dataset("vehicle_gps_position").data
    assert len(g) == len(raw["lat"]) == 124
    assert g[0].lat_deg == pytest.approx(raw["lat"][0] * 1e-7, abs=1e-12)
    assert g[0].alt_m == pytest.approx(raw["alt_ellipsoid"][0] * 1e-3)
    assert g[0].h_acc_m == pytest.approx(float(raw["eph"][0]))
    tg = np.array([x.t_s for x in g])
    assert (len(tg) - 1) / (tg[-1] - tg[0]) == pytest.approx(2.0, rel=0.05)
    ref = read_reference(p)
    assert ref.alt_datum == "ellipsoid"
    d = np.array([[x.lat_deg, x.lon_deg, x.alt_m] for x in g]) - ref.position_at(tg)
    north = np.radians(d[:, 0]) * 6.371e6
    east = np.radians(d[:, 1]) * 6.371e6 * math.cos(math.radians(g[0].lat_deg))
    assert np.nanmax(np.hypot(north, east)) < 3.0 and np.nanmax(np.abs(d[:, 2])) < 3.0
    assert np.sum(np.isfinite(north)) > 0.9 * len(g)


@pytest.mark.realdata
def test_real_px4_every_record_accounted(px4):
    _, ulog, got, c = px4
    assert accounted(c)
    assert c.received == sum(len(d.data["timestamp"]) for d in ulog.data_list)
    assert c.accepted == len(got) == c["samples"] + c["fixes"]
    # the flight clips: flagged "clipped" (kept), never "saturated" (which epochs drop)
    assert c.flagged.get("clipped", 0) > 0 and "saturated" not in c.flagged


@pytest.mark.realdata
def test_real_px4_through_the_source_and_decode(px4, subprocess_env):
    import json
    import subprocess
    import sys

    p, _, got, c = px4
    src = AutopilotLogSource(path=p, batch=1000)
    src.open()
    out = []
    while not src.eof:
        out += src.poll()
    assert [x.t_s for x in out] == [x.t_s for x in got] and dict(src.counters) == dict(c)
    r = subprocess.run([sys.executable, "-m", "sinsd.cli.decode", str(p), "--json",
                        "--summary-only"], capture_output=True, text=True, env=subprocess_env,
                       timeout=120, check=True)
    summary = json.loads(r.stdout.splitlines()[-1])["summary"]
    assert summary["received"] == c.received and summary["accepted"] == c.accepted
