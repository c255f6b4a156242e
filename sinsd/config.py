"""The daemon's configuration: pydantic models of the TOML file, loaded once.

Every table forbids unknown keys. A bad file raises :class:`ConfigError`, whose message names
each offending key by its dotted path (``filter.kind``) and, where the set is finite, the
allowed values (``expected one of: ekf, ukf, ckf, sckf, pf, mpf``) or the allowed keys.

Units follow the package conventions (SI inside); degrees, mg and °/s appear only where a key's
name says so (``lat_deg``, ``gyro_lsb_dps``). Relative paths are taken as given (relative to the
daemon's working directory); the systemd unit passes absolute ones.

``load_config(None)`` returns the embedded default, ``sinsd/data/sitl.toml`` (``config/sitl.toml``
links to it). Defaults come from their one home: the filter kinds and their options from
:mod:`sinsd.filters.registry`, the IMU error prior from :data:`sinsd.sensors.TABLE1`, the ADIS16354
scales from :mod:`drivers.adis16354`, the initial fix from :data:`sinsd.earth.DEFAULT_ORIGIN`.
"""

from __future__ import annotations

import math
import re
import tomllib
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from drivers.adis16354 import GYRO_RANGES_DPS, AdisScale
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.filters.registry import (
    OPTIONS,
    REGISTRY,
    FilterOptionError,
    FilterOptions,
    check_option,
)
from sinsd.models.paper_span import DEFAULT_MAX_SPAN_S
from sinsd.sensors import TABLE1

FilterKind = Literal[tuple(REGISTRY)]  # type: ignore[valid-type]
ModelName = Literal["paper", "nav"]
SampleKind = Literal["point", "mean"]
ImuSource = Literal["can", "mavlink", "replay", "sim"]
GnssSource = Literal["mavlink", "config", "sim", "log"]
OverrunPolicy = Literal["warn", "skip", "fallback"]
ZenohMode = Literal["peer", "client", "router"]

_M = TypeVar("_M", bound=BaseModel)

DEFAULT_CONFIG = "sitl.toml"  # inside the package's data folder

# A Zenoh key-expression chunk without wildcards or separators (vehicle id, prefix chunks).
_CHUNK = r"[A-Za-z0-9_.\-]+"
_PREFIX = rf"^{_CHUNK}(/{_CHUNK})*$"



def _all_positive(v: tuple[float, ...]) -> tuple[float, ...]:
    """``v`` if every element is finite and > 0, else the validation error."""
    if not all(x > 0 and math.isfinite(x) for x in v):
        raise ValueError("every element must be finite and > 0")
    return v

class ConfigError(ValueError):
    """A configuration that cannot be used. ``problems`` holds (dotted key, message) pairs."""

    def __init__(self, problems: list[tuple[str, str]], *, source: str = "config") -> None:
        self.problems = problems
        self.source = source
        lines = [f"{key}: {msg}" if key else msg for key, msg in problems]
        head = f"{source}: invalid configuration"
        super().__init__(head + ("\n  " if len(lines) > 1 else ": ") + "\n  ".join(lines))


def _triple(v: Any) -> Any:
    if isinstance(v, list | tuple) and len(v) != 3:
        raise ValueError("expected 3 elements")
    return v


def _broadcast3(v: Any) -> Any:
    """Accept a scalar for a per-axis triple (the paper's tables give one value per sensor)."""
    if isinstance(v, int | float) and not isinstance(v, bool):
        return [v, v, v]
    return _triple(v)


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_triple)]
Axis3 = Annotated[tuple[float, float, float], BeforeValidator(_broadcast3)]
PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --- [vehicle] ---------------------------------------------------------------------------

class VehicleConfig(_Section):
    """``id``: one Zenoh key chunk (letters, digits, ``_ . -``); the default prefix uses it."""

    id: Annotated[str, Field(pattern=f"^{_CHUNK}$")] = "uav1"


