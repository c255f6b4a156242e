"""A second link's times on the IMU's time base through the host's receive times."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.samples import GnssFix, ImuSample
from sinsd.daemon.timebase import OffsetTracker, TimeBaseMap


def _imu(t):
    return ImuSample(t, np.zeros(3), np.zeros(3), 25.0, frozenset(), 0, "sim")


def _fix(t):
    return GnssFix(t, 56.0, 85.0, 150.0, np.zeros(3), 1.0, 1.0, 0.1, 3)


def test_two_clocks_are_mapped_within_the_smallest_latencies():
    """IMU on a bridge clock (host − 500 s), GNSS on an autopilot's boot time (host − 2000 s),
    both delivered with random latencies of 0.5..30 ms, and the daemon starting 3 s behind its
    IMU (a backlog it works off at 2× real time): no fix is mapped until both estimates have
    settled, then every one within 30 ms and the shift within 2 ms."""
    rng = np.random.default_rng(4)
    m = TimeBaseMap()
    out = []
    assert m.to_imu_time([_fix(100.0)], 2100.0) == [] and m.unmapped == 1
    for k in range(200):
        host = 2100.0 + 0.1 * k
        backlog = max(3.0 - 0.1 * k, 0.0)  # caught up after 3 s
        m.observe_imu([_imu(host - 500.0 - backlog - 0.01), _imu(host - 500.0 - backlog)],
                      host + rng.uniform(5e-4, 0.03))
        if k % 2:
            t_fix = host - 2000.0
            got = m.to_imu_time([_fix(t_fix)], host + rng.uniform(5e-4, 0.03))
            if k < 30:  # the IMU's latency is still shrinking
                assert got == []
            out += got
            if got:
                assert got[0].t_s - (t_fix + 1500.0) == pytest.approx(0.0, abs=0.03)
    assert m.unmapped >= 16 and len(out) == 100 - m.unmapped + 1
    assert m.shift_s == pytest.approx(1500.0, abs=2e-3)


def test_drift_is_followed_and_a_clock_reset_reanchors():
    tr = OffsetTracker(drift_rate=2e-4, jump_s=1.0)
    # the link's clock runs 100 ppm slow: its offset rises 1e-4 s per s
    for k in range(1000):
        host = float(k)
        tr.observe(host * (1 - 1e-4), host)
    assert tr.offset == pytest.approx(999 * 1e-4, abs=2e-4)
    tr.observe(0.0, 1000.0)  # the link rebooted: its clock restarts at 0
    assert tr.resets == 1 and tr.offset == pytest.approx(1000.0)


def test_a_reader_falling_behind_does_not_move_the_offset():
    """Items queue up for 3 s (a loaded host): their receive times grow, the offset moves by
    no more than the drift allowance (2e-4 s/s × 6 s)."""
    tr = OffsetTracker()
    for k in range(100):
        tr.observe(0.01 * k, 100.0 + 0.01 * k + 0.001)
    for k in range(100, 400):  # a growing backlog: 1 s of link time per 2 s of host time
        tr.observe(0.01 * k, 100.0 + 0.02 * k - 1.0 + 0.001)
    assert tr.resets == 0 and tr.offset == pytest.approx(100.001, abs=1.3e-3)


def test_a_settled_map_stays_in_use_while_it_is_refined():
    m = TimeBaseMap()
    for k in range(30):  # 3 s at 10 Hz, latencies 20 ms
        host = 10.0 + 0.1 * k
        m.observe_imu([_imu(host - 5.0)], host + 0.02)
        m.to_imu_time([_fix(host - 50.0)], host + 0.02)
    assert m.shift_s == pytest.approx(45.0)
    m.observe_imu([_imu(13.0 - 5.0)], 13.0 + 0.001)  # a faster delivery: 19 ms better
    got = m.to_imu_time([_fix(13.0 - 50.0)], 13.0 + 0.02)
    assert len(got) == 1 and m.shift_s == pytest.approx(45.019)
