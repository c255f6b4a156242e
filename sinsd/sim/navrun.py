"""Monte Carlo runs for the navigation model: IMU samples at the sensor's rate from the truth.

One run samples the high-rate truth (:func:`sinsd.sim.truth.trajectory`) as an IMU would at
``rate_hz``, with the run's sensor errors and white noise, and cuts the stream into 1-s
:class:`~sinsd.models.nav.ImuEpoch` inputs (:func:`~sinsd.models.nav.split_epochs`)::

    ã_k = (1 + s_a,i) f̄_k + b_a,i + σ_a(f) n_a,k      ω̃_k = (1 + s_g,i) ω̄_k + b_g,i + σ_g(f) n_g,k

- ``kind="point"``: f̄_k, ω̄_k are the truth at the sample time t_k = k/f;
  ``kind="mean"``: their mean over (t_{k−1}, t_k] (8-point Gauss–Legendre quadrature of the
  closed-form or dense truth), what an IMU that integrates internally delivers: a vibration
  above the Nyquist rate then enters through its mean over the interval, not aliased;
- the sensor errors (s_a, s_g, b_a, b_g) of epoch i (samples in (t_i, t_{i+1}]) are the
  Gauss–Markov path of :func:`sinsd.sim.imu.gauss_markov_path` at the epoch start t_i, held
  over the epoch: exactly the navigation model's assumption, and the same realisation for
  any sample rate whose epochs end at the same times;
- σ(f) = σ_table · √(f / 819.2): the table's SDs are per sample at 819.2 SPS (white-noise
  density N = σ²/819.2, :func:`sinsd.models.preintegration.psd_from_sample_sd`), so every
  rate carries the same density.

Draw order from the run's Generator: the errors at t = 0 (12), the Gauss–Markov innovations
(K − 1, 12), the initial-condition errors (9), the white noise (samples, 6). The first two are
those of the paper model's run (:func:`sinsd.sim.scenario.make_run`) from the same Generator,
so with 1-s epochs a nav run and a paper run from one seed share the sensor-error path; the
initial errors come before the noise so they too agree between sample rates.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.models.nav import N_PARAM, ImuEpoch, NavModel, split_epochs
from sinsd.models.preintegration import SAMPLE_KINDS
from sinsd.sim.imu import draw_errors, gauss_markov_path
from sinsd.sim.scenario import InitialSigmas
from sinsd.sim.truth import trajectory

Array = NDArray[np.float64]

TABLE_RATE_HZ = 819.2  # the rate at which the sensor tables' noise SDs hold (ADIS16354)
GL_NODES = 8  # Gauss–Legendre nodes per sample interval for "mean" samples


@dataclass(frozen=True)
class NavRun:
    """One run for the nav model: inputs, truth at the epoch ends and the prior."""

    scenario: str
    t: Array  # (K,) s: 0, then the end of each epoch
    epochs: tuple[ImuEpoch, ...]  # (K − 1) noisy 1-s epochs, the filters' input
    x_true: Array  # (K, 22) true state (sensor errors included)
    x0: Array  # (22,) initial estimate
    P0: Array  # (21, 21) initial covariance
    rate_hz: float
    kind: str
    duration_s: float


@functools.lru_cache(maxsize=16)
def ideal_samples(scenario: str, rate_hz: float, kind: str, duration_s: float,
                  lat0_rad: float, h0_m: float) -> tuple[Array, Array, Array]:
    """(t (N + 1,), ω_ib (N + 1, 3) rad/s, f_b (N + 1, 3) m/s²): what an error-free IMU reads
    at t_k = k/f, k = 0 … N = round(duration·f); ``kind="mean"`` gives each sample the mean
    over (t_{k−1}, t_k] (the k = 0 sample is the point value). Cached: one truth per
    scenario serves every run."""
    if kind not in SAMPLE_KINDS:
        raise ValueError(f"sample kind must be one of {', '.join(SAMPLE_KINDS)}, got {kind!r}")
    if not rate_hz > 0:
        raise ValueError(f"sample rate must be > 0 Hz, got {rate_hz}")
    n = round(duration_s * rate_hz)
    t = np.arange(n + 1) / rate_hz
    kw = {"lat0_rad": lat0_rad, "h0_m": h0_m}
    if kind == "point":
        tr = trajectory(scenario, t, **kw)
        w, f = tr.w_ib_b, tr.f_b
    else:
        x, wq = np.polynomial.legendre.leggauss(GL_NODES)
        h = 1.0 / rate_hz
        nodes = (t[1:, None] - h) + 0.5 * h * (x[None, :] + 1.0)  # (N, nodes)
        tr = trajectory(scenario, np.concatenate([[0.0], nodes.ravel()]), **kw)
        wn = 0.5 * wq[None, :, None]
        w = np.vstack([tr.w_ib_b[:1], np.sum(tr.w_ib_b[1:].reshape(n, GL_NODES, 3) * wn, 1)])
        f = np.vstack([tr.f_b[:1], np.sum(tr.f_b[1:].reshape(n, GL_NODES, 3) * wn, 1)])
    for a in (t, w, f):
        a.setflags(write=False)
    return t, w, f


def noise_sd(table_sd: float, rate_hz: float) -> float:
    """Per-sample white-noise SD at ``rate_hz`` of the density the table gives at 819.2 SPS:
    σ_f = σ_table · √(f / 819.2)."""
    return float(table_sd) * math.sqrt(rate_hz / TABLE_RATE_HZ)


def readings(t: Array, w: Array, f: Array, te: Array, E: Array) -> tuple[Array, Array]:
    """Error-laden, noise-free readings (gyro, accel) of the ideal samples ``w``/``f`` at
    times ``t``: the errors ``E`` (K, 12) of epoch i (s_a, s_g, b_a, b_g) held over the
    samples in (te_i, te_{i+1}]; ω̃ = (1 + s_g) ω + b_g, ã = (1 + s_a) f + b_a."""
    ep = np.clip(np.searchsorted(te, t, side="left") - 1, 0, None)
    Es = E[ep]
    return (1.0 + Es[:, 3:6]) * w + Es[:, 9:12], (1.0 + Es[:, 0:3]) * f + Es[:, 6:9]


def cut_epochs(t: Array, gyro: Array, accel: Array, epoch_s: float = 1.0
               ) -> tuple[ImuEpoch, ...]:
    """Samples ``t`` (N + 1,) from t = 0 cut into epochs; the t = 0 sample is the first
    epoch's ``gyro0``/``accel0``."""
    eps = split_epochs(t[1:], gyro[1:], accel[1:], t0=float(t[0]), epoch_s=epoch_s)
    eps[0] = replace(eps[0], gyro0=gyro[0], accel0=accel[0], _memo={})
    return tuple(eps)


