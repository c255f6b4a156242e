"""The runtime pipeline: items in, one output per closed epoch out (``docs/daemon.md``). No I/O.

``Runtime.feed(items, now)`` takes what the sources polled (IMU samples, GNSS fixes, attitude
priors, duck-typed, in stream order) and returns an :class:`Output` for every epoch they
close; ``Runtime.tick(now)`` returns a health-only output while the sensor is silent (STALE).
``now`` is the injected monotonic clock; the filter's step is timed with the same clock.

The model is ``settings.model``: ``"nav"`` (:class:`~sinsd.models.nav.NavModel`, the IMU as
the input, pre-integrated sample by sample) or ``"paper"``
(:class:`~sinsd.models.paper.SinsModel`, the epoch's mean reading as the observation).

Per epoch:

1. WAIT_INIT until :class:`~sinsd.runtime.init.Initializer` has conditions and the epoch has
   a valid sample; then the initial belief (the NED origin is the initial fix). paper:
   ``initial_state`` with the epoch's mean reading as y0 and a first update with it, the
   belief at the epoch's end. nav: ``NavModel.initial_belief`` (sensor errors at the table's
   prior) at the epoch's first valid sample, then a prediction through the epoch's other
   samples: the initial conditions hold at the first sample the daemon took.
2. Otherwise, paper: predict over the sensor time since the last step and update with the
   epoch's mean (R = per-sample noise / count, floored); an epoch without valid samples
   predicts only. nav: predict with ``u = epoch.imu_epoch()`` over its span
   (``ImuEpoch.duration``, from the previous epoch's last valid sample to this one's), and
   the belief's time becomes the last sample's; no update (``n_obs = 0``: ``updated`` false,
   NIS None, not a DEGRADED reason). An epoch without valid samples holds the estimate
   (NO_SAMPLES); the next input then spans the hole from the last valid sample.
   ``Output.t`` is the belief's time: the epoch's end (paper), its last valid sample (nav).
   With aiding (``settings.aiding``, either model) the epoch goes through
   :meth:`sinsd.aiding.fusion.GnssFusion.epoch`: cut at the fixes' measurement times, nav
   parts predicted with their samples, paper parts predicted and updated with their own
   samples' mean (an epoch without a fix is the unaided step). Heading alignment in motion
   (ALIGNING) is the nav model's only.
3. The deadline monitor times the step. Overrun policy: ``warn`` keeps the result; ``skip``
   skips the update of the next epoch (and of this one, if its prediction alone used the
   budget) — a prediction is published; ``fallback`` switches to ``settings.fallback``,
   converting the belief through its mean and covariance.
4. The guard: a step that raises or leaves a non-finite or non-PD estimate re-initialises the
   filter from the last good estimate with the covariance × ``reinit_inflation``.
5. Health: DEGRADED for an epoch with one of the :class:`~sinsd.runtime.counters.Reason` s
   (an overrun, a skipped update, a re-initialisation, covariance repairs, rejected samples,
   source rejections, a gap, or fewer valid samples than ``min_sample_fraction`` of the
   recent nominal count); else RUNNING. STALE while no sample arrived for
   ``stale_timeout_s`` (host time), until samples return.
6. Counters: all in one :class:`~sinsd.runtime.counters.CounterSink` (``Runtime.counters``),
   whose snapshot every output carries.

Determinism: given the same items in the same order the outputs are identical (the
particle filters' generator is seeded from ``settings.seed`` at initialisation), except for
decisions taken on measured compute time (overruns), which depend on the machine.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from sinsd.aiding.align import YawBankFilter
from sinsd.aiding.checks import GnssQuality
from sinsd.aiding.consistency import ConsistencyMonitor
from sinsd.aiding.fusion import AidingSettings, GnssFusion, Innovation, Prefixed
from sinsd.aiding.timing import MeanSpan, cut_epoch
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.filters.base import Filter, FilterError
from sinsd.filters.registry import FilterOptions, filter_entry
from sinsd.models.base import Model
from sinsd.models.nav import ImuEpoch, NavModel, NavParams, ned_covariance
from sinsd.models.paper import ModelParams, SinsModel, initial_state
from sinsd.models.paper_span import DEFAULT_MAX_SPAN_S, SpanSinsModel
from sinsd.models.preintegration import SAMPLE_KINDS
from sinsd.runtime.counters import CounterSink, Reason
from sinsd.runtime.deadline import DeadlineMonitor
from sinsd.runtime.epochs import Epoch, EpochBuilder
from sinsd.runtime.guard import belief_problem, inflated
from sinsd.runtime.init import InitialConditions, Initializer
from sinsd.sensors import SensorErrors

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

WAIT_INIT, RUNNING, DEGRADED, STALE = "WAIT_INIT", "RUNNING", "DEGRADED", "STALE"
ALIGNING = "ALIGNING"
STATES = (WAIT_INIT, ALIGNING, RUNNING, DEGRADED, STALE)
MODELS = ("paper", "nav")


@dataclass(frozen=True)
class Settings:
    """What the runtime needs of the configuration (see :func:`settings_from_config`)."""

    model: str = "nav"
    kind: str = "sckf"
    fallback: str = "ekf"
    on_overrun: str = "warn"
    budget_ms: float = 200.0
    rate_hz: float = 1.0
    filter_options: FilterOptions = field(default_factory=FilterOptions)
    seed: int = 0
    sensor: SensorErrors = field(default_factory=SensorErrors)
    q_accel: float = ModelParams.q_accel
    q_gyro: float = ModelParams.q_gyro
    paper_max_span_s: float = DEFAULT_MAX_SPAN_S  # paper + aiding: the longest span, s
    obs_floor: tuple[float, ...] = (5e-5,) * 3 + (5e-5,) * 3  # SD floor [accel, gyro]
    init_mode: str = "config"
    config_ic: InitialConditions = field(default_factory=lambda: InitialConditions(
        *DEFAULT_ORIGIN, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (3.0, 3.0, 5.0),
        (0.1, 0.1, 0.1), (math.radians(1.0),) * 3))
    min_accuracy_m: float = 5.0
    max_velocity_accuracy_mps: float = 0.5
    accel_sd_init: float = 1.0  # vague prior on the specific-force state, m/s²
    rate_sd_init: float = 0.1  # vague prior on the rate state, rad/s
    stale_timeout_s: float = 2.0
    min_sample_fraction: float = 0.9
    reinit_inflation: float = 10.0
    sample_rate_hz: float = 819.2  # nav: the rate at which sensor's per-sample SDs hold
    sample_kind: str = "point"  # nav: "point" (instantaneous) or "mean" samples
    aiding: AidingSettings | None = None  # GNSS fusion, either model (None: unaided)
    max_valid_sigma_m: float = 10.0  # pose invalid above this horizontal 1-σ
    deadreckon_timeout_s: float = 10.0  # pose invalid after this long without aiding
    outage_after_s: float = 1.0  # GNSS_OUTAGE after this long without a fused fix
    max_nis_ratio: float = 4.0  # OVERCONFIDENT above this median NIS ratio (consistency.py)
    nis_window_s: float = 30.0  # ... over the GNSS records of this many seconds
    hold_margin_s: float = 0.1  # an epoch waits delay + this for its fixes to arrive
    align_yaw_sd_rad: float = math.radians(20.0)  # nav + aiding: a larger initial heading SD
    #                                               aligns in motion (ALIGNING) first

    def __post_init__(self) -> None:
        filter_entry(self.kind)
        filter_entry(self.fallback)
        if self.model not in MODELS:
            raise ValueError(f"filter.model must be one of {', '.join(MODELS)}, "
                             f"got {self.model!r}")
        if self.sample_kind not in SAMPLE_KINDS:
            raise ValueError(f"sensor.sample_kind must be one of {', '.join(SAMPLE_KINDS)}, "
                             f"got {self.sample_kind!r}")
        if not self.sample_rate_hz > 0:
            raise ValueError("sensor.noise_rate_hz must be > 0")
        problem = model_filter_problem(self.model, self.kind, self.fallback, self.on_overrun)
        if problem is not None:
            raise ValueError(problem)


def takes_inputs(kind: str) -> bool:
    """Whether filter ``kind`` predicts with an epoch input ``u`` (the nav model's): one
    prediction of a small nav belief over two samples, memoised per kind."""
    got = _TAKES_INPUTS.get(kind)
    if got is None:
        entry = filter_entry(kind)
        opts = {"particles": 8} if entry.takes("particles") else {}
        m = NavModel()
        x0, P0 = m.initial_belief(r_ned=np.zeros(3), v_ned=np.zeros(3),
                                  q=np.array([1.0, 0.0, 0.0, 0.0]), pos_sd=1.0, vel_sd=0.1,
                                  att_sd_rad=0.01)
        f_b = np.array([0.0, 0.0, -9.8])
        u = ImuEpoch(np.array([0.01, 0.02]), np.zeros((2, 3)), np.tile(f_b, (2, 1)), 0.0,
                     np.zeros(3), f_b)
        rng = np.random.default_rng(0)
        try:
            f = entry.build(m, opts)
            f.predict(f.initialize(x0, P0, rng=rng), u.duration, u=u, rng=rng)
            got = True
        except (ValueError, TypeError, NotImplementedError, FilterError):
            got = False
        _TAKES_INPUTS[kind] = got
    return got


_TAKES_INPUTS: dict[str, bool] = {}


def model_filter_problem(model: str, kind: str, fallback: str, on_overrun: str) -> str | None:
    """Why ``filter.model`` cannot run with ``filter.kind`` (or with the ``filter.fallback``
    an overrun may switch to), or None."""
    if model != "nav":
        return None
    keys = [("filter.kind", kind)]
    if on_overrun == "fallback":
        keys.append(("filter.fallback", fallback))
    for key, k in keys:
        if not takes_inputs(k):
            return (f"{key} = {k!r} cannot run filter.model = \"nav\" (the filter takes no "
                    "IMU input yet): use ekf, ukf, ckf or sckf, or filter.model = \"paper\"")
    return None


FilterFactory = Callable[[str, Model, Settings], Filter]


def default_filter_factory(name: str, model: Model, settings: Settings) -> Filter:
    """Filter ``name`` from the registry with the options of ``settings.filter_options``
    that it takes."""
    return filter_entry(name).build(model, settings.filter_options.for_kind(name))


@dataclass(frozen=True, slots=True)
class Output:
    """One epoch's (or one STALE tick's) result. ``x``/``P`` are None before initialisation
    and for health-only outputs; ``origin`` = (lat0 deg, lon0 deg, h0 m) of the NED frame."""

    kind: str  # "epoch" | "health"
    epoch: int
    t: float
    filter: str
    state: str
    valid: bool
    x: Array | None
    P: Array | None
    origin: tuple[float, float, float] | None
    samples: int
    nis: float | None
    step_ms: float
    budget_ms: float
    overrun: bool
    overruns_total: int
    updated: bool
    closed_at: float
    counters: dict[str, int]
    degraded: tuple[Reason, ...] = ()
    model: str = "paper"  # layout of x and P: "paper" (28, 28; 34, 34 aided) or "nav" (22, 21)
    since_aided_s: float | None = None  # sensor s since the last fused fix (None: never)
    innovations: tuple[Innovation, ...] = ()  # the epoch's measurement records
    gnss_checks_failed: tuple[str, ...] = ()  # the newest fix's failed quality checks
    nis_ratio: float | None = None  # the GNSS innovations' median NIS ratio (consistency.py)


def _merged(diags: list) -> object | None:
    """The last of an epoch's observation updates with the repairs of all of them (paper,
    aided: one update per span), None without one."""
    if not diags:
        return None
    repairs: dict[str, int] = {}
    for d in diags:
        for k, v in d.repairs.items():
            repairs[k] = repairs.get(k, 0) + v
    return replace(diags[-1], repairs=repairs)


class Runtime:
    """The pipeline's state between epochs (see the module docstring)."""

    def __init__(self, settings: Settings, *, clock: Callable[[], float],
                 filter_factory: FilterFactory = default_filter_factory,
                 counters: CounterSink | None = None) -> None:
        self.settings = settings
        self.clock = clock
        self._factory = filter_factory
        self.builder = EpochBuilder(settings.rate_hz)
        self.initializer = self._make_initializer(settings)
        self.deadline = DeadlineMonitor(settings.budget_ms, settings.on_overrun, clock)
        self.counters = CounterSink() if counters is None else counters
        self.counters.declare("align.started", "align.decided")
        self.counters.declare("epochs", "steps", "updates", "skipped_updates", "fallbacks",
                              "reinits", "repairs", "stale", "recoveries", "init")
        # Read at each snapshot: the builder and initializer may be replaced by reconfigure.
        self.counters.attach(lambda: self.builder.counters)
        self.counters.attach(lambda: self.initializer.counters)
        self.counters.attach(lambda: {"overruns": self.deadline.overruns_total})
        self.state = WAIT_INIT
        self.model: SinsModel | NavModel | None = None
        self.filter: Filter | None = None
        self.belief: object = None
        self.t: float | None = None  # sensor time of the belief
        self.origin: tuple[float, float, float] | None = None
        self.rng: np.random.Generator | None = None
        self._good: tuple[Array, Array, float] | None = None  # last estimate that passed
        self._pub: tuple[Array, Array] | None = None  # what the next output reports
        self._skip_next = False
        self._recent = deque(maxlen=30)  # valid-sample counts of recent full epochs
        self._epoch_base: int | None = None
        self._last_epoch = -1
        self._nis: float | None = None
        self._source_rejected_seen = 0
        self._started = clock()
        self._stale_reported: float | None = None
        # (x, P, model name) to restart a changed model from (reconfigure)
        self._carry: tuple[Array, Array, str] | None = None
        self.fusion: GnssFusion | None = None
        self._fusion_counters: dict[str, int] = {}
        self.counters.attach(lambda: self._fusion_counters, prefix="aiding.")
        # With aiding, the receiver's quality checks run from the first fix; a filter started
        # from a fix waits for the receiver to be trusted.
        self._quality = (GnssQuality(settings.aiding.checks,
                                     Prefixed(self._fusion_counters, "check."))
                         if settings.aiding is not None else None)
        self._held: deque[Epoch] = deque()  # closed epochs waiting for their fixes
        self._t_init: float | None = None  # sensor time the estimate started
        self._innov: tuple[Innovation, ...] = ()
        self._consistency = self._make_monitor(settings)

    # --- configuration -------------------------------------------------------------------
    @staticmethod
    def _make_initializer(s: Settings) -> Initializer:
        return Initializer(mode=s.init_mode, config_ic=s.config_ic,
                           min_accuracy_m=s.min_accuracy_m,
                           max_velocity_accuracy_mps=s.max_velocity_accuracy_mps)

    @staticmethod
    def _make_monitor(s: Settings) -> ConsistencyMonitor:
        return ConsistencyMonitor(window_s=s.nis_window_s, max_ratio=s.max_nis_ratio)

    @property
    def filter_name(self) -> str:
        return self.filter.name if self.filter is not None else self.settings.kind

    def reconfigure(self, new: Settings) -> None:
        """Apply a reloaded configuration without losing the estimate: deadline and health
        settings at once; a new epoch rate restarts the open epoch; a new filter, sensor
        model, process noise or nav sample rate/kind rebuilds the filter from the belief's
        mean and covariance. A new ``model`` (paper ↔ nav) drops the filter: the next epoch
        with a valid sample re-initialises the new model at the current position, velocity and
        attitude with their SDs (sensor errors back at the prior), about the same origin."""
        old, self.settings = self.settings, new
        self.deadline.budget_ms, self.deadline.policy = new.budget_ms, new.on_overrun
        if (new.nis_window_s, new.max_nis_ratio) != (old.nis_window_s, old.max_nis_ratio):
            self._consistency = self._make_monitor(new)
        if new.rate_hz != old.rate_hz:
            b = EpochBuilder(new.rate_hz)
            b.counters = self.builder.counters
            b.last_sample_at = self.builder.last_sample_at
            b._prev = self.builder._prev  # the nav input keeps chaining on the same time base
            self.builder = b
            self._epoch_base = None
            self._recent.clear()
        if (new.init_mode, new.config_ic, new.min_accuracy_m, new.max_velocity_accuracy_mps) != \
                (old.init_mode, old.config_ic, old.min_accuracy_m, old.max_velocity_accuracy_mps):
            init = self._make_initializer(new)
            init.counters = self.initializer.counters
            self.initializer = init
        if new.model != old.model:
            if self.filter is not None:
                x, P = self.filter.mean_cov(self.belief)
                self._carry = (x, P, old.model)
            self.filter = self.belief = self.model = None
            return
        span = new.paper_max_span_s != old.paper_max_span_s and new.model == "paper"
        model_changed = span or ((new.sensor, new.q_accel, new.q_gyro, new.sample_rate_hz,
                                  new.sample_kind)
                                 != (old.sensor, old.q_accel, old.q_gyro, old.sample_rate_hz,
                                     old.sample_kind))
        # An option rebuilds the filter only if the configured filter takes it.
        options_changed = (new.filter_options.for_kind(new.kind)
                           != old.filter_options.for_kind(new.kind))
        if self.filter is not None and (model_changed or new.kind != old.kind
                                        or options_changed):
            x, P = self.filter.mean_cov(self.belief)
            if model_changed:
                self.model = self._make_model(self.origin)
            self.filter = self._factory(new.kind, self.model, new)
            self.belief = self.filter.initialize(x, P, rng=self.rng)

    # --- items in --------------------------------------------------------------------------
    def feed(self, items: Iterable, now: float) -> list[Output]:
        """Items in stream order, polled at monotonic time ``now``."""
        out: list[Output] = []
        run: list = []
        for it in items:
            if hasattr(it, "accel_mps2"):
                run.append(it)
                continue
            if run:
                out += self._epochs(run, now)
                run = []
            self.initializer.offer(it)
            if hasattr(it, "fix_type") and self._aided():
                if self.fusion is not None:
                    self.fusion.offer([it])
                elif self._quality is not None:
                    self._quality.offer(it)
        if run:
            out += self._epochs(run, now)
        return out

    def _aided(self) -> bool:
        return self.settings.aiding is not None

    def _epochs(self, samples: list, now: float) -> list[Output]:
        closed = self.builder.add(samples, now)
        if not self._aided():
            return [self._on_epoch(ep) for ep in closed]
        # An epoch waits until the fixes measured inside it can have arrived: its end plus
        # the receiver's delay and a margin, in sensor time.
        self._held.extend(closed)
        newest = self.builder.newest_t
        hold = self.settings.aiding.delay_s + self.settings.hold_margin_s
        out = []
        while self._held and (newest is None or self._held[0].t_end + hold <= newest):
            out.append(self._on_epoch(self._held.popleft()))
        return out

    def flush_if_silent(self, now: float) -> list[Output]:
        """The held epochs' outputs once the sensor has been silent (host time) for
        ``stale_timeout_s``: no sample will release them, and a fix measured inside them
        would have arrived by now."""
        last = self.builder.last_sample_at
        if not self._held or last is None or now - last <= self.settings.stale_timeout_s:
            return []
        return self.flush()

    def flush(self) -> list[Output]:
        """The outputs of the epochs still waiting for their fixes (end of a replay, or a
        silent sensor)."""
        out = []
        while self._held:
            out.append(self._on_epoch(self._held.popleft()))
        return out

    def tick(self, now: float) -> Output | None:
        """Health-only output while no sample arrived for ``stale_timeout_s``: on entering
        STALE and then once per second."""
        last = self.builder.last_sample_at
        last = self._started if last is None else last
        if now - last <= self.settings.stale_timeout_s:
            return None
        if self.state != STALE:
            self.state = STALE
            self.counters.inc("stale")
        elif self._stale_reported is not None and now - self._stale_reported < 1.0:
            return None
        self._stale_reported = now
        t = self.t if self.t is not None else 0.0
        return self._output("health", max(self._last_epoch, 0), t, None, now)

    # --- one epoch -----------------------------------------------------------------------
    def _epoch_number(self, ep: Epoch) -> int:
        if self._epoch_base is None or ep.restart or ep.index - self._epoch_base <= \
                self._last_epoch:
            self._epoch_base = ep.index - (self._last_epoch + 1)
        n = ep.index - self._epoch_base
        self._last_epoch = n
        return n

    def _on_epoch(self, ep: Epoch) -> Output:
        c = self.counters
        self._innov = ()
        c.inc("epochs")
        if self.state == STALE:
            c.inc("recoveries")
        number = self._epoch_number(ep)
        reasons: list[Reason] = []
        if not ep.partial and not ep.gap:
            self._recent.append(ep.count)
        nominal = max(self._recent) if self._recent else 0
        if ep.y is None:
            reasons.append(Reason.NO_SAMPLES)
        elif not ep.partial and ep.count < self.settings.min_sample_fraction * nominal:
            reasons.append(Reason.FEW_SAMPLES)
        if ep.rejected:
            reasons.append(Reason.REJECTED_SAMPLES)
        if ep.gap or ep.partial:
            reasons.append(Reason.GAP)
        src_rej = c.rejections()
        if src_rej > self._source_rejected_seen:
            reasons.append(Reason.SOURCE_REJECTIONS)
        self._source_rejected_seen = src_rej

        if self.filter is None:
            ic, r0 = self.initializer.conditions(), np.zeros(3)
            if (ic is not None and ic.source == "gnss" and self._aided()
                    and self._quality is not None and not self._quality.trusted):
                ic = None  # a fix is the origin only once the receiver is trusted
            if self._carry is not None:
                ic, r0 = self._carried_conditions()
            if ic is None or ep.y is None:
                self.state = WAIT_INIT
                return self._output("epoch", number, ep.t_end, ep, ep.closed_at)
            return self._initialise(ic, ep, number, reasons, r0=r0)
        return self._step(ep, number, reasons)

    def _make_model(self, origin: tuple[float, float, float] | None) -> SinsModel | NavModel:
        s = self.settings
        lat, _, h = origin if origin is not None else DEFAULT_ORIGIN
        if s.model == "nav":
            return NavModel(NavParams(lat0_rad=math.radians(lat), h0_m=h, sensor=s.sensor,
                                      sample_rate_hz=s.sample_rate_hz,
                                      sample_kind=s.sample_kind))
        # With aiding, an epoch's samples are observed as the span's mean specific force and
        # rate (the span-mean states); the unaided paper model is the paper's 28 states.
        params = ModelParams(lat0_rad=math.radians(lat), h0_m=h, sensor=s.sensor,
                             q_accel=s.q_accel, q_gyro=s.q_gyro)
        if self._aided():
            return SpanSinsModel(params, max_span_s=s.paper_max_span_s,
                                 sample_kind=s.sample_kind)
        return SinsModel(params)

    def _carried_conditions(self) -> tuple[InitialConditions, Array]:
        """Initial conditions and NED position (m) from the estimate of the model a reload
        replaced: position, velocity, attitude and their SDs, about the kept origin. The
        paper model's attitude SD is 2 × the SD of the quaternion's vector part (first order,
        δq_v ≈ δθ/2); the nav model's is its rotation-vector block's, its position and
        velocity SDs those of its NED covariance (``ned_covariance``)."""
        x, P, old = self._carry
        if old == "nav":
            P = ned_covariance(x, P)  # NED position and velocity SDs
        sd = np.sqrt(np.maximum(np.diagonal(P), 0.0))
        att = sd[6:9] if old == "nav" else 2.0 * sd[7:10]
        lat, lon, h = self.origin

        def floor(v: Array) -> tuple[float, float, float]:
            return tuple(np.maximum(v, 1e-6).tolist())  # type: ignore[return-value]

        q = x[6:10] / np.linalg.norm(x[6:10])
        ic = InitialConditions(lat, lon, h, tuple(x[3:6].tolist()), tuple(q.tolist()),
                               floor(sd[0:3]), floor(sd[3:6]), floor(att), source="reload")
        return ic, x[0:3].copy()

    def _R(self, count: int) -> Array:
        return self.model.obs_noise_cov(count, floor_sd=np.asarray(self.settings.obs_floor))

    def _initialise(self, ic: InitialConditions, ep: Epoch, number: int,
                    reasons: list[Reason], *, r0: Array) -> Output:
        s = self.settings
        self.origin = (ic.lat_deg, ic.lon_deg, ic.alt_m)
        self.model = self._make_model(self.origin)
        self.filter = self._factory(s.kind, self.model, s)
        if (self._aided() and isinstance(self.model, NavModel)
                and ic.att_sd_rad[2] > s.align_yaw_sd_rad):
            # No heading to start from: a Gaussian sum over yaw until GNSS decides it.
            self.filter = YawBankFilter(self.model)
            self.counters.inc("align.started")
            log.info("aligning in motion: the initial heading SD %.0f° exceeds %.0f°",
                     math.degrees(ic.att_sd_rad[2]), math.degrees(s.align_yaw_sd_rad))
        self.rng = np.random.default_rng(np.random.SeedSequence(s.seed))
        common = {"r_ned": r0, "v_ned": np.asarray(ic.v_ned), "q": np.asarray(ic.q),
                  "pos_sd": np.asarray(ic.pos_sd), "vel_sd": np.asarray(ic.vel_sd),
                  "att_sd_rad": np.asarray(ic.att_sd_rad)}
        if isinstance(self.model, NavModel):
            x0, P0 = self.model.initial_belief(**common)
        else:
            t_fix = self._fix_time(ic)
            if t_fix is not None:
                # The paper belief starts at the epoch's end: move the fix along its velocity.
                common["r_ned"] = r0 + np.asarray(ic.v_ned) * (ep.t_end - t_fix)
            x0, P0 = initial_state(self.model, y0=ep.y, accel_sd=s.accel_sd_init,
                                   rate_sd=s.rate_sd_init, **common)
        self._carry = None
        self.counters.inc("init")
        self.belief = self.filter.initialize(x0, P0, rng=self.rng)
        self._consistency.clear()
        self.fusion = None
        if self._aided():
            self.fusion = GnssFusion(self.model, self.filter, self.origin, s.aiding,
                                     self._fusion_counters, quality=self._quality,
                                     obs_cov=self._R, noise_rate_hz=s.sample_rate_hz)
        u = None
        if isinstance(self.model, NavModel):
            t = float(ep.times[0])
            if ep.count > 1:
                u = ImuEpoch(ep.times[1:], ep.gyro[1:], ep.accel[1:], t, ep.gyro[0],
                             ep.accel[0])
            t_fix = self._fix_time(ic)
            if t_fix is not None:
                # Start where the fix was measured (inside the epoch), or move the fix along
                # its velocity to the nearest end of the epoch's samples.
                t_start = min(max(t_fix, t), float(ep.times[-1]))
                x0[0:3] += np.asarray(ic.v_ned) * (t_start - t_fix)
                self.belief = self.filter.initialize(x0, P0, rng=self.rng)
                if u is not None and t < t_start < float(u.t[-1]):
                    _, u = cut_epoch(u, t_start, s.sample_kind)
                elif t_start > t:
                    u = None
                t = t_start
        else:
            t = ep.t_end
        self.t = t
        self._t_init = t
        self._good = (x0, P0, t)
        self._pub = (x0, P0)
        return self._run_step(ep, number, reasons, predict=u is not None, u=u)

    def _fix_time(self, ic: InitialConditions) -> float | None:
        """Measurement time of the fix the conditions come from (receive time − the receiver's
        delay when aiding is configured), None for conditions not from a fix."""
        if ic.source != "gnss" or ic.t_s is None or not math.isfinite(ic.t_s):
            return None
        return ic.t_s - (self.settings.aiding.delay_s if self.settings.aiding else 0.0)

    def _belief_time(self, ep: Epoch) -> float:
        """Sensor time a belief that has taken epoch ``ep`` refers to: the epoch's end
        (paper), its last valid sample (nav; the epoch's end without one)."""
        if isinstance(self.model, NavModel) and ep.count:
            return float(ep.times[-1])
        return ep.t_end

    def _step(self, ep: Epoch, number: int, reasons: list[Reason]) -> Output:
        if ep.restart:
            # The time base changed: the estimate's time is meaningless on the new one.
            self._reinit("time_base", reasons)
            self.t = self._belief_time(ep)
            self._good = (self._good[0], self._good[1], self.t)
            return self._output("epoch", number, self.t, ep, ep.closed_at, valid=False,
                                reasons=reasons)
        return self._run_step(ep, number, reasons, predict=True)

    def _reinit(self, reason: str, reasons: list[Reason]) -> None:
        x, P, t = self._good
        x, P = inflated(x, P, self.settings.reinit_inflation)
        self.belief = self.filter.initialize(x, P, rng=self.rng)
        self.t = t
        self._pub = (x, P)
        self.counters.inc("reinits")
        self.counters.inc("reinits." + reason)
        reasons.append(Reason.REINIT)
        self._consistency.clear()

    def _run_step(self, ep: Epoch, number: int, reasons: list[Reason], *, predict: bool,
                  u: ImuEpoch | None = None) -> Output:
        c, s, f, dl = self.counters, self.settings, self.filter, self.deadline
        nav = isinstance(self.model, NavModel)
        if nav and predict and not ep.count:
            # No input to propagate with: hold the estimate (NO_SAMPLES is already a reason).
            return self._output("epoch", number, self.t, ep, ep.closed_at, reasons=reasons)
        skip = s.on_overrun == "skip" and self._skip_next
        updated = False
        problem = None
        diag = None
        t0 = dl.start()
        try:
            with np.errstate(all="ignore"):
                b = self.belief
                if predict and nav:
                    u = ep.imu_epoch() if u is None else u
                    if self.fusion is not None:
                        self.fusion.filter = f
                        b = self.fusion.epoch(b, u, rng=self.rng)
                        if isinstance(f, YawBankFilter) and f.decided(b):
                            b = self._aligned(f, b)
                            f = self.filter
                        self._innov = tuple(self.fusion.innovations)
                        fused = [r for r in self._innov if not r.rejected]
                        updated = bool(fused)
                        if fused:
                            self._nis = fused[-1].nis
                    else:
                        b = f.predict(b, u.duration, u=u, rng=self.rng)
                elif predict and self.fusion is not None:
                    # paper, aided: the epoch in spans cut at the fixes' measurement times,
                    # each predicted and updated with its own samples' mean reading.
                    self.fusion.filter = f
                    span = MeanSpan(self.t, ep.t_end, ep.times, ep.gyro, ep.accel)
                    b = self.fusion.epoch(b, span, rng=self.rng, imu_update=not skip)
                    self._innov = tuple(self.fusion.innovations)
                    diag = _merged(self.fusion.model_updates)
                    fused = [r for r in self._innov if not r.rejected]
                    updated = diag is not None or bool(fused)
                    if diag is None and fused:
                        self._nis = fused[-1].nis
                elif predict:
                    b = f.predict(b, ep.t_end - self.t, rng=self.rng)
                    if s.on_overrun == "skip" and dl.over(dl.elapsed_ms(t0)):
                        skip = True
                if ep.y is not None and not skip and not nav and not (
                        predict and self.fusion is not None):
                    b, diag = f.update(b, ep.y, self._R(ep.count), rng=self.rng)
                    updated = True
                x, P = f.mean_cov(b)
            problem = belief_problem(x, P)
        except (FilterError, np.linalg.LinAlgError, ValueError, FloatingPointError,
                ZeroDivisionError) as exc:
            problem = "filter_error"
            log.warning("filter %s failed at t=%.3f: %s", f.name, ep.t_end, exc)
        step_ms = dl.elapsed_ms(t0)
        c.inc("steps")
        if skip and ep.y is not None and not nav:
            c.inc("skipped_updates")
            reasons.append(Reason.SKIPPED_UPDATE)
            self._skip_next = False
        valid = True
        if problem is not None:
            self._reinit(problem, reasons)
            valid = False
            updated = False
        else:
            self.belief, self.t = b, self._belief_time(ep)
            self._good = (x, P, self.t)
            self._pub = (x, P)
            if updated:
                c.inc("updates")
            if updated and diag is not None:
                self._nis = float(diag.nis)
                n_rep = sum(diag.repairs.values())
                if n_rep:
                    c.inc("repairs", n_rep)
                    for k, v in diag.repairs.items():
                        c.inc("repairs." + k, v)
                    reasons.append(Reason.REPAIRS)
        overrun = dl.record(step_ms)
        name = f.name
        if overrun:
            reasons.append(Reason.OVERRUN)
            if s.on_overrun == "skip":
                self._skip_next = True
            elif (s.on_overrun == "fallback" and f.name != s.fallback
                  and not isinstance(f, YawBankFilter)):
                self._fall_back()
        # paper: the epoch's end, also after a failed step; nav: the belief's time.
        t_out = self.t if nav else ep.t_end
        return self._output("epoch", number, t_out, ep, ep.closed_at, valid=valid,
                            reasons=reasons, step_ms=step_ms, overrun=overrun,
                            updated=updated, filter_name=name)

    def _trust(self, t: float, valid: bool, reasons: list[Reason]) -> tuple[bool, float | None]:
        """(valid, seconds since the last fused fix) of the estimate published at ``t``:
        invalid when its horizontal 1-σ exceeds ``max_valid_sigma_m`` or it has gone
        ``deadreckon_timeout_s`` without aiding (since its start when never aided); with
        aiding configured, GNSS_OUTAGE after ``outage_after_s`` without a fused fix and
        OVERCONFIDENT when the window's GNSS innovations say the covariance is more than
        ``max_nis_ratio`` times too small (:mod:`sinsd.aiding.consistency`)."""
        s = self.settings
        last = self.fusion.last_fused_t if self.fusion is not None else None
        since = None if last is None else max(t - last, 0.0)
        start = self._t_init if self._t_init is not None else t
        unaided = since if since is not None else max(t - start, 0.0)
        x, P = self._pub
        if isinstance(self.model, NavModel):
            P = ned_covariance(x, P)  # the nav tangent's ρ_p is body-frame
        sd_h = math.sqrt(max(float(P[0, 0] + P[1, 1]), 0.0))
        if sd_h > s.max_valid_sigma_m or unaided > s.deadreckon_timeout_s:
            valid = False
        if self.fusion is not None and unaided > s.outage_after_s:
            reasons.append(Reason.GNSS_OUTAGE)
        self._consistency.offer(self._innov, t)
        if self.fusion is not None and self._consistency.overconfident():
            reasons.append(Reason.OVERCONFIDENT)
        return valid, since

    def _aligned(self, bank: YawBankFilter, belief: object) -> object:
        """The configured filter from the bank's most probable member, once the heading is
        decided (ALIGNING → RUNNING)."""
        x, P = bank.mean_cov(belief)
        psi, sd = bank.yaw(belief)
        self.filter = self._factory(self.settings.kind, self.model, self.settings)
        self.fusion.filter = self.filter
        self.counters.inc("align.decided")
        self._consistency.clear()  # the bank's innovations say nothing of the new filter
        log.info("heading decided: %.1f° ± %.1f°; running %s", math.degrees(psi),
                 math.degrees(sd), self.filter.name)
        return self.filter.initialize(x, P, rng=self.rng)

    def _fall_back(self) -> None:
        s = self.settings
        x, P = self.filter.mean_cov(self.belief)
        new = self._factory(s.fallback, self.model, s)
        self.belief = new.initialize(x, P, rng=self.rng)
        log.warning("deadline overrun: falling back from %s to %s", self.filter.name, new.name)
        self.filter = new
        self.counters.inc("fallbacks")

    # --- outputs ---------------------------------------------------------------------------
    def _output(self, kind: str, number: int, t: float, ep: Epoch | None, closed_at: float,
                *, valid: bool = True, reasons: list[Reason] | None = None,
                step_ms: float = 0.0,
                overrun: bool = False, updated: bool = False,
                filter_name: str | None = None) -> Output:
        reasons = list(dict.fromkeys(reasons or ()))
        since_aided = None
        if kind == "epoch" and self.filter is not None:
            valid, since_aided = self._trust(t, valid, reasons)
            reasons = list(dict.fromkeys(reasons))
            self.state = DEGRADED if reasons else RUNNING
            if isinstance(self.filter, YawBankFilter):
                self.state, valid = ALIGNING, False
            for r in reasons:
                self.counters.inc(f"degraded.{r}")
        x = P = None
        if self.filter is not None and kind == "epoch":
            x, P = self._pub
        return Output(kind=kind, epoch=number, t=float(t), filter=filter_name or self.filter_name,
                      state=self.state, valid=bool(valid and x is not None
                                                   and self.state in (RUNNING, DEGRADED)),
                      x=x, P=P, origin=self.origin, samples=ep.count if ep is not None else 0,
                      nis=self._nis, step_ms=step_ms, budget_ms=self.deadline.budget_ms,
                      overrun=overrun, overruns_total=self.deadline.overruns_total,
                      updated=updated, closed_at=closed_at, counters=self.counters.snapshot(),
                      degraded=tuple(reasons), model=self.settings.model,
                      since_aided_s=since_aided,
                      nis_ratio=self._consistency.ratio() if kind == "epoch" else None,
                      innovations=self._innov if kind == "epoch" else (),
                      gnss_checks_failed=(self._quality.last_failed
                                          if self._quality is not None else ()))


