"""Particle filters: resampling, PF against the KF, MPF against the KF, MPF on the 28-state
model against the SCKF (common random numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import FILTERS, MPF, PF, Partition, make_filter
from sinsd.filters.linear import LinearGaussianModel, kalman_step
from sinsd.filters.resampling import (
    RESAMPLERS,
    effective_sample_size,
    normalize_log_weights,
    residual,
    roughen,
)
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import make_run
from sinsd.state import N_ERROR, Q
from sinsd.study.metrics import nees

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


# ------------------------------------------------------------------ PF vs KF
def _cv_model() -> tuple[LinearGaussianModel, np.ndarray, np.ndarray, np.ndarray]:
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    Qd = 0.05 * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    H = np.array([[1.0, 0.0]])
    return LinearGaussianModel(F, H, np.linalg.cholesky(Qd)), Qd, H, np.array([[0.5]])


def test_pf_matches_kalman_filter_mean() -> None:
    model, Qd, H, R = _cv_model()
    rng = np.random.default_rng(11)
    x, x0, P0 = np.array([0.0, 1.0]), np.array([0.5, 0.8]), np.diag([1.0, 0.25])
    ys = []
    for _ in range(15):
        x = model.F @ x + model.G @ rng.standard_normal(2)
        ys.append(H @ x + np.sqrt(R[0, 0]) * rng.standard_normal(1))
    xk, Pk = x0, P0
    for yk in ys:
        xk, Pk = kalman_step(xk, Pk, model.F, Qd, H, R, yk)
    f = make_filter("pf", model, particles=10_000)
    means, covs = [], []
    for seed in range(8):
        g = np.random.default_rng(100 + seed)
        b = f.initialize(x0, P0, rng=g)
        for yk in ys:
            b, d = f.step(b, 1.0, yk, R, rng=g)
            assert d.ess is not None and 1.0 <= d.ess <= 10_000
        means.append(b.mean)
        covs.append(b.cov)
    means = np.array(means)
    se = means.std(axis=0, ddof=1)  # Monte Carlo SE of one PF run
    assert np.all(np.abs(means.mean(axis=0) - xk) < 3 * se / np.sqrt(len(means)))
    assert np.all(np.abs(means - xk) < 3 * se + 1e-12)
    assert np.all(se < 0.05 * np.sqrt(np.diag(Pk)))  # and the MC error is small
    np.testing.assert_allclose(np.mean(covs, axis=0), Pk, rtol=0.1, atol=0.02 * Pk.max())


# ------------------------------------------------------------------ MPF vs KF
class AffineModel:
    """x = (xⁿ, xˡ): xⁿ_{k+1} = g(xⁿ, xˡ), xˡ_{k+1} = F xˡ + b(xⁿ) + noise, y = H xˡ + c(xⁿ) + e.

    With ``coupled`` False, xⁿ is deterministic (g = xⁿ + 0.3 sin xⁿ, no noise): the
    nonlinear part is trivial and the MPF must equal the KF. With ``coupled`` True the model
    is linear-Gaussian with Aⁿ ≠ 0 and noise on xⁿ correlated with xˡ's.
    """

    def __init__(self, coupled: bool) -> None:
        self.coupled = coupled
        self.n = 4
        self.Fl = np.array([[1.0, 1.0, 0.0], [0.0, 0.9, 0.2], [0.0, 0.0, 0.95]])
        self.Gl = np.array([[0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [0.0, 0.05, 0.3]])
        self.H = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])
        self.bvec = np.array([0.4, -0.2, 0.1])
        self.An = np.array([0.5, -0.3, 0.2])

    def _jac(self, X: np.ndarray) -> np.ndarray:
        n = X.shape[0]
        F = np.zeros((n, 4, 4))
        if self.coupled:
            F[:, 0, 0] = 0.8
            F[:, 0, 1:] = self.An
            F[:, 1:, 0] = 0.3
        else:
            F[:, 0, 0] = 1 + 0.3 * np.cos(X[:, 0])
            F[:, 1:, 0] = -self.bvec * np.sin(X[:, 0])[:, None]
        F[:, 1:, 1:] = self.Fl
        return F

    def propagate(self, X: np.ndarray, dt: float) -> np.ndarray:
        X = np.atleast_2d(X)
        out = np.empty_like(X)
        if self.coupled:
            out[:, 0] = 0.8 * X[:, 0] + X[:, 1:] @ self.An
            out[:, 1:] = X[:, 1:] @ self.Fl.T + 0.3 * X[:, :1]
        else:
            out[:, 0] = X[:, 0] + 0.3 * np.sin(X[:, 0])
            out[:, 1:] = X[:, 1:] @ self.Fl.T + np.cos(X[:, :1]) * self.bvec
        return out

    def propagate_jacobian_batch(self, X: np.ndarray, dt: float):
        return self.propagate(X, dt), self._jac(np.atleast_2d(X))

    def process_noise_factor_batch(self, X: np.ndarray, dt: float) -> np.ndarray:
        G = np.zeros((X.shape[0], 4, 4))
        G[:, 1:, 1:] = self.Gl
        if self.coupled:
            G[:, 0, 0] = 0.2
            G[:, 0, 1] = 0.1  # correlated with the first linear noise
        return G

    def observe(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        c = 0.7 * (X[:, :1] if self.coupled else np.sin(X[:, :1]))
        return X[:, 1:] @ self.H.T + c * np.array([1.0, -1.0])

    def observe_jacobian(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        Hj = np.zeros((X.shape[0], 2, 4))
        Hj[:, :, 1:] = self.H
        dc = 0.7 * (np.ones(X.shape[0]) if self.coupled else np.cos(X[:, 0]))
        Hj[:, :, 0] = dc[:, None] * np.array([1.0, -1.0])
        return Hj

    @staticmethod
    def normalize(x: np.ndarray) -> np.ndarray:
        return x

    def full_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, Q_d, H) of the coupled (linear) model."""
        F = self._jac(np.zeros((1, 4)))[0]
        G = self.process_noise_factor_batch(np.zeros((1, 4)), 1.0)[0]
        return F, G @ G.T, self.observe_jacobian(np.zeros((1, 4)))[0]


