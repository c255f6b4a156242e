"""IMU-only drift on a real log: how far each model dead-reckons from the autopilot's solution.

Windows of ``window_s`` seconds start every ``step_s`` seconds. Each starts from the
autopilot's own position, velocity and attitude at its start time t₀ (the log's reference
solution, ``drivers.reference``), with the local NED frame's origin there, and integrates the
log's IMU samples alone to t₀ + ``window_s``:

- ``nav``: the navigation model's propagation of the mean (the IMU as the input, pre-integrated
  per 1-s epoch at the samples' own rate, sensor errors at zero);
- ``paper``: the paper model's square-root cubature filter, each 1-s epoch's mean reading as
  its observation (noise σ²/count) and its prediction holding the specific force and rate
  constant over the epoch.

The drift of a window is the horizontal distance between the model's position and the
autopilot's at the window's end. The method and the figures measured on the shipped logs
are in docs/nav-model.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drivers.reference import Reference, interp, read_reference
from drivers.samples import Counters, ImuSample
from sinsd import quat
from sinsd.earth import geodetic_to_ned
from sinsd.models.nav import ImuEpoch, NavModel, NavParams
from sinsd.sensors import SensorErrors

Array = NDArray[np.float64]

# A calibrated autopilot IMU: zero-mean errors (the means are not used by a mean propagation;
# the SDs only size the paper filter's prior).
CALIBRATED = SensorErrors(accel_scale_mean=0.0, gyro_scale_mean=0.0, accel_bias_mean=0.0,
                          gyro_bias_mean=0.0, accel_noise_sd=0.05, gyro_noise_sd=0.005,
                          accel_scale_sd=0.005, gyro_scale_sd=0.005, accel_bias_sd=0.05,
                          gyro_bias_sd=0.002)


@dataclass(frozen=True)
class DriftResult:
    """Horizontal drift (m) at the end of each window, per model, and the window starts."""

    t0_s: Array
    drift_m: dict[str, Array]
    sample_rate_hz: float

    def summary(self) -> dict[str, dict[str, float]]:
        """Median and 90th percentile per model, m."""
        return {m: {"median_m": float(np.median(d)), "p90_m": float(np.percentile(d, 90)),
                    "windows": int(d.size)} for m, d in self.drift_m.items()}


def read_imu(path: str | Path) -> tuple[Array, Array, Array]:
    """(t (K,), gyro (K, 3), accel (K, 3)) of an autopilot log's IMU samples, boot time s."""
    from drivers.logformat import log_format

    fmt = log_format(path)
    counters = Counters()
    if fmt == "ulog":
        from drivers.ulog import read_ulog

        items = read_ulog(path, counters=counters)
    elif fmt == "dataflash":
        from drivers.dataflash import read_dataflash

        items = read_dataflash(path, counters=counters)
    else:
        raise ValueError(f"{path}: expected a ULog or DataFlash log (got {fmt})")
    imu = [i for i in items if isinstance(i, ImuSample)]
    t = np.array([s.t_s for s in imu])
    return t, np.array([s.gyro_radps for s in imu]), np.array([s.accel_mps2 for s in imu])


def imu_only_drift(path: str | Path, *, window_s: float = 10.0, step_s: float = 5.0,
                   models: tuple[str, ...] = ("nav", "paper"), sample_kind: str = "mean"
                   ) -> DriftResult:
    """IMU-only windows over the log at ``path`` (see the module docstring)."""
    t, gyro, accel = read_imu(path)
    ref = read_reference(path)
    rate = float(1.0 / np.median(np.diff(t)))
    starts = np.arange(max(t[0], ref.t_s[0]) + 1.0, min(t[-1], ref.t_s[-1]) - window_s,
                       step_s)
    out: dict[str, list[float]] = {m: [] for m in models}
    kept = []
    for t0 in starts:
        init = _reference_state(ref, t0)
        end = _reference_state(ref, t0 + window_s)
        if init is None or end is None:
            continue
        lat0, lon0, h0, v0, rpy0 = init
        r_end = geodetic_to_ned(math.radians(end[0]), math.radians(end[1]), end[2],
                                math.radians(lat0), math.radians(lon0), h0)
        i0 = int(np.searchsorted(t, t0))
        sel = slice(i0, int(np.searchsorted(t, t0 + window_s, side="right")))
        kept.append(t0)
        q0 = quat.from_euler(*rpy0)
        for m in models:
            r = _run(m, t[sel], gyro[sel], accel[sel], t0=float(t[i0 - 1]) if i0 else t0,
                     lat0=lat0, h0=h0, v0=v0, q0=q0, rate=rate, kind=sample_kind)
            out[m].append(float(np.hypot(*(r[:2] - np.asarray(r_end)[:2]))))
    return DriftResult(np.array(kept), {m: np.array(v) for m, v in out.items()}, rate)