# --- [imu] -------------------------------------------------------------------------------

OptionValue = str | int | float | bool


class CanConfig(_Section):
    """A python-can bus. ``options`` is passed through to ``can.Bus(**options)`` unchanged
    (e.g. ``receive_own_messages``, ``fd``, ``tty_baudrate`` for slcan)."""

    interface: Annotated[str, Field(min_length=1)] = "socketcan"
    channel: Annotated[str, Field(min_length=1)] = "can0"
    bitrate: Annotated[int, Field(gt=0)] = 1_000_000  # bit/s
    options: dict[str, OptionValue] = Field(default_factory=dict)

    @field_validator("options")
    @classmethod
    def _no_shadowing(cls, v: dict[str, OptionValue]) -> dict[str, OptionValue]:
        clash = sorted(set(v) & {"interface", "channel", "bitrate"})
        if clash:
            raise ValueError(f"{', '.join(clash)} must be set in [imu.can], not in options")
        return v


class MavlinkLink(_Section):
    """A MAVLink connection (pymavlink URL). IMU, GNSS and attitude messages are read only
    from system ``source_system`` and, unless ``source_component`` is 0 (any), from that
    component; others are counted (``rejected.other_system``/``other_component``).
    ``signing_key_file``: 32-byte key, or a file of 64 hex characters; empty = no signing.
    With a key, unsigned packets are rejected unless ``allow_unsigned``, which accepts them
    and counts them (``unsigned``). See docs/mavlink.md."""

    url: Annotated[str, Field(min_length=1)] = "udpin:127.0.0.1:14550"
    source_system: Annotated[int, Field(ge=1, le=255)] = 1  # the vehicle's system id
    source_component: Annotated[int, Field(ge=0, le=255)] = 0  # 0 = any; 1 = autopilot
    signing_key_file: str = ""
    allow_unsigned: bool = False

    @model_validator(mode="after")
    def _unsigned_needs_key(self) -> MavlinkLink:
        if self.allow_unsigned and not self.signing_key_file:
            raise _KeyedError("allow_unsigned", "true needs a signing_key_file (without "
                              "signing every packet is accepted anyway)")
        return self


class ImuMavlinkConfig(MavlinkLink):
    """``message``: which IMU message to use (``auto`` takes the first seen of HIGHRES_IMU,
    SCALED_IMU*, RAW_IMU). ``raw_imu_units``: ``scaled`` = RAW_IMU carries mg and mrad/s
    (ArduPilot); ``lsb`` = raw counts, scaled by ``sensor.accel_lsb_mg``/``gyro_lsb_dps``.
    ``imu_id``: RAW_IMU/SCALED_IMU instance to accept (None = any)."""

    message: Literal["auto", "HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3",
                     "RAW_IMU"] = "auto"
    raw_imu_units: Literal["scaled", "lsb"] = "scaled"
    imu_id: Annotated[int, Field(ge=0, le=255)] | None = None


class GnssMavlinkConfig(MavlinkLink):
    """``message``: which message gives the fixes — ``auto`` (GPS_RAW_INT and GPS_INPUT),
    or exactly one of GPS_RAW_INT, GPS2_RAW (a second receiver), GPS_INPUT, or
    GLOBAL_POSITION_INT (the autopilot's fused solution, no accuracies: used only when
    named here). See docs/mavlink.md."""

    message: Literal["auto", "GPS_RAW_INT", "GPS2_RAW", "GPS_INPUT",
                     "GLOBAL_POSITION_INT"] = "auto"


class ReplayConfig(_Section):
    """A recorded log to replay; ``speed`` is a factor of real time, or ``"max"``.
    ``gnss_path``: a .tlog of a separate GNSS link, merged by recorded time (empty: none).
    ``imu_instance``: the IMU of a PX4 ULog (``sensor_combined`` multi_id) or ArduPilot
    DataFlash log (``IMU`` instance) to read (None = the lowest, the autopilot's primary)."""

    path: str = ""
    speed: Annotated[float, Field(gt=0)] | Literal["max"] = 1.0
    gnss_path: str = ""
    imu_instance: Annotated[int, Field(ge=0, le=255)] | None = None