PART = Partition(nonlinear=(0,), linear=(1, 2, 3))
R2 = np.diag([0.2, 0.1])


def _ys(model: AffineModel, x: np.ndarray, steps: int, rng: np.random.Generator) -> list:
    ys = []
    for _ in range(steps):
        G = model.process_noise_factor_batch(x[None], 1.0)[0]
        x = model.propagate(x[None], 1.0)[0] + G @ rng.standard_normal(4)
        ys.append(model.observe(x[None])[0] + np.sqrt(np.diag(R2)) * rng.standard_normal(2))
    return ys


def test_mpf_with_trivial_nonlinear_part_equals_kf() -> None:
    model = AffineModel(coupled=False)
    x0 = np.array([0.7, 0.0, 1.0, -0.5])
    P0 = np.zeros((4, 4))
    P0[1:, 1:] = np.array([[1.0, 0.2, 0.0], [0.2, 0.5, 0.1], [0.0, 0.1, 0.3]])
    ys = _ys(model, x0, 20, np.random.default_rng(5))
    f = MPF(model, particles=20, partition=PART, roughening=0.0)  # type: ignore[arg-type]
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
    f = MPF(model, particles=3, partition=PART, roughening=0.0)  # type: ignore[arg-type]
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


def test_mpf_on_coupled_linear_model_matches_kf() -> None:
    model = AffineModel(coupled=True)
    F, Qd, H = model.full_matrices()
    x0 = np.array([0.3, 0.0, 1.0, -0.5])
    P0 = np.diag([0.4, 1.0, 0.5, 0.3])
    ys = _ys(model, x0, 12, np.random.default_rng(8))
    xk, Pk = x0, P0
    for yk in ys:
        xk, Pk = kalman_step(xk, Pk, F, Qd, H, R2, yk)
    f = MPF(model, particles=2000, partition=PART, roughening=0.0)  # type: ignore[arg-type]
    means, covs = [], []
    for seed in range(6):
        g = np.random.default_rng(50 + seed)
        b = f.initialize(x0, P0, rng=g)
        for yk in ys:
            b, _ = f.step(b, 1.0, yk, R2, rng=g)
        means.append(b.mean)
        covs.append(b.cov)
    means = np.array(means)
    se = means.std(axis=0, ddof=1)
    assert np.all(np.abs(means.mean(axis=0) - xk) < 3 * se / np.sqrt(len(means)) + 1e-12)
    assert np.all(se < 0.05 * np.sqrt(np.diag(Pk)))
    np.testing.assert_allclose(np.mean(covs, axis=0), Pk, rtol=0.1, atol=0.02 * Pk.max())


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


