"""Filters over Monte Carlo runs: seeds, filter specs, failure detection, worker tasks.

Seeds: run j of scenario s comes from ``SeedSequence([seed, crc32(s)]).spawn(runs)[j]``;
that child spawns (truth/noise, filter) streams. A particle filter's generator for run j is
keyed by its label, so results do not depend on which worker ran which run, nor on which
other filters or scenarios were selected. Worker functions are module-level (spawn-safe).

The nav model's runs (:mod:`sinsd.sim.navrun`) come from the same run seeds; its rows are
labelled ``<label>/nav`` (:func:`nav_label`) and one task runs every nav filter over a chunk
of runs, so the filters of a run share its :class:`~sinsd.models.nav.ImuEpoch` objects and
the increments memoised on them.
"""

from __future__ import annotations

import functools
import time
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.filters import Filter, filter_entry, make_filter
from sinsd.models.nav import TANGENT_BLOCKS, ImuEpoch, NavModel, NavParams
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.sim.navrun import NavRun, make_nav_run
from sinsd.sim.scenario import MonteCarloRun, make_run
from sinsd.study.config import StudyConfig
from sinsd.study.metrics import state_error

Array = NDArray[np.float64]

# 27-dim error blocks (attitude as a rotation vector), for the per-block NEES breakdown.
ERROR_BLOCKS: dict[str, slice] = {
    "r": slice(0, 3), "v": slice(3, 6), "att": slice(6, 9), "a": slice(9, 12),
    "w": slice(12, 15), "s_a": slice(15, 18), "s_w": slice(18, 21), "b_a": slice(21, 24),
    "b_w": slice(24, 27),
}


def key32(text: str) -> int:
    """Stable 32-bit key of a name (for seed derivation)."""
    return zlib.crc32(text.encode())


# ------------------------------------------------------------------ filter specs
@dataclass(frozen=True)
class FilterSpec:
    """A row of the study: a registered filter and, for particle filters, its N."""

    label: str  # "ekf", "pf@100"
    name: str
    particles: int | None = None


def resolve_filters(names: tuple[str, ...], config_particles: dict[str, tuple[int, ...]],
                    particles_override: tuple[int, ...] | None) -> list[FilterSpec]:
    """Study rows for ``names``: one per Kalman filter, one per N for a filter that takes
    ``particles`` (N from ``particles_override``, else ``config_particles[name]``, else the
    registry's default). An unregistered name raises ``ValueError`` naming the kinds."""
    specs: list[FilterSpec] = []
    for name in names:
        entry = filter_entry(name)
        if not entry.takes("particles"):
            specs.append(FilterSpec(name, name))
            continue
        counts = particles_override or config_particles.get(name) or (entry.default_particles,)
        specs.extend(FilterSpec(f"{name}@{n}", name, int(n)) for n in counts)
    return specs


def nav_label(label: str) -> str:
    """The study row of filter row ``label`` run on the nav model: ``"ekf/nav"``."""
    return f"{label}{NAV_SUFFIX}"


NAV_SUFFIX = "/nav"


def build_filter(spec: FilterSpec, model: SinsModel | NavModel) -> Filter:
    """The filter of ``spec`` from the registry (``particles`` = the row's N)."""
    return make_filter(spec.name, model, particles=spec.particles)


# ------------------------------------------------------------------ runs and seeds
def run_seeds(config: StudyConfig, scenario: str) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence([config.seed, key32(scenario)]).spawn(config.runs)


def make_runs(config: StudyConfig, model: SinsModel, scenario: str) -> list[MonteCarloRun]:
    """The scenario's runs; every filter and the baseline get these same objects (CRN)."""
    out = []
    for ss in run_seeds(config, scenario):
        sim_ss = ss.spawn(1)[0]
        out.append(make_run(model, scenario, np.random.default_rng(sim_ss),
                            duration_s=config.duration_s, rate_hz=config.rate_hz,
                            ic=config.ic))
    return out


def filter_rng(config: StudyConfig, scenario: str, run: int, label: str
               ) -> np.random.Generator:
    ss = np.random.SeedSequence(entropy=[config.seed, key32(scenario)],
                                spawn_key=(run, 1, key32(label)))
    return np.random.default_rng(ss)


