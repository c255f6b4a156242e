"""Rest detection and levelling from one epoch's IMU samples (docs/aiding.md).

At rest the accelerometers measure only the reaction to gravity, f_b = Rᵀ (0, 0, −g), so
with roll φ and pitch θ::

    f_b = (g sin θ, −g cos θ sin φ, −g cos θ cos φ)
    φ = atan2(−f_y, −f_z),   θ = atan2(f_x, √(f_y² + f_z²))

(the tilt error is ≈ b_a / g for an accelerometer bias b_a). The gyros measure the Earth's
rate plus their bias; the Earth rate's horizontal part (≤ 7.3e-5 rad/s) is far below a MEMS
gyro's bias, so heading cannot be found this way.

The vehicle is taken to be at rest over an epoch when, for its samples,

- the spread of the specific-force magnitude is below ``accel_sd_max`` (m/s²) and its mean
  within ``accel_g_tol`` of normal gravity,
- every gyro axis' spread is below ``gyro_sd_max`` and the mean rate's norm below
  ``gyro_max`` (rad/s),
- and, when a GNSS speed is known, it is below ``speed_max`` (m/s).

The spreads are measured against the white noise expected at the samples' rate (thresholds
are ``k_sigma`` × the sensor's per-sample SD, but never below the absolute floors), so a
vibrating vehicle — a copter with its motors running — is not at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def level(f_b: Array) -> tuple[float, float]:
    """(roll, pitch) in rad from a mean specific force f_b (3,) m/s² at rest."""
    fx, fy, fz = (float(v) for v in f_b)
    return math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))


@dataclass(frozen=True, slots=True)
class RestLimits:
    """Thresholds of the rest test (see the module docstring)."""

    k_sigma: float = 3.0
    accel_sd_floor: float = 0.02  # m/s²
    gyro_sd_floor: float = 2e-3  # rad/s
    accel_g_tol: float = 0.3  # m/s²
    gyro_max: float = 0.02  # rad/s
    speed_max: float = 0.3  # m/s
    min_samples: int = 10


def at_rest(gyro: Array, accel: Array, *, gravity: float, accel_noise_sd: float,
            gyro_noise_sd: float, speed_mps: float | None = None,
            limits: RestLimits | None = None) -> bool:
    """Whether samples ``gyro``/``accel`` (K, 3) rad/s, m/s² look like a vehicle at rest
    (module docstring); the noise SDs are the sensor's per-sample SDs at these samples' rate."""
    lim = limits or RestLimits()
    gyro = np.asarray(gyro, float)
    accel = np.asarray(accel, float)
    if gyro.shape[0] < lim.min_samples:
        return False
    if speed_mps is not None and math.isfinite(speed_mps) and speed_mps > lim.speed_max:
        return False
    fn = np.linalg.norm(accel, axis=1)
    if abs(float(fn.mean()) - gravity) > lim.accel_g_tol:
        return False
    if float(fn.std()) > max(lim.k_sigma * accel_noise_sd, lim.accel_sd_floor):
        return False
    if float(np.linalg.norm(gyro.mean(axis=0))) > lim.gyro_max:
        return False
    return bool(np.all(gyro.std(axis=0) <= max(lim.k_sigma * gyro_noise_sd,
                                                lim.gyro_sd_floor)))
