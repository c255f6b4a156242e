"""ADIS16354-style IMU error model: per-run scale factors and biases, Gauss–Markov drift,
white noise (paper eq. 2). All randomness from an injected ``numpy.random.Generator``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd.sensors import SensorErrors
from sinsd.sim.truth import Truth

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ImuReadings:
    """Simulated readings at the truth's times: ``accel`` m/s², ``gyro`` rad/s, ``(K, 3)``;
    ``errors`` the true (s_a, s_ω, b_a, b_ω) at each time, ``(K, 12)``."""

    t: Array
    accel: Array
    gyro: Array
    errors: Array


def draw_errors(sensor: SensorErrors, rng: np.random.Generator) -> Array:
    """One run's true (s_a, s_ω, b_a, b_ω), ``(12,)``, drawn from N(mean, SD²) (Table 1/2)."""
    return sensor.mean_vector() + sensor.sd_vector() * rng.standard_normal(12)


def gauss_markov_path(e0: Array, t: Array, sensor: SensorErrors, rng: np.random.Generator
                      ) -> Array:
    """Exact first-order Gauss–Markov paths from e0 at times t (reverting to the prior mean):
    e_{k+1} = μ + Φ (e_k − μ) + σ √(1 − Φ²) ξ,  Φ = e^(−Δt/τ)."""
    mu, sd, tau = sensor.mean_vector(), sensor.sd_vector(), sensor.tau_vector()
    out = np.empty((t.size, 12))
    out[0] = e0
    dt = np.diff(t)
    xi = rng.standard_normal((max(t.size - 1, 0), 12))
    for k in range(1, t.size):
        phi = np.exp(-dt[k - 1] / tau)
        out[k] = mu + phi * (out[k - 1] - mu) + sd * np.sqrt(1.0 - phi**2) * xi[k - 1]
    return out


def simulate_readings(truth: Truth, errors0: Array, sensor: SensorErrors,
                      rng: np.random.Generator, *, accel_noise_sd: float | None = None,
                      gyro_noise_sd: float | None = None, drift: bool = True) -> ImuReadings:
    """Readings Y_a = (1 + s_a) f + b_a + n_a, Y_ω = (1 + s_ω) ω_ib + b_ω + n_ω (eq. 2).

    Noise SDs default to the sensor table's (one reading per sample of ``truth``).
    """
    sa = sensor.accel_noise_sd if accel_noise_sd is None else accel_noise_sd
    sw = sensor.gyro_noise_sd if gyro_noise_sd is None else gyro_noise_sd
    e = gauss_markov_path(errors0, truth.t, sensor, rng) if drift else np.tile(
        errors0, (truth.t.size, 1))
    n = rng.standard_normal((truth.t.size, 6))
    accel = (1.0 + e[:, 0:3]) * truth.f_b + e[:, 6:9] + sa * n[:, :3]
    gyro = (1.0 + e[:, 3:6]) * truth.w_ib_b + e[:, 9:12] + sw * n[:, 3:]
    return ImuReadings(truth.t, accel, gyro, e)
