"""The study's GNSS-aided cases (docs/study.md, "GNSS-aided cases").

Three cases, each on a nav run of :mod:`sinsd.sim.navrun` (the paper's sensor tables, IMU at
``nav_rate_hz``) with fixes of :class:`sinsd.sim.gnss.GnssSim` fused by the runtime's own
:class:`sinsd.aiding.fusion.GnssFusion` (each fix at its measurement time inside the epoch).
Every filter runs on the nav model (rows by label) and, with ``"paper"`` in ``gnss.models``,
on the paper model too (rows ``"<label>/paper"``): the same runs, each epoch's samples as a
:class:`sinsd.aiding.timing.MeanSpan` whose mean reading the paper model observes, its
errors scored on the 21 components the two models share (position, velocity, attitude, the
scale factors and biases; the paper model's specific force and rate are left out):

- ``aided``: fixes over the whole run; position error against the aided Cramér–Rao bound
  (:func:`sinsd.study.bounds.aided_crb`), NEES, and the final sensor-error estimates;
- ``outage``: fixes for ``outage_start_s``, then none for ``outage_s``; the horizontal error
  at given times into the outage;
- ``align``: the initial heading drawn uniformly on [−π, π) and unknown to the filter; the
  yaw bank (:class:`sinsd.aiding.align.YawBankFilter`) runs until it decides the heading,
  then the row's filter starts from the bank's most probable member (as the runtime does);
  the time from which the heading error stays below ``align_tol_deg``.

Seeds: run j of case c on trajectory s draws its nav run from ``SeedSequence([seed,
crc32(f"{c}:{s}")]).spawn(runs)[j]`` (first child), the fixes from its second child and the
uniform heading from its third; a particle filter's generator is keyed by (case, trajectory,
run, row label) as in :func:`sinsd.study.runner.filter_rng`. Nothing depends on the worker.

The fixes' noise is white: position N(0, σ_p²) per axis, velocity N(0, σ_v²); the fusion is
told these σ (its floors are set to zero, so the filters' R is the data's R and the bound's).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.aiding.align import YawBankFilter
from sinsd.aiding.fusion import GnssFusion
from sinsd.aiding.timing import MeanSpan
from sinsd.config import FilterConfig
from sinsd.filters import Filter, FilterError
from sinsd.models.nav import TANGENT_BLOCKS, NavModel, NavParams
from sinsd.models.paper import ModelParams, SinsModel, initial_state
from sinsd.models.paper_span import SpanSinsModel
from sinsd.sim.gnss import GnssSim
from sinsd.sim.navrun import NavRun, make_nav_run
from sinsd.sim.scenario import InitialSigmas
from sinsd.sim.truth import trajectory
from sinsd.study.bounds import aided_linearised_errors
from sinsd.study.config import GnssCaseConfig
from sinsd.study.metrics import error_map, state_error
from sinsd.study.runner import FilterSpec, build_filter, key32, nees_tangent

Array = NDArray[np.float64]

# ------------------------------------------------------------------ runs and seeds
def case_key(case: str, traj: str) -> str:
    return f"{case}:{traj}"


def case_seeds(seed: int, case: str, traj: str, runs: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence([seed, key32(case_key(case, traj))]).spawn(runs)


@dataclass(frozen=True)
class AidedRun:
    """A nav run with its fixes (arrival order) and, for ``align``, the true initial heading
    offset the filter does not know (the run's x0 then carries a uniform random yaw)."""

    case: str
    nav: NavRun
    fixes: tuple
    origin: tuple[float, float, float]


def make_aided_run(model: NavModel, case: str, traj: str, ss: np.random.SeedSequence,
                   gc: GnssCaseConfig, *, rate_hz: float, kind: str, ic, origin
                   ) -> AidedRun:
    """One run of ``case`` on trajectory ``traj`` from the run's SeedSequence ``ss``."""
    c_run, c_fix, c_yaw = ss.spawn(3)
    T = gc.duration(case)
    run = make_nav_run(model, traj, np.random.default_rng(c_run), duration_s=T,
                       rate_hz=rate_hz, kind=kind, ic=ic)
    if case == "align":
        psi = np.random.default_rng(c_yaw).uniform(-math.pi, math.pi)
        x0 = run.x0.copy()
        r, p, _ = quat.to_euler(x0[6:10])
        x0[6:10] = quat.from_euler(float(r), float(p), float(psi))
        run = dataclasses.replace(run, x0=x0)
    p = model.params

    def truth_at(t: Array):
        return trajectory(traj, t, lat0_rad=p.lat0_rad, h0_m=p.h0_m)

    sim = GnssSim(truth_at, origin, np.random.default_rng(c_fix), gc.sim_settings(case))
    fixes = tuple(sim.fixes_until(float(run.t[-1]) + gc.delay_s + 1.0))
    return AidedRun(case, run, fixes, origin)


# ------------------------------------------------------------------ one filter on one run
class _Recorder:
    """A filter seen through the fusion: every update's ESS (particle filters) is kept."""

    def __init__(self, filt: Filter) -> None:
        self._f = filt
        self.ess: list[float] = []

    def __getattr__(self, name: str):
        return getattr(self._f, name)

    def update(self, belief, y, R, *, rng=None, measurement=None):
        b, d = self._f.update(belief, y, R, rng=rng, measurement=measurement)
        if d.ess is not None:
            self.ess.append(float(d.ess))
        return b, d


@dataclass
class AidedResult:
    """One filter on one aided run: per epoch (K = 0 … end) the NED position error (m), the
    21-dim NEES, the heading error (rad), the final tangent error of the sensor errors (12,),
    the ESS of every update (particle filters), the time the bank decided (align)."""

    run: int
    pos_err: Array  # (K, 3)
    nees: Array  # (K,)
    nees_blocks: Array  # (K, 7)
    yaw_err: Array  # (K,)
    sensor_err: Array  # (12,) x̂ − x of (s_a, s_g, b_a, b_g) at the end
    step_s: Array  # (K − 1,) wall time of each epoch (fusion included), s
    ess: Array | None = None
    failure: str | None = None
    failed_at: int | None = None
    decided_at_s: float | None = None
    fused: int = 0
    rejected: int = 0


def _yaw(q: Array) -> float:
    return float(quat.to_euler(q)[2])


PAPER_SUFFIX = "/paper"
# The paper rows' floor on the SD of a span's mean reading: the daemon's defaults
# (filter.obs_floor_accel_mps2, filter.obs_floor_gyro_radps), accel then gyro.
OBS_FLOOR = np.array([FilterConfig().obs_floor_accel_mps2] * 3
                     + [FilterConfig().obs_floor_gyro_radps] * 3)
# The paper model's 27-dim error (metrics.state_error) without the specific force and the
# rate: p, v, θ, s_a, s_ω, b_a, b_ω, in the nav tangent's block order.
_SHARED = np.r_[0:9, 15:27]


def paper_label(label: str) -> str:
    return label + PAPER_SUFFIX


def paper_model(config, gc: GnssCaseConfig) -> SpanSinsModel:
    """The paper model with span-mean states (:mod:`sinsd.models.paper_span`) of the study's
    sensor and origin, with the cases' process noise (``gnss.paper_q_accel``,
    ``gnss.paper_q_gyro``: a manoeuvring vehicle's specific force and rate change far faster
    than the paper's unaided defaults assume), spans of at most ``gnss.paper_max_span_s`` and
    the nav runs' sample kind."""
    return span_model(paper_params(config.model_params(), gc), gc, config.nav_sample_kind)


def span_model(params: ModelParams, gc: GnssCaseConfig, kind: str) -> SpanSinsModel:
    """The paper rows' model from its parameters: spans of at most ``gc.paper_max_span_s``,
    readings of sample kind ``kind``."""
    return SpanSinsModel(params, max_span_s=gc.paper_max_span_s, sample_kind=kind)


def paper_params(params: ModelParams, gc: GnssCaseConfig) -> ModelParams:
    return dataclasses.replace(params, q_accel=gc.paper_q_accel, q_gyro=gc.paper_q_gyro)


def paper_prior(model: SinsModel, r: Array, v: Array, q: Array, y0: Array, pos_sd, vel_sd,
                att_sd_rad, ic: InitialSigmas) -> tuple[Array, Array]:
    """The paper model's (x₀, P₀) at the given position, velocity, attitude and SDs, the
    specific force and rate from the reading ``y0`` = [accel, gyro] (vague SDs of ``ic``),
    the sensor errors at their prior (:func:`sinsd.models.paper.initial_state`)."""
    return initial_state(model, r_ned=r, v_ned=v, q=q, y0=y0, pos_sd=pos_sd, vel_sd=vel_sd,
                         att_sd_rad=att_sd_rad, accel_sd=ic.accel_sd_mps2,
                         rate_sd=ic.rate_sd_radps)


def _first_reading(u) -> Array:
    g = u.gyro[0] if u.gyro0 is None else u.gyro0
    a = u.accel[0] if u.accel0 is None else u.accel0
    return np.concatenate([a, g])


def _span(u) -> MeanSpan:
    """An epoch's samples as the paper model's input."""
    return MeanSpan(float(u.t0), float(u.t[-1]), u.t, u.gyro, u.accel)


def _paper_from_nav(model: SinsModel, x: Array, P: Array, u, ic: InitialSigmas
                    ) -> tuple[Array, Array]:
    """The paper prior at a nav estimate (x (22,), P (21, 21) in the nav tangent): position,
    velocity and attitude with the SDs of P's marginals (p and v rotated to NED), the rate and
    specific force from ``u``'s last sample, the sensor errors at their prior (carrying the
    bank's sensor-error estimate and its covariance over was tried: no faster alignment)."""
    R = quat.dcm(x[6:10])
    pos = np.sqrt(np.diagonal(R @ P[0:3, 0:3] @ R.T))
    vel = np.sqrt(np.diagonal(R @ P[3:6, 3:6] @ R.T))
    att = np.sqrt(np.diagonal(P)[6:9])
    y = np.concatenate([u.accel[-1], u.gyro[-1]])
    return paper_prior(model, x[0:3], x[3:6], x[6:10], y, pos, vel, att, ic)


def paper_errors(x: Array, P: Array, x_true_nav: Array) -> tuple[Array, Array]:
    """(e (21,), Pₑ (21, 21)): the paper estimate's error against a nav truth on the shared
    components, with its covariance J P Jᵀ restricted to them (attitude as a rotation vector,
    :func:`sinsd.study.metrics.error_map`)."""
    x, P = x[:28], P[:28, :28]  # the span-mean states, if any, are not scored
    xt = np.empty(28)
    xt[0:10] = x_true_nav[0:10]
    xt[10:16] = x[10:16]  # the specific force and rate are not scored
    xt[16:28] = x_true_nav[10:22]
    e = state_error(x, xt)[_SHARED]
    J = error_map(x[6:10])
    return e, (J @ P @ J.T)[np.ix_(_SHARED, _SHARED)]


def _offer_until(fusion: GnssFusion, fixes: tuple, nxt: int, t_close: float) -> int:
    """Offer ``fixes[nxt:]`` received before ``t_close``; returns the next index."""
    j = nxt
    while j < len(fixes) and fixes[j].t_s < t_close:
        j += 1
    fusion.offer(list(fixes[nxt:j]))
    return j


class _NavRow:
    """How :func:`_fly` runs a nav-model row: the epochs as they are, the run's prior, the
    tangent error, and the yaw bank's estimate taken over as it is by the same fusion."""

    def __init__(self, model: NavModel) -> None:
        self.model = model

    def fusion(self, filt: Filter, ar: AidedRun, gc: GnssCaseConfig) -> GnssFusion:
        return GnssFusion(self.model, filt, ar.origin, gc.aiding())

    def start(self, filt: Filter, run: NavRun, rng) -> object:
        return filt.initialize(run.x0, run.P0, rng=rng)

    @staticmethod
    def input(u):
        return u

    def errors(self, x: Array, P: Array, xt: Array) -> tuple[Array, Array]:
        return self.model.difference(x, xt), np.asarray(P)

    def take_over(self, filt: Filter, fusion: GnssFusion, x: Array, P: Array, u, ar, gc,
                  nxt: int, rng) -> tuple[object, GnssFusion]:
        fusion.filter = filt
        return filt.initialize(x, P, rng=rng), fusion


class _PaperRow(_NavRow):
    """A paper-model row: the epochs as :class:`MeanSpan`, the prior of :func:`paper_prior`,
    the errors of :func:`paper_errors`; after the nav yaw bank a fusion of its own, offered
    the fixes the bank's still held."""

    def __init__(self, model: SinsModel, nav: NavModel, ic: InitialSigmas,
                 obs_floor: Array) -> None:
        super().__init__(nav)
        self.paper, self.ic = model, ic
        self.floor = np.asarray(obs_floor, float)

    def fusion(self, filt: Filter, ar: AidedRun, gc: GnssCaseConfig) -> GnssFusion:
        m, floor = self.paper, self.floor
        return GnssFusion(m, filt, ar.origin, gc.aiding(),
                          obs_cov=lambda n: m.obs_noise_cov(n, floor_sd=floor))

    def start(self, filt: Filter, run: NavRun, rng) -> object:
        ic = self.ic
        x0, P0 = paper_prior(self.paper, run.x0[0:3], run.x0[3:6], run.x0[6:10],
                             _first_reading(run.epochs[0]), np.asarray(ic.pos_sd_m),
                             ic.vel_sd_mps, math.radians(ic.att_sd_deg), ic)
        return filt.initialize(x0, P0, rng=rng)

    @staticmethod
    def input(u):
        return _span(u)

    def errors(self, x: Array, P: Array, xt: Array) -> tuple[Array, Array]:
        return paper_errors(x, np.asarray(P), xt)

    def take_over(self, filt: Filter, fusion: GnssFusion, x: Array, P: Array, u, ar, gc,
                  nxt: int, rng) -> tuple[object, GnssFusion]:
        own = self.fusion(filt, ar, gc)
        t_end = float(u.t[-1])
        own.offer([f for f in ar.fixes[:nxt] if f.t_s - gc.delay_s > t_end])
        x0, P0 = _paper_from_nav(self.paper, x, P, u, self.ic)
        return filt.initialize(x0, P0, rng=rng), own


def fly(filt: Filter, ar: AidedRun, run_index: int, gc: GnssCaseConfig,
        rng: np.random.Generator | None, *, bank: bool = False) -> AidedResult:
    """Run ``filt`` (on the nav model) over the aided run: initialise at the prior, then per
    epoch offer the fixes that have arrived by its end plus the delay and 0.1 s (as the
    runtime waits) and let :class:`GnssFusion` predict and fuse. With ``bank`` the yaw bank
    runs first and ``filt`` starts from its most probable member once it has decided. Never
    raises for a filter failure: it is recorded, the epochs after it stay NaN."""
    return _fly(filt, ar, run_index, gc, rng, bank, _NavRow(filt.model))


def fly_paper(filt: Filter, ar: AidedRun, run_index: int, gc: GnssCaseConfig,
              rng: np.random.Generator | None, *, nav: NavModel, ic: InitialSigmas,
              obs_floor: Array, bank: bool = False) -> AidedResult:
    """:func:`fly` for a filter on the paper model: the epochs as :class:`MeanSpan` (the
    samples' mean observed once per span, each span cut at the fixes' measurement times),
    the prior of :func:`paper_prior` at the run's x₀ and ``ic``, the errors of
    :func:`paper_errors`. With ``bank`` the nav yaw bank aligns first and the paper filter
    starts from its decided estimate (:func:`_paper_from_nav`); the fixes the bank's fusion
    still held are offered to the paper filter's. The observation covariance of a mean of n
    samples is the model's, its SDs floored at ``obs_floor`` (6,)."""
    return _fly(filt, ar, run_index, gc, rng, bank, _PaperRow(filt.model, nav, ic, obs_floor))


def _fly(filt: Filter, ar: AidedRun, run_index: int, gc: GnssCaseConfig,
         rng: np.random.Generator | None, bank: bool, row: _NavRow) -> AidedResult:
    """The loop :func:`fly` and :func:`fly_paper` share (``row`` says what differs)."""
    run = ar.nav
    K = run.t.size
    nb = len(TANGENT_BLOCKS)
    res = AidedResult(run_index, np.full((K, 3), np.nan), np.full(K, np.nan),
                      np.full((K, nb), np.nan), np.full(K, np.nan), np.full(12, np.nan),
                      np.full(K - 1, np.nan))
    main = _Recorder(filt)
    # While the yaw bank aligns, the stage is the nav model's (the bank's members are nav
    # filters); the row's own takes over once the bank has decided.
    bank_f = YawBankFilter(row.model) if bank else None
    stage: _NavRow = _NavRow(row.model) if bank_f is not None else row
    active: Filter = bank_f if bank_f is not None else main
    fusion = stage.fusion(active, ar, gc)
    nxt = 0
    wait = gc.delay_s + 0.1
    k = 0
    try:
        b = stage.start(active, run, rng)
        for k in range(K):
            if k > 0:
                u = run.epochs[k - 1]
                t0 = time.perf_counter()
                nxt = _offer_until(fusion, ar.fixes, nxt, float(u.t[-1]) + wait)
                b = fusion.epoch(b, stage.input(u), rng=rng)
                if active is bank_f and bank_f.decided(b):  # type: ignore[union-attr]
                    x, P = bank_f.mean_cov(b)  # type: ignore[union-attr]
                    b, fusion = row.take_over(main, fusion, x, P, u, ar, gc, nxt, rng)
                    active, stage = main, row
                    res.decided_at_s = float(run.t[k])
                res.step_s[k - 1] = time.perf_counter() - t0
            x, P = active.mean_cov(b)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                res.failure, res.failed_at = "non-finite", k
                break
            xt = run.x_true[k]
            res.pos_err[k] = x[0:3] - xt[0:3]
            res.yaw_err[k] = math.remainder(_yaw(x[6:10]) - _yaw(xt[6:10]), 2 * math.pi)
            e, Pe = stage.errors(x, P, xt)
            try:
                n, nbk = nees_tangent(e[None], Pe[None], nb)
                res.nees[k], res.nees_blocks[k] = n[0], nbk[0]
            except np.linalg.LinAlgError:
                res.failure, res.failed_at = "non-PD", k
                break
            if k == K - 1:
                res.sensor_err = e[9:21].copy()
    except (FilterError, np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
        res.failure, res.failed_at = type(exc).__name__, k
    if res.failure is not None and res.failed_at is not None:
        res.pos_err[res.failed_at:] = np.nan
    if main.ess:
        res.ess = np.asarray(main.ess)
    c = fusion.counters
    res.fused = int(c["fused.position"])
    res.rejected = int(c["rejected.position"])
    return res



def filter_rng(seed: int, case: str, traj: str, run: int, label: str) -> np.random.Generator:
    ss = np.random.SeedSequence(entropy=[seed, key32(case_key(case, traj))],
                                spawn_key=(run, 1, key32(label)))
    return np.random.default_rng(ss)


LIN = "linearised"  # the bound's own linear estimator on each run (aided case)
UNAIDED = "unaided"  # the EKF without fixes from the prior (outage case)


@dataclass(frozen=True)
class AidedTask:
    """Every filter of a case over a chunk of one trajectory's runs (they share the runs);
    the runs are built in the worker from their seeds, so a task carries no arrays."""

    case: str
    traj: str
    specs: tuple[FilterSpec, ...]
    run_indices: tuple[int, ...]
    runs: int
    seed: int
    gc: GnssCaseConfig
    nav_params: NavParams
    rate_hz: float
    kind: str
    ic: InitialSigmas
    origin: tuple[float, float, float]
    paper: ModelParams | None = None  # the paper rows' model (None: nav rows only)
    nav_rows: bool = True


def task_run(task: AidedTask, model: NavModel, j: int) -> AidedRun:
    seeds = case_seeds(task.seed, task.case, task.traj, task.runs)
    return make_aided_run(model, task.case, task.traj, seeds[j], task.gc, rate_hz=task.rate_hz,
                          kind=task.kind, ic=task.ic, origin=task.origin)


_BOUNDS: dict[tuple, tuple[Array, Array, dict]] = {}


def _bound(task: AidedTask) -> tuple[Array, Array, dict]:
    """The case's bound in a worker, computed once per (case, trajectory, seed, runs)."""
    key = (task.case, task.traj, task.seed, task.runs, task.gc, task.nav_params)
    if key not in _BOUNDS:
        model = NavModel(task.nav_params)
        _BOUNDS.clear()
        _BOUNDS[key] = case_bound(model, task_run(task, model, 0), task.gc)
    return _BOUNDS[key]


def _truncated(run: NavRun, seconds: float) -> NavRun:
    n = int(np.searchsorted(run.t, run.t[0] + seconds + 1e-9, side="right"))
    return dataclasses.replace(run, t=run.t[:n], epochs=run.epochs[:n - 1],
                               x_true=run.x_true[:n])


def run_aided_task(task: AidedTask) -> tuple[str, str, dict[str, list[AidedResult]],
                                            dict[str, float]]:
    """Worker entry point: every filter over each run of the chunk; the aided case adds the
    row ``linearised`` (the bound's linear estimator's error on the same runs), the outage
    case the row ``unaided`` (the EKF from the prior without fixes, over the outage's
    length). Returns (case, trajectory, rows, worker CPU s per row)."""
    model = NavModel(task.nav_params)
    pm = None if task.paper is None else span_model(task.paper, task.gc, task.kind)
    bank = task.case == "align"
    rows: list[tuple[str, Filter, bool]] = []
    for s in task.specs:
        if task.nav_rows:
            rows.append((s.label, build_filter(s, model), False))
        if pm is not None:
            rows.append((paper_label(s.label), build_filter(s, pm), True))
    out: dict[str, list[AidedResult]] = {label: [] for label, _, _ in rows}
    cpu = dict.fromkeys(out, 0.0)
    with np.errstate(all="ignore"):
        for j in task.run_indices:
            ar = task_run(task, model, j)
            for label, filt, paper in rows:
                c0 = time.process_time()
                rng = filter_rng(task.seed, task.case, task.traj, j, label)
                if paper:
                    r = fly_paper(filt, ar, j, task.gc, rng, nav=model, ic=task.ic,
                                  obs_floor=OBS_FLOOR, bank=bank)
                else:
                    r = fly(filt, ar, j, task.gc, rng, bank=bank)
                out[label].append(r)
                cpu[label] += time.process_time() - c0
            if task.case == "aided":
                _, _, info = _bound(task)
                t_fix, n = fix_noise(ar, model, task.gc.delay_s)
                e = aided_linearised_errors(model, ar.nav, n, t_fix, info["steps"])
                out.setdefault(LIN, []).append(_lin_result(j, e))
            if task.case == "outage":
                un = AidedRun(ar.case, _truncated(ar.nav, task.gc.outage_s), (), ar.origin)
                out.setdefault(UNAIDED, []).append(
                    fly(build_filter(FilterSpec("ekf", "ekf"), model), un, j, task.gc, None))
    return task.case, task.traj, out, cpu


def _lin_result(j: int, e: Array) -> AidedResult:
    K = e.shape[0]
    nan = np.full(K, np.nan)
    return AidedResult(j, e, nan, np.full((K, len(TANGENT_BLOCKS)), np.nan), nan.copy(),
                       np.full(12, np.nan), np.full(K - 1, np.nan))


def fix_noise(ar: AidedRun, model: NavModel, delay_s: float) -> tuple[Array, Array]:
    """(measurement times (F,) s, the fixes' noise (F, 6): NED position and velocity minus
    the truth's at those times) of an aided run (zero lever arm)."""
    from sinsd.aiding.gnss import fix_to_ned

    p = model.params
    t = np.array([f.t_s - delay_s for f in ar.fixes])
    if t.size == 0:
        return t, np.zeros((0, 6))
    tr = trajectory(ar.nav.scenario, t, lat0_rad=p.lat0_rad, h0_m=p.h0_m)
    y = np.array([np.concatenate([fix_to_ned(f.lat_deg, f.lon_deg, f.alt_m, ar.origin),
                                  f.velocity_ned_mps]) for f in ar.fixes])
    return t, y - np.hstack([tr.r_ned, tr.v_ned])


# ------------------------------------------------------------------ the bound of a case
def case_bound(model: NavModel, ar: AidedRun, gc: GnssCaseConfig) -> tuple[Array, Array, dict]:
    """The aided bound of a case on the trajectory of ``ar``: fixes at every fix time of the
    case (none inside its outage), F at the prior-mean sensor errors (the runs' errors are
    drawn around them; F depends on them only through 1/(1 + s)), P₀ of ``ar``'s prior."""
    from sinsd.study import bounds

    t_fix, _ = fix_noise(ar, model, gc.delay_s)
    E = np.broadcast_to(model.sensor_error_mean, (ar.nav.t.size, 12))
    return bounds.aided_crb(model, [ar.nav], t_fix, gc.R(), errors=E)


# ------------------------------------------------------------------ the study's driver
@dataclass
class CaseResult:
    """One case on one trajectory: epoch times, the bound (aided and outage cases), every
    row's runs and the worker CPU per row."""

    case: str
    traj: str
    t: Array
    crb3: Array | None
    crb_h: Array | None
    crb_final_cov: Array | None
    rows: dict[str, list[AidedResult]] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)


def gnss_tasks(config, specs: list[FilterSpec]) -> list[AidedTask]:
    """The tasks of every case × trajectory (``config`` a
    :class:`~sinsd.study.config.StudyConfig`), with paper rows when ``gnss.models`` has
    ``"paper"``."""
    gc = config.gnss
    runs = gc.runs or config.runs
    origin = (config.lat_deg, config.lon_deg, config.h_m)
    paper = (paper_params(config.model_params(), gc) if "paper" in gc.models else None)
    # Chunks of at most 10 runs, and at least four per case and trajectory when the runs
    # allow (so a small study keeps two workers busy); the numbers do not depend on it.
    size = max(1, min(10, -(-runs // 4)))
    out = []
    for case in gc.cases:
        for traj in gc.trajectories:
            for lo in range(0, runs, size):
                out.append(AidedTask(case, traj, tuple(specs),
                                     tuple(range(lo, min(lo + size, runs))), runs,
                                     config.seed, gc, config.nav_params(),
                                     config.nav_rate_hz, config.nav_sample_kind, config.ic,
                                     origin, paper, "nav" in gc.models))
    return out


def run_gnss(config, specs: list[FilterSpec], *, workers: int = 2,
             progress: bool = False, engine=None, scheduler: str | None = None,
             shared: bool = True) -> dict[tuple[str, str], CaseResult]:
    """Run every GNSS case (``config.gnss.cases``) on its trajectories with every filter of
    ``specs`` that runs the nav model, on the study's Dask engine
    (:class:`sinsd.study.engine.Engine`): ``engine`` if given (left open), else the cluster
    at ``scheduler``, else a local cluster of ``workers`` processes (this process's shared
    one unless ``shared=False``). The bounds are computed in the parent while the workers
    run. Each task builds its runs from their seeds, so the numbers do not depend on the
    workers, the chunking or the cluster."""
    from sinsd.study.engine import engine_for
    from sinsd.study.study import PRELOAD

    if workers < 1:
        raise ValueError("workers must be >= 1")
    tasks = gnss_tasks(config, specs)
    model = NavModel(config.nav_params())
    gc = config.gnss
    results: dict[tuple[str, str], CaseResult] = {}
    with engine_for(engine, scheduler=scheduler, workers=workers, shared=shared,
                    progress=progress, preload=PRELOAD) as eng:
        total = sum(len(t.run_indices) * len(t.specs) for t in tasks)
        done = eng.run(run_aided_task, tasks, total=total, desc="gnss",
                          units=lambda t, _: len(t.run_indices) * len(t.specs),
                          progress=progress)
        for case in gc.cases:
            for traj in gc.trajectories:
                t0 = tasks[[(t.case, t.traj) for t in tasks].index((case, traj))]
                ar = task_run(t0, model, 0)
                crb3 = crb_h = cov = None
                if case != "align":
                    crb3, crb_h, info = case_bound(model, ar, gc)
                    cov = info["final_cov"]
                results[(case, traj)] = CaseResult(case, traj, ar.nav.t, crb3, crb_h, cov)
        for _, (case, traj, rows, cpu) in done:
            r = results[(case, traj)]
            for label, rs in rows.items():
                r.rows.setdefault(label, []).extend(rs)
                r.cpu_s[label] = r.cpu_s.get(label, 0.0) + cpu.get(label, 0.0)
    for r in results.values():
        for label in r.rows:
            r.rows[label].sort(key=lambda x: x.run)
    return results


# ------------------------------------------------------------------ ``sinsd sweep``'s GNSS cells
def sweep_case(config, gnss) -> GnssCaseConfig:
    """The ``aided`` case's settings for a sweep cell: the study's ``[gnss]`` settings with
    the cell's fix rate (``gnss.rate_hz``, None = the study's ``gnss.rate_hz``) over the
    cell's ``duration_s`` (``config`` a :class:`~sinsd.study.config.StudyConfig`, ``gnss`` a
    :class:`~sinsd.study.sweep_gnss.GnssCell`)."""
    rate = config.gnss.rate_hz if gnss.rate_hz is None else float(gnss.rate_hz)
    return dataclasses.replace(config.gnss, cases=(), rate_hz=rate,
                               aided_s=float(config.duration_s), runs=None)


def sweep_run(model: NavModel, config, gnss, scenario: str, j: int) -> AidedRun:
    """Run j of a sweep cell with GNSS: the ``aided`` case on trajectory ``scenario`` from the
    sweep's seed of run j, ``SeedSequence([seed, crc32(scenario)], spawn_key=(j,))``, so its
    nav run (first child) is the one the cell with ``gnss=off`` draws, and the fixes come from
    the second child. With ``gnss.outage_s`` > 0 the fixes measured at t ≥ T − outage_s
    (T = ``duration_s``) are dropped: one outage ending at the end of the run. The fixes
    before it are those of the same cell without an outage (the simulator draws the noise of
    every fix, so the outage's length does not shift the stream)."""
    gc = sweep_case(config, gnss)
    ss = np.random.SeedSequence([config.seed, key32(scenario)], spawn_key=(j,))
    ar = make_aided_run(model, "aided", scenario, ss, gc, rate_hz=config.nav_rate_hz,
                        kind=config.nav_sample_kind, ic=config.ic,
                        origin=(config.lat_deg, config.lon_deg, config.h_m))
    if gnss.outage_s > 0:
        t_out = float(config.duration_s) - float(gnss.outage_s)
        ar = dataclasses.replace(ar, fixes=tuple(f for f in ar.fixes
                                                 if f.t_s - gc.delay_s < t_out))
    return ar


def _run_result(r: AidedResult):
    """An aided run as the sweep's :class:`~sinsd.study.runner.RunResult`: the NED position
    error, the 21-dim NEES, the epoch times (fusion included); ``pos_err_any`` is the position
    error itself (NaN after a failure), ``repairs`` 0 (the fusion does not count them)."""
    from sinsd.study.runner import RunResult

    return RunResult(r.run, r.pos_err, r.nees, r.nees_blocks, r.step_s, failure=r.failure,
                     failed_at=r.failed_at, repairs=0, pos_err_any=r.pos_err.copy(),
                     ess=r.ess)


def run_sweep_chunk(config, gnss, specs: tuple[FilterSpec, ...], scenario: str,
                    run_indices: tuple[int, ...]) -> dict[str, list]:
    """``sinsd sweep``'s runner for a cell with ``gnss=on``: every filter of ``specs`` over
    runs ``run_indices`` of :func:`sweep_run` (each run built once and shared by the
    filters), fused by :func:`fly`; a particle filter's generator is the sweep's, the study's
    :func:`sinsd.study.runner.filter_rng` of (scenario, j, ``"<label>/nav"``). Returns
    {row label: [RunResult, ...]} in the order of ``run_indices``."""
    from sinsd.study.runner import filter_rng as study_filter_rng
    from sinsd.study.runner import nav_label

    model = NavModel(config.nav_params())
    gc = sweep_case(config, gnss)
    filters = {s.label: build_filter(s, model) for s in specs}
    out: dict[str, list] = {s.label: [] for s in specs}
    with np.errstate(all="ignore"):
        for j in run_indices:
            ar = sweep_run(model, config, gnss, scenario, j)
            for s in specs:
                rng = study_filter_rng(config, scenario, j, nav_label(s.label))
                out[s.label].append(_run_result(fly(filters[s.label], ar, j, gc, rng)))
    return out


def sweep_bound(config, gnss, scenario: str) -> tuple[float, float]:
    """(the aided Cramér–Rao bound of the 3-D position at the last epoch (m), the time of
    that epoch (s)) of a sweep cell with GNSS: :func:`case_bound` on run 0's trajectory with
    run 0's fix times (the outage's fixes removed, so the bound grows through it)."""
    model = NavModel(config.nav_params())
    ar = sweep_run(model, config, gnss, scenario, 0)
    crb3, _, _ = case_bound(model, ar, sweep_case(config, gnss))
    return float(crb3[-1]), float(ar.nav.t[-1])
