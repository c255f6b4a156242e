"""The aiding tests' simulated IMU: a truth's body rate and specific force through one draw of
the sensor's errors and its white noise at the test's sample rate."""

from __future__ import annotations

import math

import numpy as np

from sinsd.sensors import SensorErrors


def noisy_imu(truth, sensor: SensorErrors, rng: np.random.Generator, fs: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """(gyro, accel) samples (K, 3) at ``fs`` Hz: ω̃ = (1 + s_g) ω + b_g + n_g and
    ã = (1 + s_a) f + b_a + n_a, the errors drawn once from the prior (mean + SD · N(0, 1),
    in the order s_a, s_g, b_a, b_g), the noise SD the table's per-sample SD at 819.2 SPS
    scaled by √(fs / 819.2) (the same density). Draws: the 12 errors, the accelerometer
    noise, then the gyro noise."""
    e = sensor.mean_vector() + sensor.sd_vector() * rng.standard_normal(12)
    sc = math.sqrt(fs / 819.2)
    ac = (1 + e[0:3]) * truth.f_b + e[6:9] + sensor.accel_noise_sd * sc * \
        rng.standard_normal(truth.f_b.shape)
    gy = (1 + e[3:6]) * truth.w_ib_b + e[9:12] + sensor.gyro_noise_sd * sc * \
        rng.standard_normal(truth.f_b.shape)
    return gy, ac