# ------------------------------------------------------------------ one run
@dataclass
class RunResult:
    """What one filter produced on one run. Arrays cover epochs 0..K−1; after a failure the
    remaining epochs are NaN."""

    run: int
    pos_err: Array  # (K, 3) estimate − truth, m
    nees: Array  # (K,) 27-dim NEES
    nees_blocks: Array  # (K, 9) NEES of each ERROR_BLOCKS block
    step_s: Array  # (K−1,) wall time of each predict+update, s
    failure: str | None = None  # "FilterError", "non-finite", "non-PD", "divergence"
    failed_at: int | None = None  # epoch index
    repairs: int = 0
    # Position error at every epoch with a finite estimate, whether or not the run later
    # counts as failed: a collapsed particle filter still has an estimate worth scoring.
    pos_err_any: Array | None = None
    ess: Array | None = None  # particle filters: ESS before resampling at each step


def nees_batch(X: Array, P: Array, X_true: Array) -> tuple[Array, Array]:
    """27-dim NEES and per-block NEES for K epochs at once: ``(K,)``, ``(K, 9)``.

    Same definition as :func:`sinsd.study.metrics.nees` (attitude as a rotation vector,
    computed on the correlation matrix for conditioning). Raises LinAlgError if any J P Jᵀ
    is not positive definite.
    """
    K = X.shape[0]
    J = np.zeros((K, 27, 28))
    J[:, :6, :6] = np.eye(6)
    J[:, 6:9, 6:10] = 2.0 * np.swapaxes(quat.xi_matrix(X[:, 6:10]), -1, -2)
    J[:, 9:, 10:] = np.eye(18)
    e = state_error(X, X_true)
    Pe = J @ P @ np.swapaxes(J, -1, -2)
    d2 = np.diagonal(Pe, axis1=-2, axis2=-1)
    if not np.all(d2 > 0):
        raise np.linalg.LinAlgError("non-positive variance")
    d = np.sqrt(d2)
    C = Pe / (d[:, :, None] * d[:, None, :])
    z = e / d
    L = np.linalg.cholesky(C)
    w = np.linalg.solve(L, z[..., None])[..., 0]
    idx = np.arange(27).reshape(9, 3)
    Cb = C[:, idx[:, :, None], idx[:, None, :]]  # (K, 9, 3, 3)
    Lb = np.linalg.cholesky(Cb)
    wb = np.linalg.solve(Lb, z.reshape(K, 9, 3, 1))[..., 0]
    return np.sum(w * w, axis=-1), np.sum(wb * wb, axis=-1)


def _first_non_pd(X: Array, P: Array, X_true: Array) -> int:
    for k in range(X.shape[0]):
        try:
            nees_batch(X[k:k + 1], P[k:k + 1], X_true[k:k + 1])
        except np.linalg.LinAlgError:
            return k
    return X.shape[0]