RUNS = 100
# The issue's criteria on 100 runs (seeds 1000 + r, common random numbers): mpf@100's 60-s
# position RMSE within 5 % of sckf's and its ANEES in [0.5, 2] x 27 = [13.5, 54]. Measured
# here: accel 1.006 [0.992, 1.023] / 26.5, circle 1.010 [0.990, 1.031] / 25.1 (ratio with
# its paired-bootstrap 95 % interval / ANEES; sckf's ANEES 48.1 / 27.9). Two other 100-run
# seed sets gave accel 1.000 / 25.3 and 1.017 / 23.4, circle 1.013 / 25.4 and 1.017 / 23.1.
# Before the tangent-plane projection, the attitude jitter and the antithetic draws
# (sinsd.filters.mpf) the same runs gave 1.060 / 123 and 1.095 / 103.


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["accel", "circle"])
def test_mpf_100_against_sckf(scenario: str) -> None:
    """Issue 4: mpf@100 60-s position RMSE vs sckf's on the same runs (ratio <= 1.05) and
    its ANEES over the 27 error dimensions inside [13.5, 54]."""
    m = SinsModel()
    se_mpf, se_sckf, ne = [], [], []
    for r in range(RUNS):
        run = make_run(m, scenario, np.random.default_rng(1000 + r))
        bs, _, _ = _run_filter(make_filter("sckf", m), run, r, score=False)
        bm, _, _ = _run_filter(make_filter("mpf", m, particles=100), run, r, score=False)
        se_sckf.append(np.sum((bs.mean[:3] - run.x_true[-1, :3]) ** 2))
        se_mpf.append(np.sum((bm.mean[:3] - run.x_true[-1, :3]) ** 2))
        ne.append(nees(bm.mean, bm.cov, run.x_true[-1]))
    ratio = np.sqrt(np.mean(se_mpf) / np.mean(se_sckf))
    anees = float(np.mean(ne))
    assert ratio <= 1.05, ratio
    assert 0.5 * N_ERROR <= anees <= 2.0 * N_ERROR, anees


def test_mpf_attitude_does_not_pin_the_rate() -> None:
    """The tangent-plane projection: on circle (0.15 rad/s about z) each particle's KF keeps
    the same ω SD on all three axes (z/x 0.9994–0.99996 here); without it the nearly
    noiseless direction q_k of Σ_QQ (not the predicted f(q_k)) acts as a measurement of ω_z:
    z/x 0.89 with the jitter mapped at f(q_k), 0.44 with it mapped at q_k. The jitter keeps
    the SD well above the 5.3e-4 rad/s of the bare model."""
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(5003), duration_s=30)
    b, _, _ = _run_filter(make_filter("mpf", m, particles=100), run, 3, score=False)
    sd = np.sqrt(np.diagonal(b.P, axis1=-2, axis2=-1)[:, 9:12])  # KF ω rows of xˡ
    np.testing.assert_allclose(sd[:, 2] / sd[:, 0], 1.0, rtol=0.02)
    assert np.median(sd) > 1.5e-3