def _at(ref: Reference, t: float, x: Array, *, angle: bool = False) -> float:
    """``x`` of the reference at ``t``, interpolated over its finite rows only."""
    ok = np.isfinite(x)
    return float(interp(np.array([t]), ref.t_s[ok], x[ok], angle=angle)[0])


def _reference_state(ref: Reference, t: float):
    lat, lon, alt = (_at(ref, t, x) for x in (ref.lat_deg, ref.lon_deg, ref.alt_m))
    v = np.array([_at(ref, t, ref.vel_ned_mps[:, k]) for k in range(3)])
    rpy = np.array([_at(ref, t, ref.rpy_rad[:, k], angle=True) for k in range(3)])
    if not (np.isfinite([lat, lon, alt]).all() and np.isfinite(v).all()
            and np.isfinite(rpy).all()):
        return None
    return lat, lon, alt, v, rpy


def _epochs(t: Array, gyro: Array, accel: Array, t0: float) -> list[ImuEpoch]:
    """1-s epochs of samples after ``t0`` (the last may be shorter)."""
    out, start, prev = [], t0, None
    k = 0
    while k < t.size:
        j = int(np.searchsorted(t, start + 1.0, side="right"))
        j = max(j, k + 1)
        g0 = None if prev is None else gyro[prev]
        a0 = None if prev is None else accel[prev]
        out.append(ImuEpoch(t[k:j], gyro[k:j], accel[k:j], float(start), g0, a0))
        start, prev, k = float(t[j - 1]), j - 1, j
    return out


def _run(model: str, t: Array, gyro: Array, accel: Array, *, t0: float, lat0: float,
         h0: float, v0: Array, q0: Array, rate: float, kind: str) -> Array:
    """The position (NED, m) at the last sample after integrating from t0."""
    epochs = _epochs(t, gyro, accel, t0)
    if model == "nav":
        m = NavModel(NavParams(lat0_rad=math.radians(lat0), h0_m=h0, sensor=CALIBRATED,
                               sample_rate_hz=rate, sample_kind=kind))
        x, _ = m.initial_belief(r_ned=np.zeros(3), v_ned=v0, q=q0, pos_sd=1.0, vel_sd=0.1,
                                att_sd_rad=0.01)
        for u in epochs:
            x = m.propagate(x, u.duration, u)
        return x[:3]
    if model == "paper":
        from sinsd.filters import make_filter
        from sinsd.models.paper import ModelParams, SinsModel, initial_state

        pm = SinsModel(ModelParams(lat0_rad=math.radians(lat0), h0_m=h0, sensor=CALIBRATED))
        ys = [np.concatenate([u.accel.mean(axis=0), u.gyro.mean(axis=0)]) for u in epochs]
        x0, P0 = initial_state(pm, r_ned=np.zeros(3), v_ned=v0, q=q0, y0=ys[0], pos_sd=1.0,
                               vel_sd=0.1, att_sd_rad=0.01)
        f = make_filter("sckf", pm)
        b = f.initialize(x0, P0)
        for u, y in zip(epochs, ys, strict=True):
            b, _ = f.step(b, u.duration, y, pm.obs_noise_cov(u.t.size))
        return f.mean_cov(b)[0][:3]
    raise ValueError(f"unknown model {model!r}; expected nav or paper")