class ImuSimConfig(_Section):
    """The simulated IMU. With ``via = "can"`` the simulated bridge writes its frames
    (docs/bridge.md) on the bus of ``[imu.can]`` (which must then be python-can's in-process
    ``virtual``) and the daemon reads them through the CAN driver; ``direct`` hands the same
    frames straight to the bridge decoder, without a bus.
    ``realtime``: pace samples on the wall clock (False = as fast as the daemon consumes)."""

    scenario: Literal["static", "accel", "circle", "copter", "car"] = "circle"
    seed: Annotated[int, Field(ge=0)] = 0
    sample_rate_hz: PosFloat = 819.2
    via: Literal["can", "direct"] = "can"
    realtime: bool = True


class ImuConfig(_Section):
    source: ImuSource = "can"
    can: CanConfig = Field(default_factory=CanConfig)
    mavlink: ImuMavlinkConfig = Field(default_factory=ImuMavlinkConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    sim: ImuSimConfig = Field(default_factory=ImuSimConfig)

    @model_validator(mode="after")
    def _check_source(self) -> ImuConfig:
        if self.source == "replay" and not self.replay.path:
            raise _KeyedError("replay.path", "required when imu.source = \"replay\"")
        if self.source == "sim" and self.sim.via == "can" and self.can.interface != "virtual":
            raise _KeyedError("can.interface", "must be \"virtual\" when imu.source = \"sim\" "
                              f"and imu.sim.via = \"can\" (got {self.can.interface!r})")
        return self


# --- [gnss] ------------------------------------------------------------------------------

class GnssFixConfig(_Section):
    """Initial conditions given in the config (or by the simulator's start). Sigmas are the
    1-σ initial uncertainties handed to the filter."""

    lat_deg: Annotated[float, Field(ge=-90, le=90)] = DEFAULT_ORIGIN.lat_deg
    lon_deg: Annotated[float, Field(ge=-180, le=180)] = DEFAULT_ORIGIN.lon_deg
    alt_m: float = DEFAULT_ORIGIN.alt_m  # ellipsoidal height
    velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    euler_deg: Vec3 = (0.0, 0.0, 0.0)  # [roll, pitch, yaw], ZYX, body FRD -> NED
    position_sigma_m: Axis3 = (3.0, 3.0, 5.0)
    velocity_sigma_mps: Axis3 = (0.1, 0.1, 0.1)
    attitude_sigma_deg: Axis3 = (1.0, 1.0, 1.0)

    @field_validator("position_sigma_m", "velocity_sigma_mps", "attitude_sigma_deg")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _all_positive(v)


class GnssSimConfig(_Section):
    """The simulated receiver (``gnss.source = "sim"``, with ``imu.source = "sim"``): fixes
    at ``rate_hz`` with 1-σ noise, arriving ``gnss.delay_s`` after their measurement;
    ``outages`` and ``glitches`` are lists of [start_s, end_s] and [start_s, end_s, dN_m,
    dE_m, dD_m] in simulation seconds (docs/aiding.md)."""

    rate_hz: PosFloat = 5.0
    h_sigma_m: PosFloat = 1.5
    v_sigma_m: PosFloat = 1.5
    vel_sigma_mps: PosFloat = 0.1
    outages: list[tuple[NonNegFloat, NonNegFloat]] = Field(default_factory=list)
    glitches: list[tuple[NonNegFloat, NonNegFloat, float, float, float]] = Field(
        default_factory=list)

    @model_validator(mode="after")
    def _ordered(self) -> GnssSimConfig:
        for key, spans in (("outages", self.outages), ("glitches", self.glitches)):
            for i, span in enumerate(spans):
                if not span[1] > span[0]:
                    raise _KeyedError(key, f"entry {i}: the end ({span[1]}) must be after the "
                                      f"start ({span[0]})")
        return self


class GnssConfig(_Section):
    """``source``: where the initial fix comes from — ``mavlink`` (a live link, or a replayed
    .tlog's own messages), ``config`` (``[gnss.config]``), ``sim`` (the simulator), ``log``
    (the fixes of the replayed log itself; ``imu.source = "replay"`` only).
    ``min_accuracy_m``: a fix initialises only if 3-D (fix_type >= 3) and its horizontal
    accuracy (h_acc) is at most this; ``max_velocity_accuracy_mps`` likewise.

    Aiding (either ``filter.model``; docs/aiding.md): with ``aiding`` on and a source of
    fixes, every fix is fused at its measurement time (receive time − ``delay_s``) with the
    antenna at ``lever_arm_m`` (body frame, m), its noise the reported accuracies floored at
    ``position_noise_floor_m``/``velocity_noise_floor_mps``; a receiver is used once its
    fixes have passed the quality checks (``min_satellites``, ``max_h_acc_m``,
    ``max_v_acc_m``, ``max_s_acc_mps``, 3-D) for ``check_pass_s``; each measurement is gated
    at ``position_gate_sd``/``velocity_gate_sd`` standard deviations and, after
    ``reset_after_s`` of continuous rejections, reset to the fix. ``zero_velocity``: zero
    velocity and zero rate updates while the IMU says the vehicle is at rest.
    ``align_yaw_sd_deg``: an initial heading SD above this (no heading source) starts in
    ALIGNING, a Gaussian sum over yaw that GNSS decides while the vehicle moves."""

    source: GnssSource = "config"
    config: GnssFixConfig = Field(default_factory=GnssFixConfig)
    mavlink: GnssMavlinkConfig = Field(default_factory=GnssMavlinkConfig)
    sim: GnssSimConfig = Field(default_factory=GnssSimConfig)
    min_accuracy_m: PosFloat = 5.0
    max_velocity_accuracy_mps: PosFloat = 0.5
    aiding: bool = True
    delay_s: NonNegFloat = 0.11
    lever_arm_m: Vec3 = (0.0, 0.0, 0.0)
    position_noise_floor_m: PosFloat = 0.5
    velocity_noise_floor_mps: PosFloat = 0.3
    position_gate_sd: PosFloat = 5.0
    velocity_gate_sd: PosFloat = 5.0
    reset_after_s: PosFloat = 7.0
    check_pass_s: NonNegFloat = 10.0
    min_satellites: Annotated[int, Field(ge=0)] = 6
    max_h_acc_m: PosFloat = 3.0
    max_v_acc_m: PosFloat = 5.0
    max_s_acc_mps: PosFloat = 0.5
    zero_velocity: bool = True
    align_yaw_sd_deg: PosFloat = 20.0


# --- [sensor] ----------------------------------------------------------------------------

class MountingConfig(_Section):
    """Rotation body <- sensor: exactly one of ``euler_deg`` ([roll, pitch, yaw], ZYX) or
    ``matrix`` (3×3, rows, orthonormal with det +1). Neither = identity."""

    euler_deg: Vec3 | None = None
    matrix: Annotated[tuple[Vec3, Vec3, Vec3], BeforeValidator(_triple)] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> MountingConfig:
        if self.euler_deg is not None and self.matrix is not None:
            raise ValueError("give either euler_deg or matrix, not both")
        if self.matrix is not None:
            m = np.asarray(self.matrix)
            if not (np.allclose(m @ m.T, np.eye(3), atol=1e-6)
                    and abs(np.linalg.det(m) - 1) < 1e-6):
                raise _KeyedError("matrix", "must be a rotation (orthonormal, det = +1)")
        return self

    def rotation(self) -> np.ndarray:
        """The 3×3 matrix C_bs with v_b = C_bs v_s."""
        if self.matrix is not None:
            return np.asarray(self.matrix, dtype=float)
        if self.euler_deg is None:
            return np.eye(3)
        from sinsd import quat

        return quat.dcm(quat.from_euler(*np.radians(self.euler_deg)))


_ADIS = AdisScale()


class SensorConfig(_Section):
    """The IMU's error model and scaling. Defaults: the paper's Table 1
    (:data:`sinsd.sensors.TABLE1`) and the ADIS16354 scales at ±300 °/s
    (:class:`drivers.adis16354.AdisScale`). Means and SDs take a scalar (all axes) or a triple.

    Noise SDs are of one reading (accel m/s², gyro rad/s); biases in m/s² and rad/s; scale
    factors dimensionless; ``tau_*_s`` are Gauss–Markov correlation times (s). Names match
    :class:`sinsd.sensors.SensorErrors` so the mapping is one to one.

    For ``filter.model = "nav"``: ``noise_rate_hz`` is the sample rate at which the noise SDs
    above hold (Table 1: the ADIS16354 at 819.2 SPS; the model turns them into densities
    σ²/f, so any actual rate gets its own covariance); ``sample_kind`` is ``"point"`` for
    instantaneous samples (the ADIS16354) or ``"mean"`` for samples that average the
    interval they end (e.g. PX4's ``sensor_combined``).
    """

    accel_noise_sd: Axis3 = (TABLE1.accel_noise_sd,) * 3
    gyro_noise_sd: Axis3 = (TABLE1.gyro_noise_sd,) * 3
    accel_scale_mean: Axis3 = (TABLE1.accel_scale_mean,) * 3
    gyro_scale_mean: Axis3 = (TABLE1.gyro_scale_mean,) * 3
    accel_bias_mean: Axis3 = (TABLE1.accel_bias_mean,) * 3
    gyro_bias_mean: Axis3 = (TABLE1.gyro_bias_mean,) * 3
    accel_scale_sd: Axis3 = (TABLE1.accel_scale_sd,) * 3
    gyro_scale_sd: Axis3 = (TABLE1.gyro_scale_sd,) * 3
    accel_bias_sd: Axis3 = (TABLE1.accel_bias_sd,) * 3
    gyro_bias_sd: Axis3 = (TABLE1.gyro_bias_sd,) * 3
    tau_scale_s: PosFloat = TABLE1.tau_scale_s
    tau_bias_s: PosFloat = TABLE1.tau_bias_s
    gyro_lsb_dps: PosFloat = GYRO_RANGES_DPS[300]  # °/s per LSB (±300 °/s range)
    accel_lsb_mg: PosFloat = _ADIS.accel_lsb_mg  # mg per LSB
    temp_lsb_degc: PosFloat = _ADIS.temp_lsb_c  # °C per LSB, 0 LSB = 25 °C
    supply_lsb_mv: PosFloat = _ADIS.supply_lsb_v * 1e3  # mV per LSB
    noise_rate_hz: PosFloat = 819.2
    sample_kind: SampleKind = "point"
    mounting: MountingConfig = Field(default_factory=MountingConfig)

    @field_validator("accel_noise_sd", "gyro_noise_sd", "accel_scale_sd", "gyro_scale_sd",
                     "accel_bias_sd", "gyro_bias_sd")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _all_positive(v)


# --- [filter] ----------------------------------------------------------------------------

class FilterConfig(_Section):
    """``model``: the navigation model (``docs/daemon.md``): ``"nav"`` (the IMU as the
    input, pre-integrated at the sensor's rate; ``docs/nav-model.md``) or ``"paper"`` (the
    epoch's mean reading as the observation; ``docs/model.md``); every filter runs either.
    ``rate_hz``: epochs per second of sensor time.
    ``budget_ms``: compute deadline of one step. ``on_overrun``: what an overrun does
    (``docs/daemon.md``). ``q_accel`` (m/s²)²/s and ``q_gyro`` (rad/s)²/s: PSDs of the paper
    model's specific-force and rate random walks. ``paper_max_span_s`` (s): with GNSS aiding,
    the paper model (its span-mean form) predicts and updates over spans of at most this
    long, cut at sample times (``docs/model.md``).
    ``obs_floor_accel_mps2``/``obs_floor_gyro_radps``: lower bound on the SD of an epoch's
    mean observation (per-sample SD / √count is floored at this). ``seed``: the filter's
    random generator (particle filters), so runs and replays are reproducible.

    ``particles``, ``resampling``, ``roughening``, ``attitude_jitter``, ``regularization``,
    ``resample_threshold``: the filter options of
    :mod:`sinsd.filters.registry` (allowed values and defaults there); unset = the kind's
    default. Each filter (``kind``, and ``fallback`` when it runs) takes the options it has
    and ignores the others."""

    model: ModelName = "nav"
    kind: FilterKind = "sckf"
    rate_hz: PosFloat = 1.0
    budget_ms: PosFloat = 200.0
    on_overrun: OverrunPolicy = "warn"
    fallback: FilterKind = "ekf"
    particles: int | None = None
    resampling: str | None = None
    roughening: float | None = None
    attitude_jitter: float | None = None
    regularization: float | None = None
    resample_threshold: float | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    q_accel: NonNegFloat = 1e-4
    q_gyro: NonNegFloat = 1e-6
    paper_max_span_s: PosFloat = DEFAULT_MAX_SPAN_S
    obs_floor_accel_mps2: NonNegFloat = 5e-5
    obs_floor_gyro_radps: NonNegFloat = 5e-5

    @field_validator(*OPTIONS, mode="before")
    @classmethod
    def _filter_option(cls, v: Any, info: ValidationInfo) -> Any:
        try:
            check_option(info.field_name, v)
        except FilterOptionError as exc:
            raise ValueError(exc.detail) from None  # the key and the value are added
        return v

    def filter_options(self) -> FilterOptions:
        """The registry's options as set here (None = the kind's default)."""
        return FilterOptions(particles=self.particles, resampling=self.resampling,
                             roughening=self.roughening, attitude_jitter=self.attitude_jitter,
                             regularization=self.regularization,
                             resample_threshold=self.resample_threshold)

    @model_validator(mode="after")
    def _fallback_differs(self) -> FilterConfig:
        if self.on_overrun == "fallback" and self.fallback == self.kind:
            raise _KeyedError("fallback", f"must differ from filter.kind ({self.kind!r}) when "
                              "on_overrun = \"fallback\"")
        from sinsd.runtime.pipeline import model_filter_problem

        problem = model_filter_problem(self.model, self.kind, self.fallback, self.on_overrun)
        if problem is not None:
            raise _KeyedError("model", problem)
        return self


# --- [zenoh] -----------------------------------------------------------------------------

_ENDPOINT = r"^[a-z][a-z0-9]*/\S+$"
Endpoint = Annotated[str, Field(pattern=_ENDPOINT)]  # e.g. tcp/127.0.0.1:7447


class ZenohConfig(_Section):
    """The Zenoh session. Without ``config_file`` scouting (multicast and gossip) is off and
    only the endpoints below are used. With a json5 ``config_file`` (TLS, auth, ACL) the file is
    the base and only the keys written in the TOML override it. ``prefix`` defaults to
    ``sinsd/<vehicle.id>``. ``queue_size``: publish queue length (payloads) before the oldest
    is dropped."""

    mode: ZenohMode = "peer"
    listen: list[Endpoint] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[Endpoint] = Field(default_factory=list)
    prefix: Annotated[str, Field(pattern=_PREFIX)] | None = None
    config_file: str = ""
    queue_size: Annotated[int, Field(ge=1)] = 64

    @model_validator(mode="after")
    def _client_needs_router(self) -> ZenohConfig:
        if self.mode == "client" and not self.connect and not self.config_file:
            raise _KeyedError("connect", "a client needs at least one endpoint to connect to "
                              "(scouting is off)")
        return self


# --- [record], [runtime] -----------------------------------------------------------------

class RecordConfig(_Section):
    """Record raw input for replay: ``path`` is a directory that receives one log per run;
    empty = off."""

    path: str = ""


class RuntimeConfig(_Section):
    """``stale_timeout_s``: no samples for this long -> STALE. ``min_sample_fraction``: an
    epoch with fewer valid samples than this fraction of the nominal count is DEGRADED.
    ``reinit_inflation``: covariance factor when re-initialising after a NaN/broken covariance.
    ``status_line``: print one line per epoch on stdout. ``max_valid_sigma_m``: a pose
    whose horizontal 1-σ exceeds this is published ``valid = false``; so is one that has gone
    ``deadreckon_timeout_s`` without a fused GNSS fix (counted from its start when it never
    had one). ``gnss_outage_after_s``: with aiding on, an epoch that long after the last
    fused fix is DEGRADED with the reason ``gnss_outage``. ``max_nis_ratio``: with aiding
    on, an epoch whose GNSS innovations over the last ``nis_window_s`` are this many times
    larger (in the median, normalised squared size) than the filter's own covariance
    predicts is DEGRADED with the reason ``overconfident`` (``docs/daemon.md``)."""

    stale_timeout_s: PosFloat = 2.0
    min_sample_fraction: Annotated[float, Field(ge=0, le=1)] = 0.9
    reinit_inflation: Annotated[float, Field(ge=1)] = 10.0
    status_line: bool = True
    max_valid_sigma_m: PosFloat = 10.0
    deadreckon_timeout_s: PosFloat = 10.0
    gnss_outage_after_s: PosFloat = 1.0
    max_nis_ratio: PosFloat = 4.0
    nis_window_s: PosFloat = 30.0


# --- the whole file ----------------------------------------------------------------------

class Config(_Section):
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    imu: ImuConfig = Field(default_factory=ImuConfig)
    gnss: GnssConfig = Field(default_factory=GnssConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    filter: FilterConfig = Field(default_factory=FilterConfig)
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)

    @property
    def prefix(self) -> str:
        """The Zenoh key prefix: ``zenoh.prefix`` or ``sinsd/<vehicle.id>``."""
        return self.zenoh.prefix or f"sinsd/{self.vehicle.id}"


class _KeyedError(ValueError):
    """Raised inside a model validator to blame a key relative to that model."""

    def __init__(self, key: str, msg: str) -> None:
        self.key = key
        super().__init__(f"@{key}@ {msg}")


# --- loading -----------------------------------------------------------------------------

def parse_config(data: Mapping[str, Any], *, source: str = "config") -> Config:
    """Validate a parsed TOML document. Raises :class:`ConfigError`."""
    return parse_section(Config, data, source=source)


def parse_section(model: type[_M], data: Mapping[str, Any], *, path: str = "",
                  source: str = "config") -> _M:
    """Validate one table (e.g. ``ZenohConfig`` built from command-line flags) with the same
    errors as a file; ``path`` is its dotted key (``"zenoh"``) used in the messages."""
    try:
        return model.model_validate(dict(data))
    except ValidationError as exc:
        # One entry per key: the branches of a union (``speed = 1.0 | "max"``) fail together.
        prefix = path.split(".") if path else []
        merged: dict[str, list[str]] = {}
        for err in exc.errors():
            key, msg = _describe(err, model, prefix)
            merged.setdefault(key, []).append(msg)
        raise ConfigError([(k, _merge(v)) for k, v in merged.items()], source=source) from None


def _merge(msgs: list[str]) -> str:
    """One message for the failed branches of a union, the input shown once."""
    if len(msgs) == 1:
        return msgs[0]
    got = re.search(r" \(got .*\)$", msgs[0])
    tail = got.group(0) if got and all(m.endswith(got.group(0)) for m in msgs) else ""
    parts = [m.removesuffix(tail) if tail else m for m in msgs]
    return " or ".join(dict.fromkeys(parts)) + tail


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a TOML file; ``None`` = the embedded default (``sitl.toml``)."""
    if path is None:
        source = f"<embedded {DEFAULT_CONFIG}>"
        text = resources.files("sinsd").joinpath("data", DEFAULT_CONFIG).read_text("utf-8")
    else:
        source = str(path)
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ConfigError([("", f"cannot read: {exc.strerror or exc}")],
                              source=source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([("", f"TOML syntax: {exc}")], source=source) from None
    return parse_config(data, source=source)


# Parts of a pydantic error location that name a union branch or a validator, not a key.
_TAG = re.compile(r"^(constrained-|function-|literal\[|tagged-union|json-or-python|tuple\[|"
                  r"list\[|dict\[|(int|float|str|bool|none|nullable)$)")


def _pattern_hints() -> dict[str, str]:
    return {
        f"^{_CHUNK}$": "expected letters, digits, '_', '.' or '-' (one Zenoh key chunk)",
        _PREFIX: "expected key chunks separated by '/', no wildcards, e.g. sinsd/uav1",
        _ENDPOINT: "expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447",
    }


def _join_loc(loc: list[Any]) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _describe(err: Any, root: type[BaseModel], prefix: list[str]) -> tuple[str, str]:
    """Turn one pydantic error into (dotted key, message naming the allowed values/keys)."""
    local = [p for p in err["loc"] if not (isinstance(p, str) and _TAG.match(p))]
    raw = [*prefix, *local]
    loc = [str(p) for p in local]
    msg = err["msg"]
    kind = err["type"]
    if kind == "value_error" and isinstance(err.get("ctx", {}).get("error"), _KeyedError):
        keyed = err["ctx"]["error"]
        return _join_loc([*raw, keyed.key]), msg.split("@ ", 1)[1]
    path = _join_loc(raw)
    if kind == "extra_forbidden":
        parent = _model_at(root, loc[:-1])
        allowed = ", ".join(parent.model_fields) if parent else "?"
        return path, f"unknown key; allowed keys: {allowed}"
    if kind == "literal_error":
        choices = _literal_choices(root, loc)
        if choices:
            msg = "expected one of: " + ", ".join(str(c) for c in choices)
    if kind == "value_error":
        msg = msg.removeprefix("Value error, ")
    if kind == "string_pattern_mismatch":
        msg = _pattern_hints().get(err.get("ctx", {}).get("pattern", ""), msg)
    shown = err.get("input")
    if kind != "missing" and not isinstance(shown, dict):
        msg = f"{msg} (got {shown!r})"
    return path, msg


def _model_at(root: type[BaseModel], loc: list[str]) -> type[BaseModel] | None:
    """The model class holding the table at ``loc`` (None past a free table or a list)."""
    model: type[BaseModel] | None = root
    for part in loc:
        if model is None or part not in model.model_fields:
            return None
        model = _submodel(model.model_fields[part].annotation)
    return model


def _submodel(tp: Any) -> type[BaseModel] | None:
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return tp
    for arg in typing.get_args(tp):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def _literal_choices(root: type[BaseModel], loc: list[str]) -> list[Any]:
    parent = _model_at(root, loc[:-1])
    if not loc or parent is None or loc[-1] not in parent.model_fields:
        return []
    return list(_literals(parent.model_fields[loc[-1]].annotation))


def _literals(tp: Any) -> list[Any]:
    if typing.get_origin(tp) is Literal:
        return list(typing.get_args(tp))
    out: list[Any] = []
    for arg in typing.get_args(tp):
        out += _literals(arg)
    return out
