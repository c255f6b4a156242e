"""The bridge wire format: CRC, the DBC, and the struct hot path proven equal to cantools."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.adis16354 import G0_MPS2, AdisScale, decode_diag, sample_rate_sps
from drivers.bridge import (
    ID_ACCEL,
    ID_GYRO,
    ID_STATUS,
    ID_SYNC,
    ID_TEMP,
    BridgeDecoder,
    crc8,
    encode_status,
    encode_sync,
    encode_words,
    frame_crc,
    word14,
)
from drivers.dbc import dbc_path, load_dbc
from tests.drivers.conftest import REPO

DB = load_dbc()


def test_crc8_sae_j1850_check_value():
    assert crc8(b"123456789") == 0x4B
    assert frame_crc(0x0A0, bytes(7)) == crc8(bytes([0xA0]) + bytes(7))


def test_dbc_has_one_home():
    # config/ links to the packaged file: one DBC, not two copies kept in step.
    assert (REPO / "config" / "adis16354_bridge.dbc").resolve() == dbc_path().resolve()


def test_dbc_lists_every_frame():
    ids = {m.frame_id: m.name for m in DB.messages}
    assert ids == {0x0A0: "IMU_GYRO", 0x0A1: "IMU_ACCEL", 0x0B0: "IMU_TEMP",
                   0x0B1: "IMU_STATUS", 0x0B2: "IMU_SYNC"}
    assert all(m.length == 8 for m in DB.messages)


def test_sample_rate_from_smpl_prd():
    assert math.isclose(sample_rate_sps(0x01), 819.2)
    assert math.isclose(sample_rate_sps(0x00), 1638.4)
    assert math.isclose(sample_rate_sps(0x81), 1 / (18.921e-3 * 2))


v14 = st.integers(-0x2000, 0x1FFF)
u8 = st.integers(0, 255)


@settings(max_examples=200, deadline=None)
@given(g=st.tuples(v14, v14, v14), a=st.tuples(v14, v14, v14), ea=st.booleans(), ctr=u8,
       ctr32_hi=st.integers(0, (1 << 24) - 1), t_us=st.integers(0, (1 << 24) - 1))
def test_imu_and_sync_agree_with_cantools(g, a, ea, ctr, ctr32_hi, t_us):
    """Encode -> decoder (struct hot path) vs cantools on the DBC, at LSB precision."""
    ctr32 = ctr32_hi << 8 | ctr
    sync = encode_sync(ctr32, t_us)
    gyro = encode_words(ID_GYRO, [word14(v, ea=ea) for v in g], ctr)
    acc = encode_words(ID_ACCEL, [word14(v, ea=ea) for v in a], ctr)
    dec = BridgeDecoder()
    assert dec.feed(ID_SYNC, sync) == []
    assert dec.feed(ID_GYRO, gyro) == []
    (s,) = dec.feed(ID_ACCEL, acc)

    cs = DB.decode_message(ID_SYNC, sync)
    assert s.sample_index == cs["SAMPLE_CTR32"] == ctr32
    assert s.t_s == cs["BRIDGE_TIME_US"] * 1e-6
    cg = DB.decode_message(ID_GYRO, gyro)
    ca = DB.decode_message(ID_ACCEL, acc)
    for i, ax in enumerate("XYZ"):
        assert math.isclose(s.gyro_radps[i], math.radians(cg[f"{ax}GYRO"]), rel_tol=1e-12,
                            abs_tol=1e-15)
        assert math.isclose(s.accel_mps2[i], ca[f"{ax}ACCL"] * 1e-3 * G0_MPS2, rel_tol=1e-12,
                            abs_tol=1e-15)
        assert cg[f"{ax}GYRO_ND"] == ca[f"{ax}ACCL_ND"] == 1
        assert ("alarm" in s.flags) == bool(cg[f"{ax}GYRO_EA"]) == ea
    assert cg["SAMPLE_CTR"] == ca["SAMPLE_CTR"] == ctr
    assert cg["CRC8"] == gyro[7] and ca["CRC8"] == acc[7]
    # LSB precision: the raw integers come back exactly
    sc = AdisScale()
    assert np.array_equal(np.rint(s.gyro_radps / sc.gyro_lsb_radps).astype(int), g)
    assert np.array_equal(np.rint(s.accel_mps2 / sc.accel_lsb_mps2).astype(int), a)


v12 = st.integers(-0x800, 0x7FF)


@settings(max_examples=200, deadline=None)
@given(temps=st.tuples(v12, v12, v12), diag=st.integers(0, 0xFFFF),
       supply=st.integers(0, 0xFFF), flags=st.integers(0, 0x1F), smpl=u8, ctr=u8)
def test_temp_and_status_agree_with_cantools(temps, diag, supply, flags, smpl, ctr):
    dec = BridgeDecoder()
    temp = encode_words(ID_TEMP, [0x8000 | (t & 0xFFF) for t in temps], ctr)
    stat = encode_status(diag, 0x8000 | supply, flags, smpl, ctr)
    dec.feed(ID_TEMP, temp)
    dec.feed(ID_STATUS, stat)
    ct = DB.decode_message(ID_TEMP, temp)
    for i, ax in enumerate("XYZ"):
        assert math.isclose(dec.status.temperature_c[i], ct[f"{ax}TEMP"], rel_tol=1e-12)
    cs = DB.decode_message(ID_STATUS, stat)
    assert decode_diag(cs["DIAG_STAT"]) == dec.status.diag
    assert math.isclose(dec.status.supply_v, cs["SUPPLY"], rel_tol=1e-12, abs_tol=1e-15)
    names = {"BF_SPI_TIMEOUT": "spi_timeout", "BF_DR_OVERRUN": "dr_overrun",
             "BF_TX_OVERFLOW": "tx_overflow", "BF_SENSOR_RESET": "sensor_reset",
             "BF_CONFIG_MISMATCH": "config_mismatch"}
    assert {v for k, v in names.items() if cs[k]} == dec.status.bridge_flags
    assert cs["SMPL_PRD"] == dec.status.smpl_prd == smpl
    assert dec.counters.accepted == 2


def test_cantools_encode_is_our_encode():
    """The other direction: cantools' encoding of the DBC gives our bytes (CRC aside)."""
    body = DB.encode_message(ID_GYRO, {
        "XGYRO": 0.07326 * 5, "XGYRO_EA": 0, "XGYRO_ND": 1, "YGYRO": -0.07326 * 7,
        "YGYRO_EA": 1, "YGYRO_ND": 1, "ZGYRO": 0.07326 * -8192, "ZGYRO_EA": 0, "ZGYRO_ND": 1,
        "SAMPLE_CTR": 42, "CRC8": 0})
    ours = encode_words(ID_GYRO, [word14(5), word14(-7, ea=True), word14(-8192)], 42)
    assert body[:7] == ours[:7]
    assert struct.unpack_from("<H", ours)[0] == 0x8005