def run_filter(filt, run: MonteCarloRun, run_index: int, config: StudyConfig,
               rng: np.random.Generator | None) -> RunResult:
    """Run ``filt`` over ``run`` (update at t0, then step per epoch); never raises for a
    filter failure — it is recorded in the result. Epochs after a failure stay NaN."""
    from sinsd.filters import FilterError

    K = run.t.size
    res = RunResult(run_index, np.full((K, 3), np.nan), np.full(K, np.nan),
                    np.full((K, len(ERROR_BLOCKS)), np.nan), np.full(K - 1, np.nan))
    Xs = np.empty((K, run.x0.size))
    Ps = np.empty((K, run.x0.size, run.x0.size))
    n_ok = 0  # epochs with a finite estimate
    k = 0
    ess = np.full(K, np.nan)
    try:
        b = filt.initialize(run.x0, run.P0, rng=rng)
        b, d = filt.update(b, run.y[0], run.R, rng=rng)
        res.repairs += sum(d.repairs.values())
        for k in range(K):
            if k > 0:
                t0 = time.perf_counter()
                b, d = filt.step(b, float(run.t[k] - run.t[k - 1]), run.y[k], run.R, rng=rng)
                res.step_s[k - 1] = time.perf_counter() - t0
                res.repairs += sum(d.repairs.values())
            if d.ess is not None:
                ess[k] = d.ess
            x, P = filt.mean_cov(b)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                res.failure, res.failed_at = "non-finite", k
                break
            Xs[k], Ps[k] = x, P
            n_ok = k + 1
    except (FilterError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        res.failure, res.failed_at = type(e).__name__, k
    if np.any(np.isfinite(ess)):
        res.ess = ess
    if n_ok == 0:
        return res
    res.pos_err_any = np.full((K, 3), np.nan)
    res.pos_err_any[:n_ok] = Xs[:n_ok, :3] - run.x_true[:n_ok, :3]
    X, P, T = Xs[:n_ok], Ps[:n_ok], run.x_true[:n_ok]
    try:
        n, nb = nees_batch(X, P, T)
    except np.linalg.LinAlgError:
        n_ok = _first_non_pd(X, P, T)
        res.failure, res.failed_at = "non-PD", n_ok
        if n_ok == 0:
            return res
        X, P, T = X[:n_ok], P[:n_ok], T[:n_ok]
        n, nb = nees_batch(X, P, T)
    err = X[:, :3] - T[:, :3]
    bad = (n > config.divergence_nees) | ~np.isfinite(n) | \
        (np.linalg.norm(err, axis=-1) > config.divergence_pos_m)
    if np.any(bad):
        n_ok = int(np.argmax(bad))
        res.failure, res.failed_at = "divergence", n_ok
    res.pos_err[:n_ok], res.nees[:n_ok], res.nees_blocks[:n_ok] = \
        err[:n_ok], n[:n_ok], nb[:n_ok]
    return res


# ------------------------------------------------------------------ worker task
@dataclass(frozen=True)
class FilterTask:
    config: StudyConfig
    spec: FilterSpec
    scenario: str
    run_indices: tuple[int, ...]
    runs: tuple[MonteCarloRun, ...]


@functools.lru_cache(maxsize=8)
def _model(params: ModelParams) -> SinsModel:
    return SinsModel(params)


def run_task(task: FilterTask) -> tuple[str, str, list[RunResult], float]:
    """Worker entry point: one filter over a chunk of one scenario's runs; also returns the
    CPU seconds it used (so contention on a shared host can be told from cost)."""
    cpu0 = time.process_time()
    model = _model(task.config.model_params())
    filt = build_filter(task.spec, model)
    out = []
    with np.errstate(all="ignore"):
        for j, run in zip(task.run_indices, task.runs, strict=True):
            rng = filter_rng(task.config, task.scenario, j, task.spec.label)
            out.append(run_filter(filt, run, j, task.config, rng))
    return task.scenario, task.spec.label, out, time.process_time() - cpu0



# ------------------------------------------------------------------ the nav model
def make_nav_runs(config: StudyConfig, model: NavModel, scenario: str) -> list[NavRun]:
    """The scenario's nav runs, from the same run seeds as the paper model's (so run j of
    both draws the same sensor errors)."""
    return [make_nav_run(model, scenario, np.random.default_rng(ss.spawn(1)[0]),
                         duration_s=config.duration_s, rate_hz=config.nav_rate_hz,
                         kind=config.nav_sample_kind, ic=config.ic)
            for ss in run_seeds(config, scenario)]


def nees_tangent(E: Array, P: Array, blocks: int = len(TANGENT_BLOCKS)
                 ) -> tuple[Array, Array]:
    """NEES eᵀ P⁻¹ e of tangent errors ``E`` (K, n) with covariances ``P`` (K, n, n), and of
    its ``blocks`` consecutive equal blocks: ``(K,)``, ``(K, blocks)``. Computed on the
    correlation matrix for conditioning; raises LinAlgError if a P is not positive definite."""
    K, n = E.shape
    d2 = np.diagonal(P, axis1=-2, axis2=-1)
    if not np.all(d2 > 0):
        raise np.linalg.LinAlgError("non-positive variance")
    d = np.sqrt(d2)
    C = P / (d[:, :, None] * d[:, None, :])
    z = E / d
    w = np.linalg.solve(np.linalg.cholesky(C), z[..., None])[..., 0]
    m = n // blocks
    idx = np.arange(n).reshape(blocks, m)
    Lb = np.linalg.cholesky(C[:, idx[:, :, None], idx[:, None, :]])
    wb = np.linalg.solve(Lb, z.reshape(K, blocks, m, 1))[..., 0]
    return np.sum(w * w, axis=-1), np.sum(wb * wb, axis=-1)


def run_nav_filter(filt: Filter, run: NavRun, run_index: int, config: StudyConfig,
                   rng: np.random.Generator | None) -> RunResult:
    """Run ``filt`` over a nav run: the prior at t = 0, then one predict per epoch with the
    epoch's samples as ``u`` (the model has no observation of its own). Failures are recorded
    as in :func:`run_filter`; NEES on the 21-dim tangent error x̂ ⊖ x."""
    from sinsd.filters import FilterError

    model = filt.model
    K = run.t.size
    nb = len(TANGENT_BLOCKS)
    res = RunResult(run_index, np.full((K, 3), np.nan), np.full(K, np.nan),
                    np.full((K, nb), np.nan), np.full(K - 1, np.nan))
    Xs = np.empty((K, run.x0.size))
    Ps = np.empty((K, model.dim, model.dim))
    n_ok, k = 0, 0
    y0, R0 = np.zeros(0), np.zeros((0, 0))
    try:
        b = filt.initialize(run.x0, run.P0, rng=rng)
        for k in range(K):
            if k > 0:
                u = run.epochs[k - 1]
                t0 = time.perf_counter()
                b, d = filt.step(b, u.duration, y0, R0, u=u, rng=rng)
                res.step_s[k - 1] = time.perf_counter() - t0
                res.repairs += sum(d.repairs.values())
            x, P = filt.mean_cov(b)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                res.failure, res.failed_at = "non-finite", k
                break
            Xs[k], Ps[k] = x, P
            n_ok = k + 1
    except (FilterError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        res.failure, res.failed_at = type(e).__name__, k
    if n_ok == 0:
        return res
    res.pos_err_any = np.full((K, 3), np.nan)
    res.pos_err_any[:n_ok] = Xs[:n_ok, :3] - run.x_true[:n_ok, :3]
    E = model.difference(Xs[:n_ok], run.x_true[:n_ok])
    P = Ps[:n_ok]
    try:
        n, nbk = nees_tangent(E, P, nb)
    except np.linalg.LinAlgError:
        good = 0
        for j in range(n_ok):
            try:
                nees_tangent(E[j:j + 1], P[j:j + 1], nb)
            except np.linalg.LinAlgError:
                break
            good = j + 1
        n_ok = good
        res.failure, res.failed_at = "non-PD", n_ok
        if n_ok == 0:
            return res
        E, P = E[:n_ok], P[:n_ok]
        n, nbk = nees_tangent(E, P, nb)
    err = Xs[:n_ok, :3] - run.x_true[:n_ok, :3]  # NED (E's ρ_p is body-frame)
    bad = (n > config.divergence_nees) | ~np.isfinite(n) | \
        (np.linalg.norm(err, axis=-1) > config.divergence_pos_m)
    if np.any(bad):
        n_ok = int(np.argmax(bad))
        res.failure, res.failed_at = "divergence", n_ok
    res.pos_err[:n_ok], res.nees[:n_ok], res.nees_blocks[:n_ok] = \
        err[:n_ok], n[:n_ok], nbk[:n_ok]
    return res


def nav_input_refusal(spec: FilterSpec, model: NavModel) -> str | None:
    """Why filter ``spec`` cannot run the nav model, or None if it can: it is built on the
    model and asked for one predict over a two-sample epoch with ``u``, as the study will."""
    try:
        filt = build_filter(spec, model)
        x, P = model.initial_belief(r_ned=np.zeros(3), v_ned=np.zeros(3),
                                    q=np.array([1.0, 0.0, 0.0, 0.0]), pos_sd=1.0,
                                    vel_sd=0.1, att_sd_rad=0.01)
        rng = np.random.default_rng(0)
        g = np.zeros((2, 3))
        a = np.tile([0.0, 0.0, -9.8], (2, 1))
        u = ImuEpoch(np.array([0.005, 0.01]), g, a, 0.0)
        filt.predict(filt.initialize(x, P, rng=rng), u.duration, u=u, rng=rng)
    except (TypeError, ValueError, NotImplementedError) as e:
        return (f"filter {spec.name!r} does not run the nav model yet (building it on the "
                f"model and one predict with an ImuEpoch input raised "
                f"{type(e).__name__}: {str(e).strip()})")
    return None


@dataclass(frozen=True)
class NavTask:
    """Every nav filter over a chunk of one scenario's nav runs."""

    config: StudyConfig
    specs: tuple[FilterSpec, ...]
    scenario: str
    run_indices: tuple[int, ...]
    runs: tuple[NavRun, ...]


@functools.lru_cache(maxsize=8)
def _nav_model(params: NavParams) -> NavModel:
    return NavModel(params)


def run_nav_task(task: NavTask) -> tuple[str, dict[str, list[RunResult]], dict[str, float]]:
    """Worker entry point for the nav model: for each run of the chunk, each filter in turn
    (they share the run's epochs); returns per-row results and worker CPU seconds."""
    model = _nav_model(task.config.nav_params())
    filters = {s.label: build_filter(s, model) for s in task.specs}
    out: dict[str, list[RunResult]] = {nav_label(s.label): [] for s in task.specs}
    cpu = dict.fromkeys(out, 0.0)
    with np.errstate(all="ignore"):
        for j, run in zip(task.run_indices, task.runs, strict=True):
            for s in task.specs:
                row = nav_label(s.label)
                c0 = time.process_time()
                rng = filter_rng(task.config, task.scenario, j, row)
                out[row].append(run_nav_filter(filters[s.label], run, j, task.config, rng))
                cpu[row] += time.process_time() - c0
    return task.scenario, out, cpu
