"""BridgeDecoder behaviour: timing, pairing, every fault under its own reason, fuzzing, and the
simulated bridge decoded back to its truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.adis16354 import AdisScale
from drivers.bridge import ID_ACCEL, ID_GYRO, ID_TEMP, BridgeDecoder, encode_words, word14
from sinsd.sim.bridge import FaultPlan, SimBridge
from tests.drivers.conftest import feed_all, frame_arithmetic_holds, imu_pair, status, sync

RATE = 819.2


def decode(frames, **kw):
    dec = BridgeDecoder(**kw)
    out = feed_all(dec, frames)
    dec.flush()
    return dec, out


def test_time_from_sync_and_counter_not_host():
    frames = sync(1000, 5_000_000) + imu_pair(1000 & 0xFF) + imu_pair(1001 & 0xFF) \
        + imu_pair(1010 & 0xFF)
    dec, out = decode(frames)
    assert [s.sample_index for s in out] == [1000, 1001, 1010]
    assert [s.t_s for s in out] == [5.0, 5.0 + 1 / RATE, 5.0 + 10 / RATE]
    assert dec.counters.missing_samples == 8
    assert "gap" in out[2].flags and "gap" not in out[1].flags


def test_samples_before_first_sync_are_dropped_and_counted():
    frames = imu_pair(1) + imu_pair(2) + sync(3, 0) + imu_pair(3)
    dec, out = decode(frames)
    assert [s.sample_index for s in out] == [3]
    assert dec.counters.rejected == {"no_sync": 4}
    assert frame_arithmetic_holds(dec.counters)


def test_counter_and_clock_wraps():
    """32-bit counter wrap, 8-bit counter unwrapping across SYNCs, and a 24-bit µs clock that
    wraps (including a 20 s SYNC gap, longer than one clock wrap)."""
    sb = SimBridge(scenario="static", seed=3, ctr0=2**32 - 1000, time0_us=2**24 - 200_000,
                   faults=FaultPlan(dropouts=((2.0, 22.0),)))
    dec = BridgeDecoder()
    out = dec.feed_messages(sb.messages_until(25.0))
    k = np.array([s.sample_index for s in out]) - sb.ctr0
    t = sb.sim_time(np.array([s.t_s for s in out]))
    assert np.abs(t - k / RATE).max() < 1e-6
    assert k[0] == 0 and np.all(np.diff(k) >= 1)
    gap = np.diff(k).max()
    assert gap == round(20.0 * RATE) + 1
    assert dec.counters.missing_samples == gap - 1
    assert not dec.counters.rejected
    after = out[int(np.argmax(np.diff(k))) + 1]
    assert "gap" in after.flags and dec.counters.flagged == {"gap": 1}


def test_bridge_restart_keeps_time_and_index_monotonic():
    """The bridge's counter restarting from 0 (sensor/bridge reset) re-anchors the index in
    the next 2^32 block; the time keeps following the bridge clock."""
    f = sync(5000, 1_000_000) + imu_pair(5000 & 0xFF) + imu_pair(5001 & 0xFF)
    f += sync(0, 1_200_000) + imu_pair(0) + imu_pair(1)
    dec, out = decode(f)
    idx = [s.sample_index for s in out]
    assert idx[:2] == [5000, 5001] and idx[2:] == [2**32, 2**32 + 1]
    assert [s.t_s for s in out] == [1.0, 1.0 + 1 / RATE, 1.2, 1.2 + 1 / RATE]
    assert dec.counters["resyncs"] == 1


def test_smpl_prd_sets_rate_and_config_overrides():
    frames = status(smpl_prd=0x00) + sync(0, 0) + imu_pair(0) + imu_pair(1)
    _, out = decode(frames)
    assert out[1].t_s == pytest.approx(1 / 1638.4, abs=1e-12)
    _, out = decode(frames, sample_rate_sps=100.0)
    assert out[1].t_s == pytest.approx(0.01, abs=1e-12)


def test_mounting_rotation_and_scale_config():
    rot = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float)  # body <- sensor
    frames = sync(0, 0) + imu_pair(0, gyro=(100, 0, 0), accel=(0, 1000, 0))
    _, (a,) = decode(frames)
    _, (b,) = decode(frames, mounting=rot, scale=AdisScale(gyro_range_dps=75))
    assert np.allclose(b.accel_mps2, rot @ a.accel_mps2)
    assert np.allclose(b.gyro_radps, rot @ a.gyro_radps / 4)
    with pytest.raises(ValueError, match="rotation"):
        BridgeDecoder(mounting=np.diag([1.0, 1.0, -1.0]))


def test_fault_corpus_each_under_its_reason():
    """One fault of each kind, each counted exactly once under the right reason."""
    f = sync(0, 0) + status()
    f += imu_pair(0)                                              # good
    g, a = imu_pair(1)
    f += [g, (a[0], a[1][:7] + bytes([a[1][7] ^ 1]))]              # crc on the accel half
    g, a = imu_pair(2)
    f += [(g[0], g[1][:6]), a]                                     # dlc (short, no counter)
    g, a = imu_pair(3)
    f += [g, (a[0], a[1] + b"\0")]                                 # dlc (long)
    f += [(0x123, bytes(8))]                                       # unknown_id
    f += imu_pair(4, nd=False)[:1] + imu_pair(4)[1:]               # stale gyro half
    f += imu_pair(5)[:1]                                           # unpaired: accel never came
    # sample 6: neither half -> missing
    f += imu_pair(7, ea=True)                                      # alarm: kept, flagged
    f += status(flags=0b00101, diag=1 << 4)                        # bridge flags + DIAG_STAT
    f += imu_pair(8)
    f += imu_pair(8)[:1]                                           # duplicate
    f += imu_pair(9) + imu_pair(10) + imu_pair(11) + imu_pair(12) + imu_pair(13)
    dec = BridgeDecoder()
    out = feed_all(dec, f)
    out += dec.feed(0x0A0, bytes(8), extended=True)                # extended id
    out += dec.feed(0x0A0, b"", error=True)                        # error frame
    dec.flush()
    c = dec.counters
    assert c.rejected == {"crc": 1, "dlc": 2, "unknown_id": 2, "error_frame": 1, "stale": 1,
                          "unpaired": 1, "duplicate": 1, "partner_rejected": 4}
    assert c.missing_samples == 1
    assert [s.sample_index for s in out] == [0, 7, 8, 9, 10, 11, 12, 13]
    assert out[1].flags == {"alarm", "gap"}  # sample 6 is missing just before it
    assert out[2].flags == {"spi_timeout", "tx_overflow"}
    assert c.flagged == {"alarm": 1, "gap": 1, "spi_timeout": 6, "tx_overflow": 6}
    assert c.bridge_flags == {"spi_timeout": 1, "tx_overflow": 1}
    assert c["diag.overrange"] == 1
    assert dec.status.diag == {"overrange"}
    assert frame_arithmetic_holds(c)


def test_temperature_attached():
    temp = encode_words(ID_TEMP, [0x8000 | 34] * 3, 0)  # 34 LSB above 25 °C
    _, (s,) = decode([*sync(0, 0), (ID_TEMP, temp), *imu_pair(0)])
    assert s.temperature_c == pytest.approx(25 + 34 * 0.1453)


def test_saturation_flag():
    lim = AdisScale().gyro_limit_lsb
    _, (s,) = decode(sync(0, 0) + imu_pair(0, gyro=(lim, 0, 0)))
    assert "saturated" in s.flags


frame_st = st.one_of(
    st.tuples(st.sampled_from([0x0A0, 0x0A1, 0x0B0, 0x0B1, 0x0B2]),
              st.binary(min_size=0, max_size=9)),
    st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8)),
    st.builds(lambda c, g: imu_pair(c, gyro=g)[0], st.integers(0, 255),
              st.tuples(*[st.integers(-8192, 8191)] * 3)),
    st.builds(lambda c: imu_pair(c)[1], st.integers(0, 255)),
    st.builds(lambda c, t: sync(c, t)[0], st.integers(0, 2**32 - 1), st.integers(0, 2**24 - 1)),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(frame_st, max_size=60), st.lists(st.booleans(), max_size=60))
def test_fuzz_never_raises_and_every_frame_counted(frames, flags):
    dec = BridgeDecoder()
    for i, (cid, data) in enumerate(frames):
        ext = flags[i] if i < len(flags) else False
        for s in dec.feed(cid, data, extended=ext and i % 3 == 0, error=ext and i % 7 == 0):
            assert s.accel_mps2.shape == (3,) and np.all(np.isfinite(s.accel_mps2))
        c = dec.counters
        assert c.received == c.accepted + sum(c.rejected.values()) + dec.pending
    dec.flush()
    assert dec.pending == 0
    assert frame_arithmetic_holds(dec.counters)
    assert dec.counters.received == len(frames)


def test_sim_decodes_back_to_truth_within_quantisation():
    sb = SimBridge(scenario="circle", seed=7, keep_readings=True, ctr0=2**32 - 4000,
                   time0_us=(1 << 24) - 1_000_000)
    dec = BridgeDecoder()
    out = dec.feed_messages(sb.messages_until(12.0))
    assert not dec.counters.rejected and dec.counters.missing_samples == 0
    k = np.array([s.sample_index for s in out]) - sb.ctr0
    assert np.array_equal(k, np.arange(k.size))
    t = sb.sim_time(np.array([s.t_s for s in out]))
    assert np.abs(t - k / RATE).max() < 1e-6  # the bridge clock's 1 µs resolution
    acc = np.array([s.accel_mps2 for s in out])
    gyr = np.array([s.gyro_radps for s in out])
    ra = np.concatenate([r[1] for r in sb.readings])[k]
    rg = np.concatenate([r[2] for r in sb.readings])[k]
    sc = sb.scale
    assert np.abs(acc - ra).max() <= sc.accel_lsb_mps2 / 2 + 1e-12
    assert np.abs(gyr - rg).max() <= sc.gyro_lsb_radps / 2 + 1e-12
    # and against the truth through the drawn errors (eq. 2): the mean residual is within
    # half an LSB (quantisation of a near-constant signal is not dithered by the small noise)
    # plus the noise's standard error and 12 s of 3-h Gauss–Markov drift
    tr = sb.truth(t)
    e = sb.errors0
    pred_a = (1 + e[0:3]) * tr.f_b + e[6:9]
    pred_w = (1 + e[3:6]) * tr.w_ib_b + e[9:12]
    assert np.all(np.abs((acc - pred_a).mean(0)) < sc.accel_lsb_mps2 / 2 + 3e-4)
    assert np.all(np.abs((gyr - pred_w).mean(0)) < sc.gyro_lsb_radps / 2 + 3e-4)


def test_sim_saturates_at_full_scale():
    sb = SimBridge(scenario="static", seed=0, keep_readings=False,
                   scale=AdisScale(accel_range_g=0.5))
    dec = BridgeDecoder(scale=AdisScale(accel_range_g=0.5))
    out = dec.feed_messages(sb.messages_until(0.05))
    lim = AdisScale(accel_range_g=0.5).accel_limit_lsb * AdisScale().accel_lsb_mps2
    assert all(math.isclose(s.accel_mps2[2], -lim) for s in out)
    assert all("saturated" in s.flags for s in out)


def test_sim_faults_are_counted_consistently():
    plan = FaultPlan(crc=0.01, dlc=0.01, stale=0.01, drop_half=0.01, drop_sample=0.01,
                     unknown_id=0.01, alarm=0.01)
    sb = SimBridge(scenario="accel", seed=11, faults=plan)
    dec = BridgeDecoder()
    out = dec.feed_messages(sb.messages_until(5.0))
    dec.flush()
    c = dec.counters
    assert frame_arithmetic_holds(c)
    for r in ("crc", "dlc", "stale", "unpaired", "unknown_id", "partner_rejected"):
        assert c.rejected.get(r, 0) > 0, r
    assert c.missing_samples > 0 and c.flagged["alarm"] > 0
    assert c["samples"] == len(out)


def test_replay_is_bit_for_bit_deterministic():
    def run():
        sb = SimBridge(scenario="circle", seed=5, faults=FaultPlan(crc=0.01, drop_half=0.01))
        dec = BridgeDecoder()
        out = dec.feed_messages(sb.messages_until(3.0))
        return (np.array([[s.t_s, *s.accel_mps2, *s.gyro_radps] for s in out]),
                dict(dec.counters))
    (a, ca), (b, cb) = run(), run()
    assert a.tobytes() == b.tobytes() and ca == cb


def test_pairing_tolerates_reordering_within_window():
    g1, a1 = imu_pair(1)
    g2, a2 = imu_pair(2)
    _, out = decode(sync(0, 0) + imu_pair(0) + [g1, g2, a1, a2])
    assert [s.sample_index for s in out] == [0, 1, 2]


def test_raw_words_sanity():
    # ND is bit 15, EA bit 14, value in bits 13..0
    assert word14(-1) == 0x8000 | 0x3FFF
    assert word14(1, nd=False, ea=True) == 0x4001
    assert ID_GYRO == 0x0A0 and ID_ACCEL == 0x0A1