def test_to_tangent_keeps_radial_variance_only() -> None:
    from sinsd.filters.mpf import _to_tangent

    g = np.random.default_rng(2)
    q = g.standard_normal((5, 4))
    A = g.standard_normal((5, 7, 7))
    S = A @ np.swapaxes(A, -1, -2)
    Sgg, Srg = _to_tangent(q, S[:, :4, :4], S[:, 4:, :4])
    qh = q / np.linalg.norm(q, axis=1, keepdims=True)
    rad = np.einsum("ni,nij,nj->n", qh, S[:, :4, :4], qh)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Sgg, qh), rad[:, None] * qh, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Srg, qh), 0.0, atol=1e-12)
    T = np.eye(4) - qh[:, :, None] * qh[:, None, :]
    np.testing.assert_allclose(T @ Sgg @ T, T @ S[:, :4, :4] @ T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(Sgg) > 0.0)


def test_attitude_jitter_option() -> None:
    m = SinsModel()
    assert make_filter("mpf", m).attitude_jitter == pytest.approx(1e-2)
    assert make_filter("mpf", m, attitude_jitter=0.0).attitude_jitter == 0.0
    for bad in (-1.0, float("nan"), float("inf"), "x", "0.01", True):
        with pytest.raises(ValueError, match="attitude_jitter"):
            make_filter("mpf", m, attitude_jitter=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="attitude_jitter: filter 'pf' does not take it"):
        make_filter("pf", m, attitude_jitter=0.01)


class _GeneralModel:
    """The SINS model without its structure hooks: the MPF then takes its general path
    (full F, G, H and LU solves), the reference for the structured one."""

    def __init__(self, model: SinsModel) -> None:
        self._m = model
        self.n = model.n

    def __getattr__(self, name: str):
        if name in ("propagate_tangent_blocks", "observe_blocks", "process_noise_terms"):
            raise AttributeError(name)
        return getattr(self._m, name)


def test_mpf_structured_path_equals_general_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The structured predict/propose/update (block Jacobians, sparse H, written-out
    triangular solves, the jitter and the tangent-plane projection) changes nothing but
    rounding: same draws, weights, resamplings. The weights now stay flat for tens of
    epochs, so the resampling threshold is raised to make both resample-moves run."""
    monkeypatch.setattr("sinsd.filters.mpf.ESS_FRACTION", 0.98)
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(3), duration_s=14)
    fast, ref = MPF(m, particles=60), MPF(_GeneralModel(m), particles=60)  # type: ignore[arg-type]
    assert fast._structured and not ref._structured
    out = []
    for f in (fast, ref):
        g = np.random.default_rng(5)
        b = f.initialize(run.x0, run.P0, rng=g)
        b, _ = f.update(b, run.y[0], run.R, rng=g)
        rec = []
        for k in range(1, run.t.size):
            if k == 6:  # two predicts in a row: the pending blocks are drawn without y
                b = f.predict(b, 0.5, rng=g)
                rec.append((b.mean, b.cov))
                b = f.predict(b, 0.5, rng=g)
                b, d = f.update(b, run.y[k], run.R, rng=g)
            else:
                b, d = f.step(b, 1.0, run.y[k], run.R, rng=g)
            rec.append((b.X, b.P, b.log_weights, b.mean, b.cov, np.array([d.ess, d.nis])))
        out.append(rec)
    resampled = 0
    for a, r in zip(*out, strict=True):
        for u, v in zip(a, r, strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-9 * np.abs(v).max())
        resampled += len(a) > 2 and bool(np.all(a[2] == a[2][0]))
    assert resampled >= 2


def test_mpf_draws_come_in_antithetic_pairs() -> None:
    from sinsd.filters.mpf import antithetic_normal
    from sinsd.state import SA, SW

    e = antithetic_normal(np.random.default_rng(0), 7, 3)
    assert e.shape == (7, 3)
    np.testing.assert_array_equal(e[4:], -e[:3])
    # from identical particles the scale-factor draws are symmetric about the prior mean
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(1), duration_s=2)
    f = make_filter("mpf", m, particles=10)
    b = f.initialize(run.x0, run.P0, rng=np.random.default_rng(2))
    for blk in (SA, SW):
        np.testing.assert_allclose(b.X[:5, blk] + b.X[5:, blk],
                                   np.broadcast_to(2 * run.x0[blk], (5, 3)), rtol=1e-12)
    assert np.ptp(b.X[:, SA], axis=0).min() > 0.0
