"""Levelling and rest detection on simulated samples: the tilt of a vehicle at rest within
the accelerometer-bias bound, a parked vehicle at rest, a hovering or driving one not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd import quat
from sinsd.aiding.rest import at_rest, level
from sinsd.sim.truth import trajectory

G = 9.8156


@pytest.mark.parametrize("roll,pitch", [(0.0, 0.0), (0.3, -0.2), (-1.0, 0.7), (2.5, 0.1)])
def test_level_recovers_roll_and_pitch(roll, pitch):
    R = quat.dcm(quat.from_euler(roll, pitch, 1.234))
    f_b = R.T @ np.array([0.0, 0.0, -G])
    assert level(f_b) == pytest.approx((roll, pitch), abs=1e-12)


def test_tilt_error_is_about_bias_over_g():
    f_b = np.array([0.0, 0.0, -G]) + np.array([0.05, 0.0, 0.0])
    roll, pitch = level(f_b)
    assert roll == pytest.approx(0.0, abs=1e-12)
    assert pitch == pytest.approx(0.05 / G, rel=1e-3)


def test_parked_vehicle_is_at_rest_and_a_moving_one_is_not():
    rng = np.random.default_rng(1)
    n, sa, sg = 200, 0.01, 1e-3
    accel = np.array([0.1, -0.05, -G]) + sa * rng.standard_normal((n, 3))
    gyro = np.array([3e-3, -2e-3, 1e-3]) + sg * rng.standard_normal((n, 3))
    assert at_rest(gyro, accel, gravity=G, accel_noise_sd=sa, gyro_noise_sd=sg)
    assert not at_rest(gyro, accel, gravity=G, accel_noise_sd=sa, gyro_noise_sd=sg,
                       speed_mps=2.0)
    # Vibration (motors running) breaks the rest even with a zero mean motion.
    t = np.arange(n) / 400.0
    vib = 0.5 * np.sin(2 * math.pi * 120 * t)[:, None] * np.array([0.0, 0.0, 1.0])
    assert not at_rest(gyro, accel + vib, gravity=G, accel_noise_sd=sa, gyro_noise_sd=sg)
    for name in ("copter", "car"):
        tr = trajectory(name, 20.0 + np.arange(n) / 100.0)
        assert not at_rest(tr.w_ib_b, tr.f_b, gravity=G, accel_noise_sd=sa, gyro_noise_sd=sg)
