"""The epoch builder: grouping on sensor time, means, and every kind of bad input counted."""

from __future__ import annotations

import numpy as np

from sinsd.runtime.epochs import EpochBuilder
from tests.runtime.fakes import Sample, samples


def _y(ss):
    return np.array([np.r_[s.accel_mps2, s.gyro_radps] for s in ss])


def test_epochs_on_sensor_time_mean_and_count():
    ss = samples(0.0, 3.05)
    b = EpochBuilder(1.0)
    eps = b.add(ss[:150], now=1.0) + b.add(ss[150:], now=2.0)  # batching does not matter
    assert [e.index for e in eps] == [0, 1, 2]
    assert [e.count for e in eps] == [100, 100, 100]
    np.testing.assert_allclose(eps[1].y, _y(ss[100:200]).mean(axis=0), rtol=0, atol=1e-15)
    assert eps[1].t_start == 1.0 and eps[1].t_end == 2.0
    assert eps[0].closed_at == 1.0 and eps[2].closed_at == 2.0
    assert not any(e.partial or e.gap or e.restart for e in eps)


def test_nonfinite_readings_and_times_are_dropped_and_counted():
    ss = samples(0.0, 1.02)
    bad = [Sample(0.491, np.array([np.nan, 0, 0]), np.zeros(3)),
           Sample(float("nan"), np.zeros(3), np.zeros(3)),
           Sample(0.492, np.zeros(3), np.array([0, np.inf, 0]))]
    b = EpochBuilder(1.0)
    (e,) = b.add(ss[:50] + bad + ss[50:], now=0.0)
    assert e.count == 100 and e.rejected == 2
    assert b.counters["rejected.nonfinite"] == 3
    assert np.isfinite(e.y).all()


def test_time_going_backwards_is_dropped_then_reanchored():
    b = EpochBuilder(1.0, reanchor_after=5)
    ss = samples(0.0, 2.5)
    b.add(ss, now=0.0)
    back = samples(1.0, 1.03)  # 3 stray old samples: dropped
    assert b.add(back, now=0.1) == []
    assert b.counters["time_backwards"] == 3 and b.counters["time_resets"] == 0
    # a restarted time base: many consecutive samples before the newest -> re-anchor
    restart = samples(0.0, 1.2)
    eps = b.add(restart, now=0.2)
    assert b.counters["time_resets"] == 1
    assert eps and eps[0].restart


def test_gaps_flag_the_epoch_and_jumps_restart_the_grid():
    b = EpochBuilder(1.0, gap_s=0.05, max_jump_s=60.0)
    eps = b.add(samples(0.0, 1.5) + samples(4.0, 5.5) + samples(500.0, 501.5), now=0.0)
    assert b.counters["gaps"] == 1 and b.counters["time_jumps"] == 1
    by_index = {e.index: e for e in eps}
    assert by_index[4].gap and not by_index[4].restart
    assert by_index[500].restart
    assert 1 in by_index and by_index[1].count == 50  # closed by the first sample after the gap


def test_flagged_samples_are_rejected_and_an_all_bad_epoch_has_no_observation():
    ss = samples(0.0, 2.01)
    flagged = [Sample(s.t_s, s.accel_mps2, s.gyro_radps, frozenset({"alarm"}))
               for s in ss[:100]]
    b = EpochBuilder(1.0)
    e0, e1 = b.add(flagged + ss[100:], now=0.0)
    assert e0.y is None and e0.count == 0 and e0.rejected == 100
    assert e1.count == 100
    assert b.counters["rejected.flagged"] == 100


def test_last_sample_time_follows_the_clock_of_arrival():
    b = EpochBuilder(1.0)
    assert b.last_sample_at is None
    b.add(samples(0.0, 0.1), now=7.0)
    assert b.last_sample_at == 7.0
    b.add([], now=9.0)
    assert b.last_sample_at == 7.0


def test_malformed_readings_are_dropped_and_counted():
    ss = samples(0.0, 1.02)
    bad = [Sample(0.491, np.zeros(2), np.zeros(3)), Sample(0.492, np.zeros(3), "x")]
    b = EpochBuilder(1.0)
    (e,) = b.add(ss[:50] + bad + ss[50:], now=0.0)
    assert e.count == 100 and e.rejected == 2
    assert b.counters["rejected.malformed"] == 2


def test_epochs_carry_their_valid_samples_and_chain_to_the_previous_one():
    ss = samples(0.0, 3.05)
    bad = Sample(1.505, np.array([np.nan, 0, 0]), np.zeros(3))
    flagged = Sample(1.515, np.zeros(3), np.zeros(3), frozenset({"saturated"}))
    ss = [s for s in ss if s.t_s < 1.505] + [bad] + [s for s in ss if 1.505 <= s.t_s < 1.515] + \
        [flagged] + [s for s in ss if s.t_s >= 1.515]
    eps = EpochBuilder(1.0).add(ss, now=1.0)
    e0, e1, e2 = eps
    good1 = [s for s in ss if 1.0 <= s.t_s < 2.0 and s is not bad and s is not flagged]
    np.testing.assert_array_equal(e1.times, [s.t_s for s in good1])
    np.testing.assert_array_equal(e1.gyro, [s.gyro_radps for s in good1])
    np.testing.assert_array_equal(e1.accel, [s.accel_mps2 for s in good1])
    assert e1.count == len(e1.times) == 100 and e1.rejected == 2 and e1.last_t == good1[-1].t_s
    assert e0.prev is None  # nothing before the first epoch
    u = e1.imu_epoch()
    assert u.t0 == e0.times[-1] == e1.prev[0] and u.duration == e1.times[-1] - e0.times[-1]
    np.testing.assert_array_equal(u.gyro0, e0.gyro[-1])
    np.testing.assert_array_equal(u.accel0, e0.accel[-1])
    assert e2.prev[0] == e1.times[-1]
    u0 = e0.imu_epoch()  # without a previous sample: from the first sample, none given at t0
    assert u0.t0 == e0.times[0] and u0.gyro0 is None


def test_a_restart_drops_the_previous_sample_a_gap_or_an_empty_epoch_keeps_it():
    ss = samples(0.0, 1.5) + samples(1.8, 4.05)  # a 0.3 s gap
    ss = [Sample(s.t_s, s.accel_mps2, s.gyro_radps, frozenset({"alarm"}))
          if 2.0 <= s.t_s < 3.0 else s for s in ss]  # epoch 2 without a valid sample
    ss += samples(500.0, 502.05)  # a forward jump: the grid restarts
    b = EpochBuilder(1.0, max_jump_s=60.0)
    eps = b.add(ss, now=1.0)
    by = {e.index: e for e in eps}
    assert by[1].gap and by[1].prev[0] == by[0].times[-1]
    assert by[2].count == 0 and by[2].last_t is None and by[2].y is None
    with np.testing.assert_raises(ValueError):
        by[2].imu_epoch()
    assert by[3].prev[0] == by[1].times[-1]  # chains over the epoch without samples
    assert by[500].restart and by[500].prev is None
    assert by[501].prev[0] == by[500].times[-1]
    assert b.counters["time_jumps"] == 1 and b.counters["gaps"] == 1
