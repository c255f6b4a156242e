"""MavlinkDecoder: per-message conversion, signing, garbage resynchronisation, fuzzing, tlog."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.adis16354 import G0_MPS2
from drivers.mavlink import MavlinkDecoder, mavlink, read_key_file
from drivers.samples import AttitudePrior, GnssFix, ImuSample
from drivers.tlog import TlogWriter, iter_tlog

KEY = bytes(range(32))


class Packer:
    def __init__(self, sysid=1, compid=1, key: bytes | None = None, link_id=0):
        self.mav = mavlink.MAVLink(None, sysid, compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1000
            self.mav.signing.link_id = link_id

    def __call__(self, msg) -> bytes:
        b = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return b


def scaled(i=0, name="SCALED_IMU"):
    cls = {"SCALED_IMU": mavlink.MAVLink_scaled_imu_message,
           "SCALED_IMU2": mavlink.MAVLink_scaled_imu2_message,
           "SCALED_IMU3": mavlink.MAVLink_scaled_imu3_message}[name]
    return cls(1000 + i, 10, -20, -1000, 5, -6, 7, 0, 0, 0, 3150)


def feed_each(dec, packets):
    out = []
    for p in packets:
        out += dec.feed(p)
    return out


def arithmetic(c) -> bool:
    return c.received == c.accepted + c["ignored"] + sum(c.rejected.values())


def test_scaled_imu_units():
    dec = MavlinkDecoder()
    (s,) = dec.feed(Packer()(scaled()))
    assert isinstance(s, ImuSample) and s.source == "SCALED_IMU"
    assert s.t_s == 1.0
    assert np.allclose(s.accel_mps2, np.array([10, -20, -1000]) * 1e-3 * G0_MPS2)
    assert np.allclose(s.gyro_radps, [5e-3, -6e-3, 7e-3])
    assert s.temperature_c == pytest.approx(31.5)


def test_raw_imu_units_configurable_and_instance():
    p = Packer()
    m0 = mavlink.MAVLink_raw_imu_message(2_000_000, 100, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0)
    m1 = mavlink.MAVLink_raw_imu_message(2_000_000, 100, 0, 0, 10, 0, 0, 0, 0, 0, 1, 0)
    dec = MavlinkDecoder(raw_imu_accel_lsb_mps2=0.01, raw_imu_gyro_lsb_radps=0.001)
    out = dec.feed(p(m0) + p(m1))
    assert len(out) == 1 and out[0].t_s == 2.0
    assert out[0].accel_mps2[0] == pytest.approx(1.0) and out[0].gyro_radps[0] == 0.01
    assert dec.counters["ignored"] == 1


def test_highres_imu_fields_updated():
    p = Packer()
    ok = mavlink.MAVLink_highres_imu_message(3_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03,
                                             0, 0, 0, 0, 0, 0, 25.0, 0x103F, 0)
    stale = mavlink.MAVLink_highres_imu_message(3_001_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03,
                                                0, 0, 0, 0, 0, 0, 25.0, 0x0007, 0)
    dec = MavlinkDecoder()
    out = dec.feed(p(ok) + p(stale))
    assert len(out) == 1 and out[0].temperature_c == 25.0
    assert np.allclose(out[0].accel_mps2, [0.1, 0.2, -9.8], atol=1e-6)
    assert dec.counters.rejected == {"stale": 1}


def test_imu_stream_lock_and_source_filter():
    p1, p2 = Packer(sysid=1), Packer(sysid=2)
    dec = MavlinkDecoder(source_system=1)
    out = dec.feed(p1(scaled(0, "SCALED_IMU2")) + p1(scaled(1, "SCALED_IMU")) + p2(scaled(2)))
    assert [s.source for s in out] == ["SCALED_IMU2"]
    assert dec.counters["ignored"] == 1  # the second IMU stream of the same system
    assert dec.counters.rejected == {"other_system": 1}
    with pytest.raises(ValueError, match="SCALED_IMU"):
        MavlinkDecoder(imu_message="BOGUS")


def _gps(i=0):
    return mavlink.MAVLink_gps_raw_int_message(
        1_000_000 + i, 3, 564700000, 849500000, 150000, 120, 180, 0, 0, 12, 150000, 1500,
        2500, 50, 0, 0)


def test_source_filter_takes_imu_and_gnss_of_one_system_and_counts_the_rest_by_reason():
    """A router carrying a second vehicle (system 2) and a gimbal (system 1, component 154):
    only the configured system's (and component's) IMU and GNSS messages come out."""
    vehicle, other, gimbal = Packer(sysid=1, compid=1), Packer(sysid=2, compid=1), \
        Packer(sysid=1, compid=154)
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    stream = [vehicle(scaled(0)), other(scaled(1)), gimbal(scaled(2)), vehicle(_gps(0)),
              other(_gps(1)), gimbal(_gps(2)), other(hb), vehicle(scaled(3))]
    dec = MavlinkDecoder(source_system=1, source_component=1)
    out = feed_each(dec, stream)
    imu = [s for s in out if isinstance(s, ImuSample)]
    fixes = [f for f in out if isinstance(f, GnssFix)]
    assert [round(s.t_s * 1000) for s in imu] == [1000, 1003]
    assert [round(f.t_s * 1e6) for f in fixes] == [1_000_000]
    c = dec.counters
    assert c.rejected == {"other_system": 2, "other_component": 2}
    assert c["ignored"] == 1  # the heartbeat: not a message the decoder reads
    assert arithmetic(c)
    # the component filter is optional: any component of system 1
    dec = MavlinkDecoder(source_system=1)
    out = feed_each(dec, stream)
    assert sum(isinstance(s, ImuSample) for s in out) == 3
    assert dec.counters.rejected == {"other_system": 2}
    with pytest.raises(ValueError, match="source_system"):
        MavlinkDecoder(source_system=256)


def test_gps_raw_int_uses_accuracies_not_dop_and_global_position_velocity():
    p = Packer()
    gpi = mavlink.MAVLink_global_position_int_message(1000, 0, 0, 0, 0, 150, -250, 30, 0)
    raw = mavlink.MAVLink_gps_raw_int_message(
        5_000_000, 3, 564700000, 849500000, 150_000, 999, 999, 500, 9000, 10,
        alt_ellipsoid=180_000, h_acc=2500, v_acc=4000, vel_acc=300)
    raw2 = mavlink.MAVLink_gps_raw_int_message(
        5_200_000, 3, 564700000, 849500000, 150_000, 120, 180, 500, 9000, 10)
    nofix = mavlink.MAVLink_gps_raw_int_message(5_400_000, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    dec = MavlinkDecoder()
    out = dec.feed(p(gpi) + p(raw) + p(raw2) + p(nofix))
    f1, f2 = out
    assert isinstance(f1, GnssFix) and f1.fix_type == 3
    assert f1.lat_deg == pytest.approx(56.47) and f1.lon_deg == pytest.approx(84.95)
    assert f1.alt_m == 180.0  # ellipsoid height when sent
    assert (f1.h_acc_m, f1.v_acc_m, f1.vel_acc_mps) == (2.5, 4.0, 0.3)
    assert np.allclose(f1.velocity_ned_mps, [1.5, -2.5, 0.3])  # from GLOBAL_POSITION_INT
    assert f2.alt_m == 150.0 and math.isnan(f2.h_acc_m)  # MSL fallback; 0 = unknown
    assert np.allclose(f2.velocity_ned_mps[:2], [0.0, 5.0], atol=1e-9)  # vel/cog
    assert math.isnan(f2.velocity_ned_mps[2])
    assert dec.counters.rejected == {"no_fix": 1}
    assert f1.to_json()["gnss"]["h_acc_m"] == 2.5


def test_gps_input_ignore_flags():
    p = Packer()
    m = mavlink.MAVLink_gps_input_message(
        7_000_000, 0, 0x10 | 0x80, 0, 0, 3, 564700000, 849500000, 151.0, 1.0, 1.0, 1.0, 2.0,
        3.0, 0.2, 1.5, 2.5, 12)
    (f,) = MavlinkDecoder().feed(p(m))
    assert f.alt_m == 151.0 and f.h_acc_m == 1.5 and math.isnan(f.v_acc_m)
    assert f.velocity_ned_mps[:2].tolist() == [1.0, 2.0]
    assert math.isnan(f.velocity_ned_mps[2])


def test_attitude_quaternion():
    p = Packer()
    q = np.array([0.9, 0.1, -0.2, 0.3])
    m = mavlink.MAVLink_attitude_quaternion_message(4000, *(-q).tolist(), 0, 0, 0)
    (a,) = MavlinkDecoder(attitude_sigma_rad=0.01).feed(p(m))
    assert isinstance(a, AttitudePrior) and a.t_s == 4.0 and a.sigma_rad == 0.01
    assert np.allclose(a.quaternion, q / np.linalg.norm(q), atol=1e-6)


def test_attitude_euler_is_a_prior_too():
    from sinsd import quat

    p = Packer()
    rpy = (0.3, -0.2, 2.5)
    m = mavlink.MAVLink_attitude_message(7000, *rpy, 0.0, 0.0, 0.0)
    bad = mavlink.MAVLink_attitude_message(7100, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)
    dec = MavlinkDecoder(attitude_sigma_rad=0.02)
    (a,) = feed_each(dec, [p(m), p(bad)])
    q = quat.from_euler(*rpy)
    assert a.t_s == 7.0 and a.sigma_rad == 0.02
    assert np.allclose(a.quaternion, q if q[0] >= 0 else -q, atol=1e-6)
    assert dec.counters.rejected == {"invalid": 1} and arithmetic(dec.counters)


def test_signing_accepts_signed_rejects_unsigned_and_wrong_key():
    good, bad, plain = Packer(key=KEY), Packer(key=bytes(32), link_id=1), Packer()
    dec = MavlinkDecoder(signing_key=KEY)
    out = feed_each(dec, [good(scaled(0)), plain(scaled(1)), bad(scaled(2)), good(scaled(3))])
    assert [round(s.t_s * 1000) for s in out] == [1000, 1003]
    assert dec.counters.rejected == {"signature": 2}
    assert arithmetic(dec.counters)
    # without a key, signed packets are read like any other
    dec = MavlinkDecoder()
    assert len(feed_each(dec, [good(scaled(4)), plain(scaled(5))])) == 2


def test_allow_unsigned_accepts_and_counts_unsigned_but_not_badly_signed():
    good, bad, plain = Packer(key=KEY), Packer(key=bytes(32), link_id=1), Packer()
    v1 = mavlink.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    old = bytes(mavlink.MAVLink_scaled_imu_message(1004, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
                .pack(v1, force_mavlink1=True))
    dec = MavlinkDecoder(signing_key=KEY, allow_unsigned=True)
    out = feed_each(dec, [good(scaled(0)), plain(scaled(1)), bad(scaled(2)), good(scaled(3)),
                          old])
    assert [round(s.t_s * 1000) for s in out] == [1000, 1001, 1003, 1004]
    c = dec.counters
    assert c["unsigned"] == 2 and c.rejected == {"signature": 1}
    assert arithmetic(c)
    with pytest.raises(ValueError, match="allow_unsigned"):
        MavlinkDecoder(allow_unsigned=True)


def test_signing_rejects_replayed_timestamps():
    good = Packer(key=KEY)
    pkt = good(scaled(0))
    dec = MavlinkDecoder(signing_key=KEY)
    assert len(dec.feed(pkt)) == 1
    assert dec.feed(pkt) == []
    assert dec.counters.rejected == {"signature": 1}


def test_garbage_between_packets_resynchronises_without_loss():
    p = Packer()
    pk = [p(scaled(i)) for i in range(6)]
    junk = [b"\x00\x01garbage", b"\xfd\x09\x00\x00", b"\xfe\xff", bytes(range(200, 256))]
    stream = pk[0] + junk[0] + pk[1] + junk[1] + pk[2] + junk[2] + pk[3] + junk[3] + pk[4]
    corrupt = bytearray(pk[5])
    corrupt[12] ^= 0xFF  # bad CRC
    dec = MavlinkDecoder()
    out = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        out += dec.feed(stream[i:i + 7])
    out += dec.feed(bytes(corrupt)) + dec.feed(pk[0])
    dec.flush()
    assert [round(s.t_s * 1000) for s in out] == [1000, 1001, 1002, 1003, 1004, 1000]
    assert dec.counters.rejected["bad_data"] == 5
    assert arithmetic(dec.counters)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=64), st.integers(0, 5)), max_size=30),
       st.booleans())
def test_fuzz_mavlink_never_raises(parts, keyed):
    p = Packer(key=KEY if keyed else None)
    dec = MavlinkDecoder(signing_key=KEY if keyed else None)
    good = 0
    for part in parts:
        if isinstance(part, int):
            data = p(scaled(part))
            good += 1
        else:
            data = part
        for item in dec.feed(data):
            assert isinstance(item, ImuSample | GnssFix | AttitudePrior)
    dec.flush()
    c = dec.counters
    assert arithmetic(c)
    assert c["samples"] <= good


def test_tlog_roundtrip_and_corrupt_resync(tmp_path):
    p = Packer()
    pk = [p(scaled(i)) for i in range(50)]
    path = tmp_path / "x.tlog"
    with TlogWriter(path) as w:
        for i, b in enumerate(pk):
            w.write(b, t_s=1.7e9 + i * 0.01)
    recs = list(iter_tlog(path.read_bytes()))
    assert [b for _, b in recs] == pk
    assert recs[3][0] == pytest.approx(1.7e9 + 0.03)
    # corrupt: flip a byte inside record 10's packet, insert junk before record 20,
    # truncate the last record
    data = bytearray(path.read_bytes())
    rec = 8 + len(pk[0])
    data[10 * rec + 8 + 14] ^= 0x55
    data[20 * rec:20 * rec] = b"\x13\x37junk\xfd"
    data = bytes(data[:-5])
    dec = MavlinkDecoder()
    out = []
    for _, b in iter_tlog(data):
        out += dec.feed(b)
    dec.flush()
    got = [round(s.t_s * 1000) - 1000 for s in out]
    assert got == [i for i in range(49) if i != 10]  # only the damaged records are lost
    assert dec.counters.rejected["bad_data"] >= 1


def test_key_file_formats(tmp_path):
    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "bad").write_text("nope")
    assert read_key_file(tmp_path / "raw") == KEY == read_key_file(tmp_path / "hex")
    with pytest.raises(ValueError, match="32 bytes"):
        read_key_file(tmp_path / "bad")


def _gnss_stream(p: Packer) -> bytes:
    """One epoch of an autopilot with two receivers: GLOBAL_POSITION_INT, GPS_RAW_INT,
    GPS2_RAW and a GPS_INPUT, each at a position of its own (lat 56.1, .2, .3, .4)."""
    gpi = mavlink.MAVLink_global_position_int_message(7000, 561000000, 849500000, 140_000,
                                                      0, 150, -250, 30, 0)
    raw = mavlink.MAVLink_gps_raw_int_message(
        5_000_000, 3, 562000000, 849500000, 150_000, 120, 180, 500, 9000, 10,
        alt_ellipsoid=180_000, h_acc=2500, v_acc=4000, vel_acc=300)
    raw2 = mavlink.MAVLink_gps2_raw_message(
        5_100_000, 3, 563000000, 849500000, 151_000, 120, 180, 500, 9000, 9, 0, 0,
        alt_ellipsoid=181_000, h_acc=1500, v_acc=2000, vel_acc=200)
    gin = mavlink.MAVLink_gps_input_message(5_200_000, 0, 0, 0, 0, 3, 564000000, 849500000,
                                            152.0, 1.2, 1.8, 1.0, 2.0, 0.5, 0.3, 2.0, 3.0,
                                            12, 0)
    return p(gpi) + p(raw) + p(raw2) + p(gin)


@pytest.mark.parametrize(("message", "lat", "t", "alt", "acc"), [
    (None, [56.2, 56.4], [5.0, 5.2], [180.0, 152.0], [2.5, 2.0]),
    ("GPS_RAW_INT", [56.2], [5.0], [180.0], [2.5]),
    ("GPS2_RAW", [56.3], [5.1], [181.0], [1.5]),
    ("GPS_INPUT", [56.4], [5.2], [152.0], [2.0]),
    ("GLOBAL_POSITION_INT", [56.1], [7.0], [140.0], [math.nan]),
])
def test_gnss_message_selects_the_receiver(message, lat, t, alt, acc):
    dec = MavlinkDecoder(gnss_message=message)
    fixes = [f for f in dec.feed(_gnss_stream(Packer())) if isinstance(f, GnssFix)]
    assert [round(f.lat_deg, 6) for f in fixes] == lat
    assert [f.t_s for f in fixes] == pytest.approx(t)
    assert [f.alt_m for f in fixes] == pytest.approx(alt)
    np.testing.assert_allclose([f.h_acc_m for f in fixes], acc)
    c = dec.counters
    # the three receiver messages not selected are ignored (GLOBAL_POSITION_INT, when not
    # selected, is read for its velocity)
    unused = 3 - (0 if message == "GLOBAL_POSITION_INT" else len(fixes))
    assert c["fixes"] == len(fixes) and c["ignored"] == unused
    assert arithmetic(c)
    if message in ("GPS_RAW_INT", "GPS2_RAW"):  # the velocity of the GLOBAL_POSITION_INT
        np.testing.assert_allclose(fixes[0].velocity_ned_mps, [1.5, -2.5, 0.3])
    if message == "GLOBAL_POSITION_INT":
        f = fixes[0]
        np.testing.assert_allclose(f.velocity_ned_mps, [1.5, -2.5, 0.3])
        assert f.fix_type == 3 and f.satellites == -1 and math.isnan(f.vel_acc_mps)


def test_gnss_message_must_be_known():
    with pytest.raises(ValueError, match="gnss_message must be one of"):
        MavlinkDecoder(gnss_message="GPS3_RAW")
