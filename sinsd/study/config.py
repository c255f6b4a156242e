"""Configuration of the Monte Carlo study, read from the packaged ``sinsd/data/study/paper.toml``.

Every number the study uses lives in :class:`StudyConfig`; the TOML file says for each value
whether the paper gives it ("paper") or we chose it ("ours"). The built-in defaults equal the
shipped file (a test checks it), so the study runs the same with or without ``--config``.
The study's method: docs/study.md.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sinsd.earth import DEFAULT_ORIGIN
from sinsd.filters.registry import REGISTRY
from sinsd.models.nav import NavParams
from sinsd.models.paper import ModelParams
from sinsd.models.preintegration import SAMPLE_KINDS
from sinsd.sensors import TABLE1, TABLE2, SensorErrors
from sinsd.sim.scenario import InitialSigmas

if TYPE_CHECKING:
    from sinsd.aiding.fusion import AidingSettings
    from sinsd.sim.gnss import GnssSimSettings

# The paper's Table 3 (experiment, 50 runs, position error SD at 60 s, m). Its "MPF" is the
# particle filter of its Fig. 1.
PAPER_TABLE3_M: dict[str, float] = {"ekf": 33.9, "ukf": 32.1, "ckf": 28.0, "sckf": 32.5,
                                    "mpf": 28.5}

# The shipped study configuration (package data, so an installed wheel finds it too).
DEFAULT_CONFIG_PATH = Path(str(resources.files("sinsd") / "data" / "study" / "paper.toml"))

# The study's models: "paper" (the paper's 1-Hz data model, the reproduction) and "nav" (the
# IMU as the input at the sensor's rate, sinsd.models.nav).
MODELS = ("paper", "nav")
# The rate at which the sensor tables' per-sample noise SDs hold (ADIS16354, 819.2 SPS).
TABLE_RATE_HZ = 819.2

# The GNSS-aided cases on the nav model (sinsd.study.aided).
GNSS_CASES = ("aided", "outage", "align")


@dataclass(frozen=True)
class GnssCaseConfig:
    """The GNSS cases' settings (TOML ``[gnss]``; all "ours": the paper has no aiding)."""

    cases: tuple[str, ...] = ()
    trajectories: tuple[str, ...] = ("circle", "copter", "car")
    rate_hz: float = 5.0  # fix rate, Hz
    pos_sd_m: float = 1.5  # per axis, m
    vel_sd_mps: float = 0.1  # per axis, m/s
    delay_s: float = 0.0  # receive delay, s (the fusion subtracts it)
    aided_s: float = 300.0  # duration of the aided case, s
    outage_start_s: float = 120.0  # the outage case: aided this long, then no fixes
    outage_s: float = 60.0
    outage_probe_s: tuple[float, ...] = (10.0, 30.0, 60.0)  # s into the outage
    align_s: float = 60.0  # duration of the align case, s
    align_tol_deg: float = 5.0
    runs: int | None = None  # None: the study's runs
    models: tuple[str, ...] = ("nav", "paper")  # the models whose rows the cases run
    paper_q_accel: float = 1.0  # the paper model's specific-force random walk, (m/s²)²/s
    paper_q_gyro: float = 0.1  # its angular-rate random walk, (rad/s)²/s
    paper_max_span_s: float = 0.1  # the longest span of one paper-model predict and update, s

    def __post_init__(self) -> None:
        bad = [c for c in self.cases if c not in GNSS_CASES]
        if bad:
            raise ValueError(f"gnss.cases: unknown {bad!r}; allowed values: "
                             f"{', '.join(GNSS_CASES)}")
        bad = [m for m in self.models if m not in MODELS]
        if bad or not self.models:
            raise ValueError(f"gnss.models: unknown or empty {list(self.models)!r}; allowed "
                             f"values: {', '.join(MODELS)}")
        if not (self.paper_q_accel >= 0 and self.paper_q_gyro >= 0):
            raise ValueError("gnss.paper_q_accel and gnss.paper_q_gyro must be >= 0, got "
                             f"{self.paper_q_accel}, {self.paper_q_gyro}")
        if not self.rate_hz > 0:
            raise ValueError(f"gnss.rate_hz must be > 0, got {self.rate_hz}")
        if not (math.isfinite(self.paper_max_span_s) and self.paper_max_span_s > 0):
            raise ValueError("gnss.paper_max_span_s must be a number of seconds > 0, got "
                             f"{self.paper_max_span_s}")
        if not (self.pos_sd_m > 0 and self.vel_sd_mps > 0):
            raise ValueError("gnss.pos_sd_m and gnss.vel_sd_mps must be > 0")
        if any(not 0 < p <= self.outage_s for p in self.outage_probe_s):
            raise ValueError(f"gnss.outage_probe_s must lie in (0, outage_s = {self.outage_s}]"
                             f", got {list(self.outage_probe_s)}")

    def duration(self, case: str) -> float:
        return {"aided": self.aided_s, "outage": self.outage_start_s + self.outage_s,
                "align": self.align_s}[case]

    def outages(self, case: str) -> tuple[tuple[float, float], ...]:
        if case != "outage":
            return ()
        return ((self.outage_start_s, self.outage_start_s + self.outage_s + 1.0),)

    def sim_settings(self, case: str) -> GnssSimSettings:
        from sinsd.sim.gnss import GnssSimSettings as Sim

        return Sim(rate_hz=self.rate_hz, h_sigma_m=self.pos_sd_m,
                               v_sigma_m=self.pos_sd_m, vel_sigma_mps=self.vel_sd_mps,
                               delay_s=self.delay_s, outages=self.outages(case))

    def aiding(self) -> AidingSettings:
        """The fusion's settings: the receiver's σ as reported (no floors), trusted from the
        first fix, no rest detection (the cases never stop)."""
        from sinsd.aiding.checks import GnssCheckLimits
        from sinsd.aiding.fusion import AidingSettings as Aiding
        from sinsd.aiding.gnss import GnssNoise

        return Aiding(delay_s=self.delay_s,
                              noise=GnssNoise(position_floor_m=0.0, velocity_floor_mps=0.0),
                              checks=GnssCheckLimits(check_pass_s=0.0), zero_velocity=False)

    def R(self) -> np.ndarray:
        """The fixes' 6 × 6 noise covariance (position, velocity)."""
        return np.diag([self.pos_sd_m**2] * 3 + [self.vel_sd_mps**2] * 3)


