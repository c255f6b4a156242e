"""Particle filters: resampling, the registry's options, the MPF's exactness on affine
models, both filters on the 28-state model (statistical comparisons: tests/stats)."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import FILTERS, MPF, PF, make_filter
from sinsd.filters.resampling import (
    RESAMPLERS,
    effective_sample_size,
    normalize_log_weights,
    residual,
    roughen,
)
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import make_run
from sinsd.state import Q
from sinsd.study.metrics import nees
from tests.filters.affine import PART, R2, AffineModel, affine_observations

SCHEMES = sorted(RESAMPLERS)


# ------------------------------------------------------------------ resampling
@pytest.mark.parametrize("scheme", SCHEMES)
def test_offspring_counts_unbiased(scheme: str) -> None:
    rng = np.random.default_rng(7)
    n, reps = 40, 4000
    w = rng.dirichlet(np.full(n, 0.4))
    w[5] = 0.0
    w /= w.sum()
    counts = np.zeros((reps, n))
    for r in range(reps):
        idx = RESAMPLERS[scheme](w, rng)
        assert idx.shape == (n,)
        counts[r] = np.bincount(idx, minlength=n)
    assert np.all(counts.sum(axis=1) == n)
    assert np.all(counts[:, 5] == 0)  # a zero weight is never drawn
    nw = n * w
    frac = nw - np.floor(nw)
    # Multinomial variance bounds the others; floor/ceil schemes have f(1 − f).
    var = np.maximum(nw * (1 - w), frac * (1 - frac))
    pos = w > 0
    z = (counts.mean(axis=0)[pos] - nw[pos]) / np.sqrt(var[pos] / reps)
    assert np.max(np.abs(z)) < 4.0, (scheme, np.max(np.abs(z)))


class _MaxUniform:
    """A generator whose uniforms are the largest double below 1 (worst case for rounding)."""

    def random(self, size=None):
        u = np.nextafter(1.0, 0.0)
        return u if size is None else np.full(size, u)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_resampling_edges(scheme: str) -> None:
    f = RESAMPLERS[scheme]
    rng = np.random.default_rng(3)
    n = 10
    one = np.zeros(n)
    one[3] = 1.0
    assert np.all(f(one, rng) == 3)
    tiny = np.full(n, 1e-300)
    tiny[0] = 1.0
    tiny[-1] = 5e-324  # a denormal
    tiny /= tiny.sum()
    assert np.all(f(tiny, rng) == 0)
    for scale in (1 - 4e-16, 1 + 4e-16):
        w = np.full(n, scale / n)
        idx = f(w, rng)
        assert idx.min() >= 0 and idx.max() < n
        if scheme != "multinomial":
            assert np.all(np.bincount(idx, minlength=n) == 1)
    # Σw < 1 by rounding and a trailing zero weight: u at the top must not pick index n−1.
    w = np.full(n, 0.1 - 1e-17)
    w[-1] = 0.0
    w[:-1] /= w[:-1].sum() * (1 + 1e-15)
    idx = f(w, _MaxUniform())  # type: ignore[arg-type]
    assert idx.max() < n - 1


def test_residual_uses_n_w_minus_floor() -> None:
    w = np.array([0.5, 0.25, 0.25])
    idx = residual(w, np.random.default_rng(0))  # N·w = [1.5, .75, .75]: 1 copy + 2 drawn
    c = np.bincount(idx, minlength=3)
    assert c.sum() == 3 and c[0] >= 1
    w = np.array([0.5, 0.25, 0.25, 0.0])
    assert np.all(np.bincount(residual(w, np.random.default_rng(0)), minlength=4)
                  == [2, 1, 1, 0])


def test_log_weights_and_roughening() -> None:
    _, w = normalize_log_weights(np.array([-1e4, -1e4 - np.log(3.0), -np.inf]))
    np.testing.assert_allclose(w, [0.75, 0.25, 0.0], rtol=1e-12)
    assert effective_sample_size(w) == pytest.approx(1 / (0.75**2 + 0.25**2))
    with pytest.raises(ValueError):
        normalize_log_weights(np.full(3, -np.inf))
    X = np.random.default_rng(0).standard_normal((1000, 2))
    Y = roughen(X, np.random.default_rng(1), 0.2)
    sd = 0.2 * (X.max(0) - X.min(0)) * 1000 ** (-1 / 2)
    np.testing.assert_allclose((Y - X).std(0), sd, rtol=0.1)


# ------------------------------------------------------------------ registry
def test_registry_and_options() -> None:
    m = SinsModel()
    assert FILTERS["pf"] is PF and FILTERS["mpf"] is MPF
    f = make_filter("pf", m, particles=123, resampling="residual", roughening=0.1)
    assert isinstance(f, PF) and f.particles == 123 and f.resampling == "residual"
    assert make_filter("mpf", m).particles == 100
    with pytest.raises(ValueError, match="particles: filter 'sckf' does not take it"):
        make_filter("sckf", m, particles=5)
    with pytest.raises(ValueError, match="mpf"):
        make_filter("nope", m)
    with pytest.raises(ValueError, match="systematic"):
        make_filter("pf", m, resampling="bogus")
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="particles"):
            make_filter("pf", m, particles=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="roughening"):
        make_filter("mpf", m, roughening=-1.0)
    with pytest.raises(ValueError, match="rng"):
        make_filter("pf", m).initialize(np.zeros(28), np.eye(28))


# ------------------------------------------------------------------ MPF on affine models
def test_mpf_with_trivial_nonlinear_part_equals_kf() -> None:
    model = AffineModel(coupled=False)
    x0 = np.array([0.7, 0.0, 1.0, -0.5])
    P0 = np.zeros((4, 4))
    P0[1:, 1:] = np.array([[1.0, 0.2, 0.0], [0.2, 0.5, 0.1], [0.0, 0.1, 0.3]])
    ys = affine_observations(model, x0, 20, np.random.default_rng(5))
    f = MPF(model, particles=20, partition=PART, roughening=0.0)
    g = np.random.default_rng(1)
    b = f.initialize(x0, P0, rng=g)
    xn, xl, Pl = x0[0], x0[1:], P0[1:, 1:]
    Qd = model.Gl @ model.Gl.T
    sign = np.array([1.0, -1.0])
    for yk in ys:
        b, d = f.step(b, 1.0, yk, R2, rng=g)
        # Reference: a KF on xˡ with the known input b(xⁿ) and observation offset c(xⁿ).
        xl = model.Fl @ xl + np.cos(xn) * model.bvec
        Pl = model.Fl @ Pl @ model.Fl.T + Qd
        xn = xn + 0.3 * np.sin(xn)
        S = model.H @ Pl @ model.H.T + R2
        K = np.linalg.solve(S, model.H @ Pl).T
        xl = xl + K @ (yk - model.H @ xl - 0.7 * np.sin(xn) * sign)
        Pl = Pl - K @ S @ K.T
        assert d.ess == pytest.approx(20.0)
        np.testing.assert_allclose(b.mean[0], xn, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.cov[0], 0.0, atol=1e-12)
        np.testing.assert_allclose(b.mean[1:], xl, rtol=0, atol=1e-8)
        np.testing.assert_allclose(b.cov[1:, 1:], Pl, rtol=0, atol=1e-8)


def _condition(m: np.ndarray, P: np.ndarray, idx: np.ndarray, val: np.ndarray):
    """Mean and covariance of the Gaussian N(m, P) given its components idx = val."""
    rest = np.setdiff1d(np.arange(m.size), idx)
    K = np.linalg.solve(P[np.ix_(idx, idx)], P[np.ix_(idx, rest)]).T
    return (m[rest] + K @ (val - m[idx]),
            P[np.ix_(rest, rest)] - K @ P[np.ix_(idx, rest)])


def test_mpf_full_time_update_uses_the_particle_as_a_measurement() -> None:
    """Aⁿ ≠ 0, correlated noise: after one step, each particle's KF must be the exact
    Gaussian conditional of xˡ given its drawn xⁿ and y (Schön et al.'s eqs. 8–10 + 6)."""
    model = AffineModel(coupled=True)
    F, Qd, H = model.full_matrices()
    x0 = np.array([0.3, 0.0, 1.0, -0.5])
    P0 = np.diag([0.0, 1.0, 0.5, 0.3])
    y = np.array([0.8, 0.4])
    f = MPF(model, particles=3, partition=PART, roughening=0.0)
    g = np.random.default_rng(4)
    b, _ = f.step(f.initialize(x0, P0, rng=g), 1.0, y, R2, rng=g)
    # Reference: joint Gaussian of (x₁, y₁), conditioned on (xⁿ₁, y₁).
    m1, P1 = F @ x0, F @ P0 @ F.T + Qd
    mj = np.concatenate([m1, H @ m1])
    Pj = np.block([[P1, P1 @ H.T], [H @ P1, H @ P1 @ H.T + R2]])
    for i in range(3):
        xl, Pl = _condition(mj, Pj, np.array([0, 4, 5]), np.concatenate([b.X[i, :1], y]))
        np.testing.assert_allclose(b.X[i, 1:], xl[:3], rtol=0, atol=1e-10)
        np.testing.assert_allclose(b.P[i], Pl[:3, :3], rtol=0, atol=1e-10)


# ------------------------------------------------------------------ 28-state model
def _run_filter(f, run, seed: int, *, score: bool = True):
    g = np.random.default_rng(seed)
    b = f.initialize(run.x0, run.P0, rng=g)
    b, d = f.update(b, run.y[0], run.R, rng=g)
    ne, ess = [], []
    for k in range(1, run.t.size):
        b, d = f.step(b, 1.0, run.y[k], run.R, rng=g)
        if score:
            ne.append(nees(b.mean, b.cov, run.x_true[k]))
        ess.append(d.ess)
    return b, np.array(ne), ess


def test_pf_runs_on_28_states_and_reports_ess() -> None:
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(0), duration_s=5)
    b, _, ess = _run_filter(make_filter("pf", m, particles=500), run, 1, score=False)
    assert all(e is not None and 1.0 <= e <= 500 for e in ess)
    np.testing.assert_allclose(np.linalg.norm(b.particles[:, Q], axis=1), 1.0, atol=1e-12)
    assert np.linalg.norm(b.mean[Q]) == pytest.approx(1.0)
    assert np.all(np.isfinite(b.cov))


def test_attitude_jitter_option() -> None:
    m = SinsModel()
    assert make_filter("mpf", m).attitude_jitter == pytest.approx(1e-2)
    assert make_filter("mpf", m, attitude_jitter=0.0).attitude_jitter == 0.0
    for bad in (-1.0, float("nan"), float("inf"), "x", "0.01", True):
        with pytest.raises(ValueError, match="attitude_jitter"):
            make_filter("mpf", m, attitude_jitter=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="attitude_jitter: filter 'pf' does not take it"):
        make_filter("pf", m, attitude_jitter=0.01)


