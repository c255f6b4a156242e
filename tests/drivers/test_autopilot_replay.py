"""What a replay asks of the autopilot-log readers beyond ``sinsd decode``: the log's own
attitude as priors (ULog ``vehicle_attitude``, DataFlash ``ATT``), a DataFlash fix's accuracy
from HDop when the log has no ``GPA``, the readers' choices, the IMU rate, and paced
delivery on an injected clock."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from drivers.dataflash import UERE_M, read_dataflash
from drivers.logformat import (
    ATTITUDE_PRIOR_SD_RAD,
    AutopilotLogSource,
    imu_rate_hz,
    quaternion_from_euler,
)
from drivers.samples import AttitudePrior, Counters, GnssFix, ImuSample
from sinsd import quat

from .conftest import accounted, real_log

FMT = {140: ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
       141: ("GPS", "QBBBLLeffff", "TimeUS,I,Status,NSats,Lat,Lng,Alt,Spd,GCrs,VZ,HDop"),
       142: ("ATT", "Qfff", "TimeUS,Roll,Pitch,Yaw")}
ST = {"Q": "Q", "B": "B", "f": "f", "L": "i", "e": "i"}


def rec(t: int, *values) -> bytes:
    return b"\xa3\x95" + bytes([t]) + struct.pack("<" + "".join(ST[c] for c in FMT[t][1]),
                                                  *values)


def fmt(t: int) -> bytes:
    name, f, cols = FMT[t]
    length = 3 + struct.calcsize("<" + "".join(ST[c] for c in f))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", t, length, name.encode(), f.encode(),
                                         cols.encode())


def write(path, n_imu: int = 100) -> None:
    body = []
    for k in range(n_imu):
        t = 5_000_000 + k * 10_000  # 100 Hz
        body.append(rec(140, t, 0, 0.0, 0.0, 0.1, 0.0, 0.0, -9.81))
        if k % 20 == 0:
            body.append(rec(141, t, 0, 3, 10, 473977419, 85455938, 48850, 1.0, 90.0, 0.0, 1.5))
            body.append(rec(142, t, 10.0, -5.0, 350.0))
    body.append(rec(142, 5_000_000 + n_imu * 10_000, math.nan, 0.0, 0.0))  # a NaN attitude
    path.write_bytes(b"".join(fmt(t) for t in FMT) + b"".join(body))


def test_euler_to_quaternion_matches_the_package():
    rng = np.random.default_rng(3)
    e = rng.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi], size=(50, 3))
    np.testing.assert_allclose(quaternion_from_euler(e[:, 0], e[:, 1], e[:, 2]),
                               quat.from_euler(e[:, 0], e[:, 1], e[:, 2]), atol=1e-15)


def test_dataflash_att_priors_hdop_accuracy_and_choices(tmp_path):
    p = tmp_path / "old.bin"
    write(p)
    c, info = Counters(), {}
    got = read_dataflash(p, counters=c, attitude=True, info=info)
    att = [x for x in got if isinstance(x, AttitudePrior)]
    fixes = [x for x in got if isinstance(x, GnssFix)]
    assert len(att) == 5 and c.rejected == {"invalid": 1}
    q = quat.from_euler(*np.radians([10.0, -5.0, 350.0]))
    np.testing.assert_allclose(att[0].quaternion, q if q[0] >= 0 else -q, atol=1e-6)
    assert att[0].sigma_rad == ATTITUDE_PRIOR_SD_RAD and att[0].t_s == 5.0
    assert all(f.h_acc_m == pytest.approx(1.5 * UERE_M) for f in fixes)
    assert all(math.isnan(f.v_acc_m) and math.isnan(f.vel_acc_mps) for f in fixes)
    assert info["attitude"] == "ATT" and "HDop" in info["gnss_accuracy"]
    assert accounted(c) and c.accepted == c["samples"] + c["fixes"] + c["attitudes"]
    # without attitude the ATT records are ignored, as sinsd decode reads them
    c2 = Counters()
    assert not [x for x in read_dataflash(p, counters=c2) if isinstance(x, AttitudePrior)]
    assert accounted(c2) and c2["ignored"] == c["ignored"] + 6


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def test_paced_source_hands_out_items_at_speed_times_boot_time(tmp_path):
    p = tmp_path / "paced.bin"
    write(p)
    clk = _Clock()
    src = AutopilotLogSource(path=p, speed=2.0, clock=clk, sleep=clk.sleep)
    src.open()
    assert src.sample_rate_hz == pytest.approx(100.0) and src.first_t_s == 5.0
    first = src.poll(0.0)
    assert [x.t_s for x in first] == [5.0, 5.0]  # the IMU sample and fix at the first time
    seen = list(first)
    while not src.eof:
        t_wall = clk.t
        got = src.poll(0.05)
        seen += got
        for x in got:  # nothing before its time: log time - 5 s = 2 × wall time elapsed
            assert x.t_s - 5.0 <= 2.0 * (clk.t - 100.0) + 1e-9
        assert clk.t - t_wall <= 0.05 + 1e-9  # a poll waits at most its timeout
    assert len(seen) == sum(1 for _ in read_dataflash(p, counters=Counters()))
    assert clk.t - 100.0 == pytest.approx((src.last_t_s - 5.0) / 2.0, abs=0.06)
    with pytest.raises(ValueError, match="speed"):
        AutopilotLogSource(path=p, speed=0.0)


def test_imu_rate_is_the_median_interval():
    s = [ImuSample(t, np.zeros(3), np.zeros(3), math.nan, frozenset(), i, "IMU")
         for i, t in enumerate([0.0, 0.01, 0.02, 0.5, 0.51])]
    assert imu_rate_hz(s) == pytest.approx(100.0)
    assert math.isnan(imu_rate_hz(s[:1]))


@pytest.mark.realdata
def test_real_px4_attitude_priors_are_vehicle_attitude(real_logs):
    from pyulog import ULog

    p = real_log(real_logs, "px4_pixhawk6c_quad_62s.ulg")
    src = AutopilotLogSource(path=p, attitude=True)
    src.open()
    items = []
    while not src.eof:
        items += src.poll()
    att = [x for x in items if isinstance(x, AttitudePrior)]
    raw = ULog(str(p)).get_dataset("vehicle_attitude").data
    q = np.stack([raw[f"q[{i}]"] for i in range(4)], axis=1).astype(float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True) * np.sign(q[:, :1])
    assert len(att) == len(q) == src.counters["attitudes"]
    np.testing.assert_allclose([a.quaternion for a in att], q, atol=1e-6)
    assert accounted(src.counters) and src.info["attitude"] == "vehicle_attitude"
    assert [x.t_s for x in items] == sorted(x.t_s for x in items)
    assert src.sample_rate_hz == pytest.approx(218, rel=0.05)
