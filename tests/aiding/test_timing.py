"""Cutting an epoch at a measurement time: the two parts' increments compose to the whole
epoch's (the belief predicted in two steps lands where one step does)."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.aiding.timing import cut_epoch, gyro_at
from sinsd.models.nav import NavModel, NavParams, split_epochs
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory

IDEAL = SensorErrors(accel_noise_sd=0.0, gyro_noise_sd=0.0, accel_scale_mean=0.0,
                     gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0)


@pytest.mark.parametrize("kind", ["point", "mean"])
@pytest.mark.parametrize("t_m", [3.4567, 3.5, 3.0004])
def test_two_part_prediction_equals_one(kind, t_m):
    fs = 200.0
    truth = trajectory("copter", np.arange(0, int(5 * fs) + 1) / fs)
    m = NavModel(NavParams(sensor=IDEAL, sample_rate_hz=fs, sample_kind=kind))
    eps = split_epochs(truth.t, truth.w_ib_b, truth.f_b, t0=0.0)
    u = eps[3]  # (3, 4]
    x, _ = m.initial_belief(r_ned=truth.r_ned[600], v_ned=truth.v_ned[600], q=truth.q[600],
                            pos_sd=1.0, vel_sd=0.1, att_sd_rad=0.01)
    a, b = cut_epoch(u, t_m, kind)
    assert a.t[-1] == pytest.approx(t_m) and b.t0 == pytest.approx(t_m)
    assert a.t.size + b.t.size in (u.t.size, u.t.size + 1)
    one = m.propagate(x, u.duration, u)
    two = m.propagate(m.propagate(x, a.duration, a), b.duration, b)
    d = m.difference(two, one)
    # The only difference is the coning/sculling of the one interval that was cut.
    assert np.linalg.norm(d[:3]) < 1e-4 and np.linalg.norm(d[3:6]) < 1e-4
    assert np.linalg.norm(d[6:9]) < 1e-6


def test_cut_outside_the_epoch_is_refused():
    u = split_epochs(np.array([0.1, 0.5, 0.9]), np.zeros((3, 3)), np.zeros((3, 3)), t0=0.0)[0]
    with pytest.raises(ValueError, match="outside"):
        cut_epoch(u, 0.95)


def test_gyro_at_interpolates():
    u = split_epochs(np.array([0.1, 0.5, 0.9]), np.arange(9.0).reshape(3, 3),
                     np.zeros((3, 3)), t0=0.0)[0]
    np.testing.assert_allclose(gyro_at(u, 0.3), [1.5, 2.5, 3.5])


def test_cuts_are_memoised_on_the_epoch():
    t = np.arange(1, 101) / 100.0
    u = split_epochs(t, np.zeros((100, 3)), np.tile([0.0, 0.0, -9.8], (100, 1)), t0=0.0)[0]
    a, b = cut_epoch(u, 0.2, "mean"), cut_epoch(u, 0.2, "mean")
    assert a[0] is b[0] and a[1] is b[1]
    assert cut_epoch(u, 0.2, "point")[0] is not a[0]
