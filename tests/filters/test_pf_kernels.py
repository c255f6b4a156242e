"""The PF's kernels: the paper model's row-arithmetic kernels equal the model's reference
f, h and G; the general kernels go through the reference."""

from __future__ import annotations

import numpy as np

from sinsd.filters.linear import LinearGaussianModel
from sinsd.filters.pf_kernels import (
    GeneralKernels,
    PaperKernels,
    kernels_for,
    noise_terms,
    per_state,
)
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.models.paper_span import SpanSinsModel
from sinsd.state import N_STATE


def _cloud(n: int, seed: int = 0) -> np.ndarray:
    """(n, 28) states with random attitude, rates, scale factors and biases."""
    g = np.random.default_rng(seed)
    X = np.zeros((n, N_STATE))
    X[:, :6] = g.normal(0, 50, (n, 6))
    X[:, 6:10] = g.standard_normal((n, 4))
    X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
    X[:, 10:13] = g.normal(0, 2, (n, 3)) + np.array([0.0, 0.0, -9.8])
    X[:, 13:16] = g.normal(0, 0.2, (n, 3))
    X[:, 16:] = g.normal(0, 1e-2, (n, 12))
    return X


def test_kernels_are_declared_by_model_type() -> None:
    assert isinstance(kernels_for(SinsModel()), PaperKernels)
    lin = LinearGaussianModel(np.eye(2), np.eye(1, 2), np.eye(2))
    assert isinstance(kernels_for(lin), GeneralKernels)
    assert isinstance(kernels_for(SpanSinsModel()), GeneralKernels)  # 34 states, not 28


def test_the_span_mean_variant_predicts_and_updates_with_the_pf() -> None:
    """The bootstrap PF on the 34-state variant: its noise has the variant's dimension and a
    predict–update cycle runs (the 28-state row kernels, which it used to inherit, broke the
    first predict)."""
    from sinsd.filters.pf import PF
    from sinsd.models.paper import initial_state

    m = SpanSinsModel()
    x0, P0 = initial_state(m, r_ned=np.zeros(3), v_ned=np.zeros(3),
                           q=np.array([1.0, 0.0, 0.0, 0.0]),
                           y0=np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]), pos_sd=1.0,
                           vel_sd=0.1, att_sd_rad=0.01)
    g = np.random.default_rng(2)
    f = PF(m, particles=200)
    b = f.initialize(x0, P0, rng=g)
    b = f.predict(b, 0.1, rng=g)
    b, _ = f.update(b, m.observe(x0[None])[0], np.diag([1e-2] * 3 + [1e-4] * 3), rng=g)
    x, P = f.mean_cov(b)
    assert x.shape == (34,) and P.shape == (34, 34) and np.all(np.isfinite(P))


def test_paper_observe_and_propagate_equal_the_reference() -> None:
    X = _cloud(50)
    for params in (ModelParams(), ModelParams(earth_rate_in_obs=False)):
        m = SinsModel(params)
        k = PaperKernels(m)
        np.testing.assert_allclose(k.observe(X.T).T, m.observe(X), rtol=1e-13, atol=1e-15)
        out = k.propagate(np.ascontiguousarray(X.T), 1.0)
        assert out.flags.c_contiguous and out.flags.writeable
        np.testing.assert_array_equal(out.T, m.propagate(X, 1.0))


def test_paper_noise_is_g_times_the_normals() -> None:
    """G(x) ε with ε the normals in G's column order: a-chain and ω-chain (rows 0–14),
    Gauss–Markov (16–27), quaternion norm (15); G's last three columns are zero."""
    m = SinsModel()
    X = _cloud(20, seed=1)
    e = np.random.default_rng(2).standard_normal((N_STATE, X.shape[0]))
    for dt in (1.0, 0.37):
        got = PaperKernels(m).noise_from_normals(X.T, dt, e)
        cols = np.concatenate([e[0:15], e[16:28], e[15:16], np.ones((3, X.shape[0]))])
        G = per_state(m.process_noise_factor, X, dt)
        np.testing.assert_allclose(got.T, np.einsum("nij,jn->ni", G, cols), rtol=1e-12,
                                   atol=1e-18)


def test_paper_noise_has_the_reference_covariance() -> None:
    m = SinsModel()
    x = _cloud(1, seed=3)[0]
    Qd = m.process_noise(x, 1.0)
    draws = PaperKernels(m).noise(np.tile(x, (200_000, 1)).T, 1.0, np.random.default_rng(11))
    d = np.sqrt(np.diag(Qd))
    assert np.abs((np.cov(draws) - Qd) / np.outer(d, d)).max() < 0.02  # SE ~ 0.0022


def test_noise_terms_are_the_reference_g_entries() -> None:
    m = SinsModel()
    x = np.zeros(N_STATE)
    x[6] = 1.0  # C(Q) = I, ½Ξ(Q) has 0.5 on its lower diagonal
    dt = 0.8
    G = m.process_noise_factor(x, dt)
    t = noise_terms(m, dt)
    np.testing.assert_array_equal(G[10, 0:3], t.la[0])
    np.testing.assert_array_equal(G[3, 0:3], t.la[1])
    np.testing.assert_array_equal(G[0, 0:3], t.la[2])
    np.testing.assert_array_equal(G[13, 9:11], t.lw[0])
    np.testing.assert_array_equal(2.0 * G[7, 9:11], t.lw[1])
    np.testing.assert_array_equal(G[np.arange(16, 28), np.arange(15, 27)], t.gm)
    assert G[6, 27] == t.qn
    _, F = m.propagate_jacobian(x, dt)
    np.testing.assert_array_equal(np.diagonal(F)[16:], t.phi)


def test_general_kernels_use_the_reference() -> None:
    m = SinsModel()
    X = _cloud(8, seed=4)
    k = GeneralKernels(m)
    np.testing.assert_array_equal(k.observe(X.T).T, m.observe(X))
    eps = np.random.default_rng(6).standard_normal((8, 31))
    got = k.noise(X.T, 1.0, np.random.default_rng(6))
    G = per_state(m.process_noise_factor, X, 1.0)
    np.testing.assert_allclose(got.T, np.einsum("nij,nj->ni", G, eps), rtol=1e-13)
