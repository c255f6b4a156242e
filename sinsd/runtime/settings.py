"""The runtime's :class:`~sinsd.runtime.pipeline.Settings` from a loaded configuration."""

from __future__ import annotations

import math

from sinsd import quat
from sinsd.aiding.checks import GnssCheckLimits
from sinsd.aiding.fusion import AidingSettings
from sinsd.aiding.gnss import GnssNoise
from sinsd.config import Config
from sinsd.runtime.init import InitialConditions
from sinsd.runtime.pipeline import Settings
from sinsd.sensors import SensorErrors

# The prior means an autopilot's IMU gets where the config gives none: an autopilot streams and
# logs its IMU already calibrated (offsets, scales, temperature), so the residual errors'
# prior means are zero; their SDs, noise and correlation times stay the configured ones.
CALIBRATED_IMU_MEANS = ("accel_scale_mean", "gyro_scale_mean", "accel_bias_mean",
                        "gyro_bias_mean")


def sensor_errors(cfg: Config) -> SensorErrors:
    """``[sensor]`` as the model's :class:`SensorErrors` (names match one to one). With the
    IMU from an autopilot over MAVLink (``imu.source = "mavlink"``) the
    ``CALIBRATED_IMU_MEANS`` the file does not set are zero, as in a replay of its log."""
    s = cfg.sensor
    names = [f for f in SensorErrors.__dataclass_fields__ if hasattr(s, f)]
    vals = {n: getattr(s, n) for n in names}
    if cfg.imu.source == "mavlink":
        for k in CALIBRATED_IMU_MEANS:
            if k not in s.model_fields_set:
                vals[k] = (0.0, 0.0, 0.0)
    return SensorErrors(**vals)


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
        paper_max_span_s=f.paper_max_span_s,
        obs_floor=(f.obs_floor_accel_mps2,) * 3 + (f.obs_floor_gyro_radps,) * 3,
        init_mode="config" if g.source == "config" else "gnss", config_ic=ic,
        min_accuracy_m=g.min_accuracy_m, max_velocity_accuracy_mps=g.max_velocity_accuracy_mps,
        stale_timeout_s=rt.stale_timeout_s, min_sample_fraction=rt.min_sample_fraction,
        reinit_inflation=rt.reinit_inflation, sample_rate_hz=cfg.sensor.noise_rate_hz,
        sample_kind=cfg.sensor.sample_kind, aiding=aiding_settings(cfg),
        max_valid_sigma_m=rt.max_valid_sigma_m, deadreckon_timeout_s=rt.deadreckon_timeout_s,
        outage_after_s=rt.gnss_outage_after_s, max_nis_ratio=rt.max_nis_ratio,
        nis_window_s=rt.nis_window_s,
        align_yaw_sd_rad=math.radians(g.align_yaw_sd_deg))


def aiding_settings(cfg: Config) -> AidingSettings | None:
    """``[gnss]``'s aiding keys, or None when aiding is off or nothing gives fixes
    (``gnss.source = "config"``)."""
    g = cfg.gnss
    if not g.aiding or g.source == "config":
        return None
    return AidingSettings(
        delay_s=g.delay_s, lever_arm_m=tuple(float(v) for v in g.lever_arm_m),
        noise=GnssNoise(position_floor_m=g.position_noise_floor_m,
                        velocity_floor_mps=g.velocity_noise_floor_mps),
        position_gate_sd=g.position_gate_sd, velocity_gate_sd=g.velocity_gate_sd,
        reset_after_s=g.reset_after_s,
        checks=GnssCheckLimits(min_satellites=g.min_satellites, max_h_acc_m=g.max_h_acc_m,
                               max_v_acc_m=g.max_v_acc_m, max_s_acc_mps=g.max_s_acc_mps,
                               check_pass_s=g.check_pass_s),
        zero_velocity=g.zero_velocity)
