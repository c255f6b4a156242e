"""The logs' own navigation solutions: Euler angles, angle interpolation, a synthetic .tlog with
two boots, and on the real logs the rates, time bases and agreement of the GNSS with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.mavlink import TlogWriter, mavlink
from drivers.reference import euler_from_quaternion, interp, read_reference
from drivers.replay import ReplaySource
from drivers.samples import GnssFix, ImuSample

from .conftest import real_log


def test_euler_from_quaternion_zyx():
    r, p, y = 0.1, -0.2, 2.5
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (r, p, y) for f in (math.cos, math.sin))
    q = np.array([[cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                   cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]])
    np.testing.assert_allclose(euler_from_quaternion(q), [[r, p, y]], atol=1e-12)


def test_angle_interpolation_crosses_pi_and_is_nan_outside():
    y = interp(np.array([-1.0, 0.5, 2.0]), np.array([0.0, 1.0]),
               np.array([math.pi - 0.1, -math.pi + 0.1]), angle=True)
    assert math.isnan(y[0]) and math.isnan(y[2])
    assert abs(abs(y[1]) - math.pi) < 1e-9


def _tlog_two_boots(path, boots=((0.0, 5.0), (0.0, 20.0))):
    mav = mavlink.MAVLink(None, 1, 1)
    gcs = mavlink.MAVLink(None, 250, 250)
    with TlogWriter(path) as w:
        k = 0
        for b, (t0, t1) in enumerate(boots):
            for t in np.arange(t0, t1, 0.1):
                ms = round(float(t) * 1000) + 1000
                # no origin (lat = lon = 0) during the first second
                lat, lon = (0, 0) if t < 1.0 else (473977419 + b * 1000, 85455938)
                w.write(mav.global_position_int_encode(ms, lat, lon, 488000, 0, 100, -200,
                                                       50, 0).pack(mav), k * 0.01)
                w.write(mav.attitude_encode(ms, 0.1, 0.2, 3.0, 0, 0, 0).pack(mav), k * 0.01)
                w.write(gcs.attitude_encode(ms, 9, 9, 9, 0, 0, 0).pack(gcs), k * 0.01)
                k += 1


def test_tlog_reference_longest_boot_units_and_source_system(tmp_path):
    p = tmp_path / "two.tlog"
    _tlog_two_boots(p)
    ref = read_reference(p)
    assert "boot 2 of 2" in ref.source and ref.alt_datum == "msl"
    assert ref.t_s[0] == pytest.approx(2.0) and ref.t_s[-1] == pytest.approx(20.9)
    assert np.all(np.diff(ref.t_s) > 0)
    assert ref.lat_deg[0] == pytest.approx(47.3978419) and ref.alt_m[0] == pytest.approx(488.0)
    np.testing.assert_allclose(ref.vel_ned_mps[0], [1.0, -2.0, 0.5])
    np.testing.assert_allclose(ref.rpy_rad[5], [0.1, 0.2, 3.0], atol=1e-6)  # not system 250


def _replay(path):
    src = ReplaySource(path=path)
    src.open()
    out = []
    while not src.eof:
        out += src.poll()
    return out, src.counters


def _horizontal_m(fixes, ref):
    tg = np.array([x.t_s for x in fixes])
    d = np.array([[x.lat_deg, x.lon_deg] for x in fixes]) - ref.position_at(tg)[:, :2]
    return np.hypot(np.radians(d[:, 0]) * 6.371e6,
                    np.radians(d[:, 1]) * 6.371e6 * math.cos(math.radians(fixes[-1].lat_deg)))


@pytest.mark.realdata
@pytest.mark.parametrize("name, duration_s, boots", [
    ("arducopter_sitl_543s.tlog", 534, 1), ("ardurover_sitl_10hz_302s.tlog", 294, 2)])
def test_real_tlogs_gnss_against_reference(real_logs, name, duration_s, boots):
    p = real_log(real_logs, name)
    ref = read_reference(p)
    assert ref.t_s[-1] - ref.t_s[0] == pytest.approx(duration_s, abs=2)
    assert np.all(np.diff(ref.t_s) > 0)
    assert (f"boot 2 of {boots}" in ref.source) == (boots > 1)
    out, c = _replay(p)
    fixes = [x for x in out if isinstance(x, GnssFix)]
    h = _horizontal_m(fixes, ref)
    assert np.sum(np.isfinite(h)) > 0.9 * len(fixes) and np.nanmax(h) < 3.0
    assert c.received == c.accepted + c["ignored"] + sum(c.rejected.values())
    assert any(isinstance(x, ImuSample) for x in out)


@pytest.mark.realdata
def test_real_dataflash_reference_is_the_ekf(real_logs):
    ref = read_reference(real_log(real_logs, "arducopter33_erle_pxf_152s.BIN"))
    assert ref.source == "EKF1 + AHR2" and ref.alt_datum == "msl"
    assert (len(ref.t_s) - 1) / (ref.t_s[-1] - ref.t_s[0]) == pytest.approx(60, rel=0.02)
    assert np.all(np.isfinite(ref.rpy_rad)) and np.all(np.isfinite(ref.vel_ned_mps))


@pytest.mark.realdata
def test_real_ulog_reference_rates(real_logs):
    ref = read_reference(real_log(real_logs, "px4_pixhawk6c_quad_62s.ulg"))
    assert (len(ref.t_s) - 1) / (ref.t_s[-1] - ref.t_s[0]) == pytest.approx(5, rel=0.02)
    assert np.sum(np.isfinite(ref.rpy_rad[:, 2])) > 0.95 * len(ref.t_s)
