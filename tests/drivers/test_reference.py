"""The logs' own navigation solutions: Euler angles, angle interpolation, a synthetic .tlog with
two boots, and on the real logs the rates, time bases and agreement of the GNSS with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.mavlink import mavlink
from drivers.reference import (
    EKF_POS_HORIZ_ABS,
    Reference,
    accuracy,
    euler_from_quaternion,
    interp,
    ned_of,
    read_reference,
)
from drivers.replay import ReplaySource
from drivers.samples import GnssFix, ImuSample
from drivers.tlog import TlogWriter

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


def test_tlog_reference_only_where_the_ekf_has_an_absolute_position_on_the_fixes_datum(
        tmp_path):
    """GLOBAL_POSITION_INT before the EKF's POS_HORIZ_ABS (altitude 0, as ArduPilot sends it
    before its origin) is dropped; the MSL altitude moves to the ellipsoid by the GPS_RAW_INT
    separation (alt_ellipsoid − alt = 30 m)."""
    mav = mavlink.MAVLink(None, 1, 1)
    p = tmp_path / "ekf.tlog"
    with TlogWriter(p) as w:
        for k, t in enumerate(np.arange(1.0, 20.0, 0.1)):
            ms = round(float(t) * 1000)
            have_abs = t >= 8.0
            flags = 0x27 | (EKF_POS_HORIZ_ABS if have_abs else 0)
            w.write(mav.ekf_status_report_encode(flags, 0, 0, 0, 0, 0).pack(mav), k * 0.01)
            w.write(mav.gps_raw_int_encode(ms * 1000, 3, 473977419, 85455938, 488000, 100, 100,
                                           0, 0, 10, alt_ellipsoid=518000).pack(mav), k * 0.01)
            w.write(mav.global_position_int_encode(ms, 473977419, 85455938,
                                                   488000 if have_abs else 0, 0, 0, 0, 0,
                                                   0).pack(mav), k * 0.01)
            w.write(mav.attitude_encode(ms, 0.0, 0.0, 1.0, 0, 0, 0).pack(mav), k * 0.01)
    ref = read_reference(p)
    assert ref.t_s[0] == pytest.approx(8.0) and ref.alt_datum == "ellipsoid"
    np.testing.assert_allclose(ref.alt_m, 518.0)


def test_accuracy_rmse_on_the_overlapping_boot_with_wrapped_angles():
    t = np.arange(0.0, 10.0, 0.5)
    lat0, lon0 = 47.0, 8.0
    rpy = np.tile([0.0, 0.0, math.pi - 0.01], (len(t), 1))
    ref = Reference(t, np.full(len(t), lat0), np.full(len(t), lon0), np.full(len(t), 500.0),
                    np.zeros((len(t), 3)), rpy, "ellipsoid", "test")
    # the estimate: 3 m north, 4 m east, 2 m up of the reference, yaw 0.02 rad across ±π
    north = ned_of(np.array([lat0 + 1e-4]), np.array([lon0]), np.array([500.0]),
                   (lat0, lon0, 500.0))[0, 0]
    east = ned_of(np.array([lat0]), np.array([lon0 + 1e-4]), np.array([500.0]),
                  (lat0, lon0, 500.0))[0, 1]
    dlat, dlon = 3.0 / north * 1e-4, 4.0 / east * 1e-4
    est_rpy = np.tile([0.01, -0.02, -math.pi + 0.01], (len(t), 1))
    # a first, shorter boot at the same boot times must not be compared
    tt = np.concatenate([t[:4], t])
    est = (np.full(len(tt), lat0 + dlat), np.full(len(tt), lon0 + dlon), np.full(len(tt), 502.0))
    est_rpy = np.vstack([np.tile([1.0, 1.0, 1.0], (4, 1)), est_rpy])
    a = accuracy(tt, *est, est_rpy, ref)
    assert a.n == len(t) and a.span_s == pytest.approx(9.5)
    assert a.horizontal_m == pytest.approx(5.0, rel=2e-3)
    assert a.vertical_m == pytest.approx(2.0, abs=1e-3)
    assert (a.roll_deg, a.pitch_deg) == pytest.approx((math.degrees(0.01), math.degrees(0.02)))
    assert a.yaw_deg == pytest.approx(math.degrees(0.02), rel=1e-6)
    with pytest.raises(ValueError, match="outside"):
        accuracy(t + 100.0, *(x[4:] for x in est), est_rpy[4:], ref)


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
    ("arducopter_sitl_543s.tlog", 501, 1), ("ardurover_sitl_10hz_302s.tlog", 262, 2)])
def test_real_tlogs_gnss_against_reference(real_logs, name, duration_s, boots):
    """The reference starts where the autopilot's EKF first reports an absolute position
    (~42 s into both logs); from there the fixes agree with it horizontally and vertically
    (before it, the rover's GLOBAL_POSITION_INT altitude was ~0 m instead of 1583 m)."""
    p = real_log(real_logs, name)
    ref = read_reference(p)
    assert ref.t_s[-1] - ref.t_s[0] == pytest.approx(duration_s, abs=2)
    assert np.all(np.diff(ref.t_s) > 0)
    assert (f"boot 2 of {boots}" in ref.source) == (boots > 1)
    assert "EKF_STATUS_REPORT" in ref.source
    out, c = _replay(p)
    fixes = [x for x in out if isinstance(x, GnssFix)]
    tg = np.array([x.t_s for x in fixes])
    inside = [f for f, t in zip(fixes, tg, strict=True) if ref.t_s[0] <= t <= ref.t_s[-1]]
    assert len(inside) > 0.8 * (ref.t_s[-1] - ref.t_s[0]) * 4  # fixes at ≥ 4 Hz
    h = _horizontal_m(inside, ref)
    assert np.all(np.isfinite(h)) and np.max(h) < 3.0
    dz = np.array([x.alt_m for x in inside]) - ref.position_at(
        np.array([x.t_s for x in inside]))[:, 2]
    assert np.max(np.abs(dz)) < 3.0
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