_SENSOR_KEYS = ("accel_noise_sd", "gyro_noise_sd", "accel_scale_mean", "gyro_scale_mean",
                "accel_bias_mean", "gyro_bias_mean", "accel_scale_sd", "gyro_scale_sd",
                "accel_bias_sd", "gyro_bias_sd")


@dataclass(frozen=True)
class StudyConfig:
    """Everything the study needs; units in the names (SI inside)."""

    scenarios: tuple[str, ...] = ("accel", "circle")
    # Filters of the default study: every registered kind (sinsd.filters.REGISTRY).
    filters: tuple[str, ...] = tuple(REGISTRY)
    # Particle counts per particle filter; an empty tuple means "the filter's default N".
    particles: dict[str, tuple[int, ...]] = field(
        default_factory=lambda: {"pf": (100,), "mpf": (100,)})
    # Models the filters run on; rows of "nav" are labelled "<filter>/nav".
    models: tuple[str, ...] = ("paper",)
    runs: int = 100
    duration_s: float = 60.0
    rate_hz: float = 1.0
    seed: int = 20110624
    sensor: str = "table1"
    tables: dict[str, SensorErrors] = field(
        default_factory=lambda: {"table1": TABLE1, "table2": TABLE2})
    tau_scale_s: float = 3 * 3600.0
    tau_bias_s: float = 3 * 3600.0
    lat_deg: float = DEFAULT_ORIGIN.lat_deg
    lon_deg: float = DEFAULT_ORIGIN.lon_deg
    h_m: float = DEFAULT_ORIGIN.alt_m
    ic: InitialSigmas = field(default_factory=InitialSigmas)
    # Model tuning defaults are the model's own (one source of truth).
    q_accel: float = ModelParams.q_accel
    q_gyro: float = ModelParams.q_gyro
    q_norm_sd: float = ModelParams.q_norm_sd
    earth_rate_in_obs: bool = ModelParams.earth_rate_in_obs
    max_substep_angle_rad: float = ModelParams.max_substep_angle_rad
    # A run "diverges" when, at any epoch, its NEES or its 3-D position error passes these.
    divergence_nees: float = 1e6
    divergence_pos_m: float = 1e7
    ci_level: float = 0.95
    bootstrap_samples: int = 2000
    # Relative SVD tolerance of the observability rank (σ_i > tol·σ_max); None = numpy's
    # matrix_rank default, σ_max·max(rows, cols)·eps.
    obs_rank_rtol: float | None = None
    paper_table3_m: dict[str, float] = field(default_factory=lambda: dict(PAPER_TABLE3_M))
    # The nav model's runs: IMU sample rate, Hz, and sample kind ("mean": each sample the
    # average over its interval; "point": instantaneous); re-linearisation threshold, SDs.
    nav_rate_hz: float = 100.0
    nav_sample_kind: str = "mean"
    nav_relinearize_sd: float = NavParams.relinearize_sd
    # The GNSS-aided cases (none by default: the paper has no aiding), TOML [gnss].
    gnss: GnssCaseConfig = field(default_factory=GnssCaseConfig)

    def __post_init__(self) -> None:
        bad = [m for m in self.models if m not in MODELS]
        if bad or not self.models:
            raise ValueError(f"study.models: unknown or empty {list(self.models)!r}; allowed "
                             f"values: {', '.join(MODELS)}")
        if self.nav_sample_kind not in SAMPLE_KINDS:
            raise ValueError(f"nav.sample_kind: {self.nav_sample_kind!r}; allowed values: "
                             f"{', '.join(SAMPLE_KINDS)}")
        if not (math.isfinite(self.nav_rate_hz) and self.nav_rate_hz > 0):
            raise ValueError(f"nav.sample_rate_hz must be > 0, got {self.nav_rate_hz}")

    def sensor_errors(self) -> SensorErrors:
        try:
            table = self.tables[self.sensor]
        except KeyError:
            raise ValueError(f"unknown sensor table {self.sensor!r}; expected one of: "
                             f"{', '.join(self.tables)}") from None
        return dataclasses.replace(table, tau_scale_s=self.tau_scale_s,
                                   tau_bias_s=self.tau_bias_s)

    def model_params(self) -> ModelParams:
        return ModelParams(lat0_rad=math.radians(self.lat_deg), h0_m=self.h_m,
                           sensor=self.sensor_errors(), q_accel=self.q_accel,
                           q_gyro=self.q_gyro, q_norm_sd=self.q_norm_sd,
                           earth_rate_in_obs=self.earth_rate_in_obs,
                           max_substep_angle_rad=self.max_substep_angle_rad)

    def nav_params(self) -> NavParams:
        """The nav model of the study: the table's SDs hold at 819.2 SPS (the model turns
        them into densities), samples of kind ``nav_sample_kind``."""
        return NavParams(lat0_rad=math.radians(self.lat_deg), h0_m=self.h_m,
                         sensor=self.sensor_errors(), sample_rate_hz=TABLE_RATE_HZ,
                         sample_kind=self.nav_sample_kind,
                         relinearize_sd=self.nav_relinearize_sd)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (sensor tables and ICs as plain mappings)."""
        d = dataclasses.asdict(self)
        d["scenarios"] = list(self.scenarios)
        d["filters"] = list(self.filters)
        d["models"] = list(self.models)
        d["particles"] = {k: list(v) for k, v in self.particles.items()}
        d["ic"]["pos_sd_m"] = list(self.ic.pos_sd_m)
        for k in ("cases", "trajectories", "outage_probe_s", "models"):
            d["gnss"][k] = list(d["gnss"][k])
        return d


def _section(doc: dict, name: str) -> dict:
    sec = doc.get(name, {})
    if not isinstance(sec, dict):
        raise ValueError(f"[{name}] must be a table")
    return sec


def _take(sec: dict, key: str, where: str, conv: Any, default: Any) -> Any:
    if key not in sec:
        return default
    try:
        return conv(sec.pop(key))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}.{key}: {e}") from None


def load_config(path: str | Path | None = None) -> StudyConfig:
    """Read a study TOML file; unknown keys are errors that name the key."""
    if path is None:
        if not DEFAULT_CONFIG_PATH.exists():
            return StudyConfig()
        path = DEFAULT_CONFIG_PATH
    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    d = StudyConfig()
    study = _section(doc, "study")
    kw: dict[str, Any] = {}
    strs = lambda v: tuple(str(s) for s in v)  # noqa: E731
    kw["scenarios"] = _take(study, "scenarios", "study", strs, d.scenarios)
    kw["filters"] = _take(study, "filters", "study", strs, d.filters)
    kw["models"] = _take(study, "models", "study", strs, d.models)
    kw["runs"] = _take(study, "runs", "study", int, d.runs)
    kw["duration_s"] = _take(study, "duration_s", "study", float, d.duration_s)
    kw["rate_hz"] = _take(study, "rate_hz", "study", float, d.rate_hz)
    kw["seed"] = _take(study, "seed", "study", int, d.seed)
    parts = _section(study, "particles")
    kw["particles"] = {str(k): tuple(int(n) for n in v) for k, v in parts.items()} \
        if "particles" in study else d.particles
    study.pop("particles", None)

    origin = _section(doc, "origin")
    kw["lat_deg"] = _take(origin, "lat_deg", "origin", float, d.lat_deg)
    kw["lon_deg"] = _take(origin, "lon_deg", "origin", float, d.lon_deg)
    kw["h_m"] = _take(origin, "h_m", "origin", float, d.h_m)

    sensor = _section(doc, "sensor")
    kw["sensor"] = _take(sensor, "use", "sensor", str, d.sensor)
    kw["tau_scale_s"] = _take(sensor, "tau_scale_s", "sensor", float, d.tau_scale_s)
    kw["tau_bias_s"] = _take(sensor, "tau_bias_s", "sensor", float, d.tau_bias_s)
    tables = dict(d.tables)
    for tname in [k for k, v in sensor.items() if isinstance(v, dict)]:
        sec = sensor.pop(tname)
        vals = {k: _take(sec, k, f"sensor.{tname}", float, getattr(TABLE1, k))
                for k in _SENSOR_KEYS if k in sec}
        _no_leftovers(sec, f"sensor.{tname}")
        tables[tname] = SensorErrors(**vals)
    kw["tables"] = tables

    ic = _section(doc, "initial")
    kw["ic"] = InitialSigmas(
        pos_sd_m=_take(ic, "pos_sd_m", "initial", lambda v: tuple(float(x) for x in v),
                       d.ic.pos_sd_m),
        vel_sd_mps=_take(ic, "vel_sd_mps", "initial", float, d.ic.vel_sd_mps),
        att_sd_deg=_take(ic, "att_sd_deg", "initial", float, d.ic.att_sd_deg),
        accel_sd_mps2=_take(ic, "accel_sd_mps2", "initial", float, d.ic.accel_sd_mps2),
        rate_sd_radps=_take(ic, "rate_sd_radps", "initial", float, d.ic.rate_sd_radps))

    tun = _section(doc, "tuning")
    for key in ("q_accel", "q_gyro", "q_norm_sd", "max_substep_angle_rad"):
        kw[key] = _take(tun, key, "tuning", float, getattr(d, key))
    kw["earth_rate_in_obs"] = _take(tun, "earth_rate_in_obs", "tuning", bool,
                                    d.earth_rate_in_obs)

    ana = _section(doc, "analysis")
    kw["divergence_nees"] = _take(ana, "divergence_nees", "analysis", float, d.divergence_nees)
    kw["divergence_pos_m"] = _take(ana, "divergence_pos_m", "analysis", float,
                                   d.divergence_pos_m)
    kw["ci_level"] = _take(ana, "ci_level", "analysis", float, d.ci_level)
    kw["bootstrap_samples"] = _take(ana, "bootstrap_samples", "analysis", int,
                                    d.bootstrap_samples)
    kw["obs_rank_rtol"] = _take(ana, "obs_rank_rtol", "analysis",
                                lambda v: None if v == "numpy" else float(v), d.obs_rank_rtol)
    nav = _section(doc, "nav")
    kw["nav_rate_hz"] = _take(nav, "sample_rate_hz", "nav", float, d.nav_rate_hz)
    kw["nav_sample_kind"] = _take(nav, "sample_kind", "nav", str, d.nav_sample_kind)
    kw["nav_relinearize_sd"] = _take(nav, "relinearize_sd", "nav", float,
                                     d.nav_relinearize_sd)
    gn = _section(doc, "gnss")
    g = d.gnss
    gkw: dict[str, Any] = {}
    for key in ("cases", "trajectories", "models"):
        gkw[key] = _take(gn, key, "gnss", strs, getattr(g, key))
    for key in ("rate_hz", "pos_sd_m", "vel_sd_mps", "delay_s", "aided_s", "outage_start_s",
                "outage_s", "align_s", "align_tol_deg", "paper_q_accel", "paper_q_gyro",
                "paper_max_span_s"):
        gkw[key] = _take(gn, key, "gnss", float, getattr(g, key))
    gkw["outage_probe_s"] = _take(gn, "outage_probe_s", "gnss",
                                  lambda v: tuple(float(x) for x in v), g.outage_probe_s)
    gkw["runs"] = _take(gn, "runs", "gnss", lambda v: None if v == "study" else int(v), g.runs)
    kw["gnss"] = GnssCaseConfig(**gkw)
    paper = _section(doc, "paper")
    kw["paper_table3_m"] = _take(paper, "table3_m", "paper",
                                 lambda v: {str(k): float(x) for k, x in v.items()},
                                 d.paper_table3_m)

    for name, sec in (("study", study), ("origin", origin), ("sensor", sensor),
                      ("initial", ic), ("tuning", tun), ("analysis", ana),
                      ("nav", nav), ("gnss", gn), ("paper", paper)):
        _no_leftovers(sec, name)
    extra = set(doc) - {"study", "origin", "sensor", "initial", "tuning", "analysis", "nav",
                        "gnss", "paper"}
    if extra:
        raise ValueError(f"unknown section(s): {', '.join(sorted(extra))}")
    return StudyConfig(**kw)


def _no_leftovers(sec: dict, where: str) -> None:
    if sec:
        raise ValueError(f"unknown key(s) in [{where}]: {', '.join(sorted(sec))}")
