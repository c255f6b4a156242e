"""The study's GNSS-aided cases on the nav model (docs/study.md, "GNSS-aided cases").

Three cases, each on a nav run of :mod:`sinsd.sim.navrun` (the paper's sensor tables, IMU at
``nav_rate_hz``) with fixes of :class:`sinsd.sim.gnss.GnssSim` fused by the runtime's own
:class:`sinsd.aiding.fusion.GnssFusion` (each fix at its measurement time inside the epoch):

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
from sinsd.filters import Filter, FilterError
from sinsd.models.nav import TANGENT_BLOCKS, NavModel, NavParams
from sinsd.sim.gnss import GnssSim
from sinsd.sim.navrun import NavRun, make_nav_run
from sinsd.sim.scenario import InitialSigmas
from sinsd.sim.truth import trajectory
from sinsd.study.bounds import aided_linearised_errors
from sinsd.study.config import GnssCaseConfig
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


def fly(filt: Filter, ar: AidedRun, run_index: int, gc: GnssCaseConfig,
        rng: np.random.Generator | None, *, bank: bool = False) -> AidedResult:
    """Run ``filt`` over the aided run: initialise at the prior, then per epoch offer the
    fixes that have arrived by its end plus the delay and 0.1 s (as the runtime waits) and
    let :class:`GnssFusion` predict and fuse. With ``bank`` the yaw bank runs first and
    ``filt`` starts from its most probable member once it has decided. Never raises for a
    filter failure: it is recorded, the epochs after it stay NaN."""
    run = ar.nav
    model: NavModel = filt.model
    K = run.t.size
    nb = len(TANGENT_BLOCKS)
    res = AidedResult(run_index, np.full((K, 3), np.nan), np.full(K, np.nan),
                      np.full((K, nb), np.nan), np.full(K, np.nan), np.full(12, np.nan),
                      np.full(K - 1, np.nan))
    main = _Recorder(filt)
    active: Filter = YawBankFilter(model) if bank else main
    fusion = GnssFusion(model, active, ar.origin, gc.aiding())
    fixes, nxt = ar.fixes, 0
    wait = gc.delay_s + 0.1
    k = 0
    try:
        b = active.initialize(run.x0, run.P0, rng=rng)
        for k in range(K):
            if k > 0:
                u = run.epochs[k - 1]
                t0 = time.perf_counter()
                t_close = float(u.t[-1]) + wait
                j = nxt
                while j < len(fixes) and fixes[j].t_s < t_close:
                    j += 1
                fusion.offer(list(fixes[nxt:j]))
                nxt = j
                b = fusion.epoch(b, u, rng=rng)
                if bank and isinstance(active, YawBankFilter) and active.decided(b):
                    x, P = active.mean_cov(b)
                    active = main
                    fusion.filter = main
                    b = main.initialize(x, P, rng=rng)
                    res.decided_at_s = float(run.t[k])
                res.step_s[k - 1] = time.perf_counter() - t0
            x, P = active.mean_cov(b)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                res.failure, res.failed_at = "non-finite", k
                break
            xt = run.x_true[k]
            res.pos_err[k] = x[0:3] - xt[0:3]
            res.yaw_err[k] = math.remainder(_yaw(x[6:10]) - _yaw(xt[6:10]), 2 * math.pi)
            e = model.difference(x, xt)
            try:
                n, nbk = nees_tangent(e[None], np.asarray(P)[None], nb)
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
    filters = {s.label: build_filter(s, model) for s in task.specs}
    out: dict[str, list[AidedResult]] = {s.label: [] for s in task.specs}
    cpu = dict.fromkeys(out, 0.0)
    with np.errstate(all="ignore"):
        for j in task.run_indices:
            ar = task_run(task, model, j)
            for s in task.specs:
                c0 = time.process_time()
                rng = filter_rng(task.seed, task.case, task.traj, j, s.label)
                out[s.label].append(fly(filters[s.label], ar, j, task.gc, rng,
                                        bank=task.case == "align"))
                cpu[s.label] += time.process_time() - c0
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
    """The tasks of every case × trajectory, chunks of at most 10 runs (``config`` a
    :class:`~sinsd.study.config.StudyConfig`)."""
    gc = config.gnss
    runs = gc.runs or config.runs
    origin = (config.lat_deg, config.lon_deg, config.h_m)
    out = []
    for case in gc.cases:
        for traj in gc.trajectories:
            for lo in range(0, runs, 10):
                out.append(AidedTask(case, traj, tuple(specs),
                                     tuple(range(lo, min(lo + 10, runs))), runs, config.seed,
                                     gc, config.nav_params(), config.nav_rate_hz,
                                     config.nav_sample_kind, config.ic, origin))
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
