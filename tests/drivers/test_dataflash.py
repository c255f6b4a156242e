"""ArduPilot DataFlash logs: a synthetic .bin (FMT-described records) for units, instance choice
and the record accounting; the real ArduCopter 3.3 log for rates, time base and agreement
with the EKF's own solution."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from drivers.dataflash import read_dataflash
from drivers.logformat import log_format
from drivers.reference import read_reference
from drivers.samples import Counters, GnssFix, ImuSample

from .conftest import accounted, real_log

HEAD = b"\xa3\x95"
IMU_T, GPS_T, GPA_T, IMU2_T = 130, 131, 132, 133
FORMATS = {  # type: (name, DataFlash format, columns)
    IMU_T: ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    GPS_T: ("GPS", "QBBBLLefff", "TimeUS,I,Status,NSats,Lat,Lng,Alt,Spd,GCrs,VZ"),
    GPA_T: ("GPA", "QBfff", "TimeUS,I,HAcc,VAcc,SAcc"),
    IMU2_T: ("IMU2", "Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
}
STRUCT = {"Q": "Q", "B": "B", "f": "f", "L": "i", "e": "i", "I": "I"}


def fmt_record(t: int) -> bytes:
    name, fmt, cols = FORMATS[t]
    length = 3 + struct.calcsize("<" + "".join(STRUCT[c] for c in fmt))
    return HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", t, length, name.encode(),
                                              fmt.encode(), cols.encode())


def rec(t: int, *values) -> bytes:
    return HEAD + bytes([t]) + struct.pack(
        "<" + "".join(STRUCT[c] for c in FORMATS[t][1]), *values)


def imu(t_us, inst=0, acc=(0.1, -0.2, -9.8), gyro=(0.01, 0.02, 0.03)):
    return rec(IMU_T, t_us, inst, *gyro, *acc)


def gps(t_us, inst=0, status=3, lat=47.3977419, lon=8.5455938, alt=488.5, spd=2.0, crs=90.0,
        vz=-0.5):
    return rec(GPS_T, t_us, inst, status, 11, round(lat * 1e7), round(lon * 1e7),
               round(alt * 100), spd, crs, vz)


def write_log(path, body: list[bytes]) -> None:
    path.write_bytes(b"".join(fmt_record(t) for t in FORMATS) + b"".join(body))


def items(path, **kw):
    c = Counters()
    got = read_dataflash(path, counters=c, **kw)
    return [x for x in got if isinstance(x, ImuSample)], \
        [x for x in got if isinstance(x, GnssFix)], c


def test_units_time_and_gpa_accuracies(tmp_path):
    p = tmp_path / "a.bin"
    write_log(p, [imu(1_000_000), gps(1_010_000), rec(GPA_T, 1_010_000, 0, 1.5, 2.5, 0.3),
                  imu(1_020_000)])
    s, g, c = items(p)
    assert [x.t_s for x in s] == [1.0, 1.02]
    np.testing.assert_allclose(s[0].accel_mps2, [0.1, -0.2, -9.8], rtol=1e-6)
    np.testing.assert_allclose(s[0].gyro_radps, [0.01, 0.02, 0.03], rtol=1e-6)
    (f,) = g
    assert f.t_s == pytest.approx(1.01)
    assert (f.lat_deg, f.lon_deg) == pytest.approx((47.3977419, 8.5455938), abs=1e-9)
    assert f.alt_m == pytest.approx(488.5)
    # 2 m/s on course 90° is due east; VZ is positive down
    np.testing.assert_allclose(f.velocity_ned_mps, [0.0, 2.0, -0.5], atol=1e-6)
    assert (f.h_acc_m, f.v_acc_m, f.vel_acc_mps) == pytest.approx((1.5, 2.5, 0.3))
    assert (f.fix_type, f.satellites) == (3, 11)
    assert accounted(c) and c["ignored"] == len(FORMATS) + 1  # FMT records and the GPA


def test_rejections_are_counted_by_reason_and_every_record_accounted(tmp_path):
    p = tmp_path / "b.bin"
    nan = math.nan
    write_log(p, [imu(1_000_000), imu(999_000), imu(1_000_000), imu(1_010_000, acc=(nan, 0, 0)),
                  imu(1_020_000, inst=1), gps(1_000_000, status=1), gps(1_100_000, lat=95.0),
                  b"\x00garbage\xa3", imu(1_030_000), gps(1_200_000)])
    s, g, c = items(p)
    assert [x.t_s for x in s] == [1.0, 1.03]
    assert len(g) == 1
    assert c.rejected == {"time_backwards": 2, "invalid": 2, "no_fix": 1, "bad_record": 1}
    assert c["bad_bytes"] == 9
    assert accounted(c)
    assert c.received == len(FORMATS) + 9 + 1  # records + one garbage run


def test_instance_choice_default_override_and_unknown(tmp_path):
    p = tmp_path / "c.bin"
    write_log(p, [imu(1_000_000, inst=1, acc=(1, 1, 1)), imu(1_001_000, inst=0),
                  rec(IMU2_T, 1002, 0, 0, 0, 2, 2, 2)])
    s, _, c = items(p)
    assert [x.t_s for x in s] == [1.001] and accounted(c) and c["ignored"] == len(FORMATS) + 2
    # instance 1: IMU with I = 1 (TimeUS) and the older IMU2 record type (TimeMS)
    s, _, _ = items(p, imu_instance=1)
    assert [x.t_s for x in s] == [1.0, 1.002]
    np.testing.assert_allclose([x.accel_mps2 for x in s], [[1, 1, 1], [2, 2, 2]])
    assert [x.source for x in s] == ["IMU", "IMU2"]
    with pytest.raises(ValueError, match="available: 0, 1"):
        items(p, imu_instance=5)


def test_sniffed_by_magic_bytes_whatever_the_name(tmp_path):
    p = tmp_path / "flight.dat"
    write_log(p, [imu(1)])
    assert log_format(p) == "dataflash"


@pytest.mark.realdata
def test_real_arducopter33_log(real_logs):
    p = real_log(real_logs, "arducopter33_erle_pxf_152s.BIN")
    s, g, c = items(p)
    t = np.array([x.t_s for x in s])
    assert len(s) == 7600 and np.all(np.diff(t) > 0)
    assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(50.0, rel=0.02)
    assert t[-1] - t[0] == pytest.approx(152.0, abs=1.0)
    assert 40 < t[0] < 60  # boot seconds (TimeMS), not zero-based
    tg = np.array([x.t_s for x in g])
    assert (len(tg) - 1) / (tg[-1] - tg[0]) == pytest.approx(5.0, rel=0.02)
    # GPS time is the boot-time field T, not TimeMS (GPS time of week, ~148000 s here)
    assert abs(tg[0] - t[0]) < 1.0
    acc = np.linalg.norm([x.accel_mps2 for x in s[:250]], axis=1)  # on the ground at start
    assert np.mean(acc) == pytest.approx(9.81, abs=0.3)
    assert all(x.fix_type >= 3 and x.satellites > 0 for x in g)
    assert accounted(c) and c.received == 74852 and not c.rejected
    ref = read_reference(p)
    d = np.array([[x.lat_deg, x.lon_deg, x.alt_m] for x in g]) - ref.position_at(tg)
    north, east = np.radians(d[:, 0]) * 6.371e6, np.radians(d[:, 1]) * 6.371e6 * math.cos(
        math.radians(g[0].lat_deg))
    assert np.nanmax(np.hypot(north, east)) < 5.0 and np.nanmax(np.abs(d[:, 2])) < 8.0
