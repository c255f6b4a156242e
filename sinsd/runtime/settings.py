"""The runtime's :class:`~sinsd.runtime.pipeline.Settings` from a loaded configuration."""

from __future__ import annotations

import math

from sinsd import quat
from sinsd.config import Config
from sinsd.runtime.init import InitialConditions
from sinsd.runtime.pipeline import Settings
from sinsd.sensors import SensorErrors


def sensor_errors(cfg: Config) -> SensorErrors:
    """``[sensor]`` as the model's :class:`SensorErrors` (names match one to one)."""
    s = cfg.sensor
    names = [f for f in SensorErrors.__dataclass_fields__ if hasattr(s, f)]
    return SensorErrors(**{n: getattr(s, n) for n in names})


def settings_from_config(cfg: Config) -> Settings:
    f, g, rt = cfg.filter, cfg.gnss, cfg.runtime
    c = g.config
    q = quat.from_euler(*(math.radians(a) for a in c.euler_deg))
    ic = InitialConditions(
        lat_deg=c.lat_deg, lon_deg=c.lon_deg, alt_m=c.alt_m,
        v_ned=tuple(float(v) for v in c.velocity_ned_mps),
        q=tuple(float(v) for v in q),
        pos_sd=tuple(float(v) for v in c.position_sigma_m),
        vel_sd=tuple(float(v) for v in c.velocity_sigma_mps),
        att_sd_rad=tuple(math.radians(v) for v in c.attitude_sigma_deg))
    return Settings(
        model=f.model, kind=f.kind, fallback=f.fallback, on_overrun=f.on_overrun,
        budget_ms=f.budget_ms,
        rate_hz=f.rate_hz, filter_options=f.filter_options(), seed=f.seed,
        sensor=sensor_errors(cfg), q_accel=f.q_accel, q_gyro=f.q_gyro,
        obs_floor=(f.obs_floor_accel_mps2,) * 3 + (f.obs_floor_gyro_radps,) * 3,
        init_mode="config" if g.source == "config" else "gnss", config_ic=ic,
        min_accuracy_m=g.min_accuracy_m, max_velocity_accuracy_mps=g.max_velocity_accuracy_mps,
        stale_timeout_s=rt.stale_timeout_s, min_sample_fraction=rt.min_sample_fraction,
        reinit_inflation=rt.reinit_inflation, sample_rate_hz=cfg.sensor.noise_rate_hz,
        sample_kind=cfg.sensor.sample_kind)
