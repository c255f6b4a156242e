"""Monte Carlo runs of the paper's experiment: truth, sensor errors, observations, ICs.

One run = a truth trajectory at the epoch times, one draw of the IMU's scale factors and
biases (with Gauss–Markov drift), one observation per epoch (the paper's 1 Hz data: one
reading with the table's noise SD) and initial conditions "as a GNSS receiver would give
them" (the defaults of :class:`InitialSigmas`, ``docs/study.md``). All randomness from the
injected Generator, in a fixed order, so common random numbers follow from reusing a run
across filters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.models.paper import SinsModel, initial_state
from sinsd.sim.imu import draw_errors, simulate_readings
from sinsd.sim.truth import trajectory
from sinsd.state import N_STATE

Array = NDArray[np.float64]


@dataclass(frozen=True)
class InitialSigmas:
    """Initial-condition SDs (our defaults; the paper gives no numbers)."""

    pos_sd_m: tuple[float, float, float] = (3.0, 3.0, 5.0)  # N, E, D
    vel_sd_mps: float = 0.1
    att_sd_deg: float = 1.0
    accel_sd_mps2: float = 1.0  # vague prior on the specific-force state (linearisation pt)
    rate_sd_radps: float = 0.1  # vague prior on the rate state


@dataclass(frozen=True)
class MonteCarloRun:
    """Everything one run feeds a filter, and the truth to score it against."""

    scenario: str
    t: Array  # epoch times, s, (K,)
    x_true: Array  # (K, 28), sensor errors included
    y: Array  # observations, (K, 6)
    R: Array  # observation noise covariance, (6, 6)
    x0: Array  # initial estimate, (28,)
    P0: Array  # initial covariance, (28, 28)


def make_run(model: SinsModel, scenario: str, rng: np.random.Generator, *,
             duration_s: float = 60.0, rate_hz: float = 1.0,
             ic: InitialSigmas | None = None, sensor_errors: bool = True,
             noise: bool = True, ic_errors: bool = True) -> MonteCarloRun:
    """Draw one run. ``sensor_errors=False`` makes the true scale factors and biases zero
    (with the filter's prior at the truth), ``noise=False`` removes the white noise and
    ``ic_errors=False`` starts the filter at the true position, velocity and attitude."""
    ic = ic or InitialSigmas()
    p = model.params
    sensor = p.sensor
    n_ep = round(duration_s * rate_hz) + 1
    t = np.arange(n_ep) / rate_hz
    truth = trajectory(scenario, t, lat0_rad=p.lat0_rad, h0_m=p.h0_m)
    e0 = draw_errors(sensor, rng) if sensor_errors else np.zeros(12)
    read = simulate_readings(truth, e0, sensor, rng, drift=sensor_errors,
                             accel_noise_sd=None if noise else 0.0,
                             gyro_noise_sd=None if noise else 0.0)
    if not model.params.earth_rate_in_obs:
        raise ValueError("the simulator's gyro senses Earth rate; keep earth_rate_in_obs on")
    x_true = np.zeros((n_ep, N_STATE))
    x_true[:, :16] = truth.state()[:, :16]
    x_true[:, 16:] = read.errors
    y = np.concatenate([read.accel, read.gyro], axis=1)
    R = model.obs_noise_cov(1)
    # Initial conditions: truth plus GNSS-grade errors.
    draws = rng.standard_normal(9)
    k = 1.0 if ic_errors else 0.0
    r0 = truth.r_ned[0] + k * np.asarray(ic.pos_sd_m) * draws[0:3]
    v0 = truth.v_ned[0] + k * ic.vel_sd_mps * draws[3:6]
    att = math.radians(ic.att_sd_deg)
    q0 = quat.multiply(truth.q[0], quat.from_rotvec(k * att * draws[6:9]))
    x0, P0 = initial_state(model, r_ned=r0, v_ned=v0, q=q0, y0=y[0], pos_sd=ic.pos_sd_m,
                           vel_sd=ic.vel_sd_mps, att_sd_rad=att, accel_sd=ic.accel_sd_mps2,
                           rate_sd=ic.rate_sd_radps)
    return MonteCarloRun(scenario, t, x_true, y, R, x0, P0)