def epoch_ends(t: Array, epoch_s: float = 1.0) -> Array:
    """(K,) 0 then the last sample time of each epoch of samples ``t`` (N + 1,)."""
    ends = [e.t[-1] for e in split_epochs(t[1:], np.zeros((t.size - 1, 3)),
                                          np.zeros((t.size - 1, 3)), t0=float(t[0]),
                                          epoch_s=epoch_s)]
    return np.concatenate([[float(t[0])], ends])


def run_samples(model: NavModel, run: NavRun) -> tuple[Array, Array, Array]:
    """The ideal samples (t, ω_ib, f_b) of ``run``'s truth (cached per scenario)."""
    p = model.params
    return ideal_samples(run.scenario, run.rate_hz, run.kind, run.duration_s, p.lat0_rad,
                         p.h0_m)


def clean_epochs(model: NavModel, run: NavRun, E: Array | None = None
                 ) -> tuple[ImuEpoch, ...]:
    """``run``'s epochs without white noise, with the sensor errors ``E`` (K, 12) held per
    epoch (default: the run's true errors): the true increments of the Cramér–Rao bound."""
    t, w, f = run_samples(model, run)
    g, a = readings(t, w, f, run.t, run.x_true[:, 10:] if E is None else E)
    return cut_epochs(t, g, a)


def make_nav_run(model: NavModel, scenario: str, rng: np.random.Generator, *,
                 duration_s: float = 60.0, rate_hz: float = 100.0, kind: str = "mean",
                 ic: InitialSigmas | None = None) -> NavRun:
    """One run with 1-s epochs (module docstring)."""
    ic = ic or InitialSigmas()
    p = model.params
    sensor = p.sensor
    t, w, f = ideal_samples(scenario, float(rate_hz), kind, float(duration_s), p.lat0_rad,
                            p.h0_m)
    te = epoch_ends(t)
    e0 = draw_errors(sensor, rng)
    E = gauss_markov_path(e0, te, sensor, rng)  # (K, 12): s_a, s_g, b_a, b_g
    draws = rng.standard_normal(9)
    noise = rng.standard_normal((t.size, 6))
    gyr, acc = readings(t, w, f, te, E)
    gyr = gyr + noise_sd(sensor.gyro_noise_sd, rate_hz) * noise[:, 3:]
    acc = acc + noise_sd(sensor.accel_noise_sd, rate_hz) * noise[:, :3]
    truth = trajectory(scenario, te, lat0_rad=p.lat0_rad, h0_m=p.h0_m)
    x_true = np.empty((te.size, N_PARAM))
    x_true[:, 0:3], x_true[:, 3:6], x_true[:, 6:10] = truth.r_ned, truth.v_ned, truth.q
    x_true[:, 10:] = E
    att = math.radians(ic.att_sd_deg)
    r0 = truth.r_ned[0] + np.asarray(ic.pos_sd_m) * draws[0:3]
    v0 = truth.v_ned[0] + ic.vel_sd_mps * draws[3:6]
    q0 = quat.multiply(truth.q[0], quat.from_rotvec(att * draws[6:9]))
    x0, P0 = model.initial_belief(r_ned=r0, v_ned=v0, q=q0, pos_sd=np.asarray(ic.pos_sd_m),
                                  vel_sd=ic.vel_sd_mps, att_sd_rad=att)
    return NavRun(scenario, te, cut_epochs(t, gyr, acc), x_true, x0, P0, float(rate_hz), kind,
                  float(duration_s))


__all__ = ["GL_NODES", "TABLE_RATE_HZ", "NavRun", "clean_epochs", "cut_epochs", "epoch_ends",
           "ideal_samples", "make_nav_run", "noise_sd", "readings", "run_samples"]
