"""The MPF's moves, each on its own: antithetic draws, the attitude jitter, the tangent-plane
projection, the moment-matched resample-move and the pCN move of the static states."""

from __future__ import annotations

import numpy as np

from sinsd import quat
from sinsd.filters import make_filter
from sinsd.filters.mpf.moves import (
    AttitudeJitter,
    MomentMatchedMove,
    StaticPCNMove,
    antithetic_normal,
    to_tangent,
)
from sinsd.filters.mpf.paper import SINS_PARTITION, PaperStructure
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import make_run
from sinsd.state import SA, SW
from tests.filters.test_pf_kernels import _cloud


def test_antithetic_pairs() -> None:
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


def test_attitude_jitter_is_a_rotation_vector_walk() -> None:
    q = np.random.default_rng(1).standard_normal((6, 4))
    j = AttitudeJitter(0.02)
    Xi = 0.5 * quat.xi_matrix(q)
    np.testing.assert_allclose(j.cov(q, -2.0), 0.02**2 * 2.0 * Xi @ np.swapaxes(Xi, -1, -2),
                               rtol=1e-12, atol=1e-20)
    assert j.active and not AttitudeJitter(0.0).active


def test_to_tangent_keeps_radial_variance_only() -> None:
    g = np.random.default_rng(2)
    q = g.standard_normal((5, 4))
    A = g.standard_normal((5, 7, 7))
    S = A @ np.swapaxes(A, -1, -2)
    Sgg, Srg = to_tangent(q, S[:, :4, :4], S[:, 4:, :4])
    qh = q / np.linalg.norm(q, axis=1, keepdims=True)
    rad = np.einsum("ni,nij,nj->n", qh, S[:, :4, :4], qh)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Sgg, qh), rad[:, None] * qh, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Srg, qh), 0.0, atol=1e-12)
    T = np.eye(4) - qh[:, :, None] * qh[:, None, :]
    np.testing.assert_allclose(T @ Sgg @ T, T @ S[:, :4, :4] @ T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(Sgg) > 0.0)


def test_moment_matched_move_hits_the_target_moments() -> None:
    """The moved equal-weight set has exactly the target's particle mean and covariance and
    the target's KF-mean mean; its xˡ covariance (with the KF covariances) approaches the
    target's."""
    g = np.random.default_rng(3)
    n, nl, li = 400, np.array([0, 1]), np.array([2, 3, 4])
    A = g.standard_normal((5, 5))
    Pi = A @ A.T + np.eye(5)
    M = g.standard_normal(5)
    X = g.standard_normal((n, 5)) @ np.diag([2.0, 0.5, 1.0, 3.0, 0.2]) + 4.0  # off target
    P = np.broadcast_to(0.1 * np.eye(3), (n, 3, 3))
    move = MomentMatchedMove(0.5, nl, li, (), lambda x: x)
    Xn = move(X, P, np.arange(n), g, (M, Pi))
    np.testing.assert_allclose(Xn.mean(axis=0), M, atol=1e-12)
    D = Xn - M
    np.testing.assert_allclose(D[:, nl].T @ D[:, nl] / n, Pi[np.ix_(nl, nl)], atol=1e-12)
    cov_l = D[:, li].T @ D[:, li] / n + P.mean(axis=0)
    np.testing.assert_allclose(cov_l, Pi[np.ix_(li, li)], atol=0.15 * np.abs(Pi).max())
    assert not np.allclose(Xn, X)


def test_moment_matched_move_stays_in_the_tangent_plane() -> None:
    m = SinsModel()
    X = _cloud(200, seed=4)
    X[:, 6:10] = [1.0, 0.01, -0.02, 0.03] + 1e-3 * np.random.default_rng(5).standard_normal(
        (200, 4))
    m.normalize(X)
    nl, li = (np.asarray(p, dtype=np.intp) for p in (SINS_PARTITION.nonlinear,
                                                      SINS_PARTITION.linear))
    M = X.mean(axis=0)
    D = X - M
    Pi = D.T @ D / 200 + 1e-12 * np.eye(28)
    Pi[np.ix_(li, li)] += 0.1 * np.eye(li.size)
    move = MomentMatchedMove(0.5, nl, li, (np.arange(4),), m.normalize)
    Xn = move(X, np.broadcast_to(0.1 * np.eye(li.size), (200, li.size, li.size)),
              np.arange(200), np.random.default_rng(6), (M, Pi))
    np.testing.assert_allclose(np.linalg.norm(Xn[:, 6:10], axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(Xn[:, 16:].mean(axis=0), M[16:], atol=1e-12)


def test_static_move_keeps_the_predicted_observation_and_the_prior() -> None:
    m = SinsModel()
    idx, mean, sd = PaperStructure(m).static_prior()
    st = np.asarray(SINS_PARTITION.static, dtype=np.intp)
    li = np.asarray(SINS_PARTITION.linear, dtype=np.intp)
    sel = st - idx[0]
    move = StaticPCNMove(0.5, st, mean[sel], sd[sel], li, m.observe, m.observe_jacobian)
    n = 20_000
    g = np.random.default_rng(7)
    X = _cloud(n, seed=8)
    X[:, st] = mean[sel] + sd[sel] * g.standard_normal((n, st.size))
    P = np.broadcast_to(np.diag(np.linspace(0.1, 1.0, li.size)), (n, li.size, li.size))
    Xn = move(X, P, g)
    # h is affine in xˡ given xⁿ, so the KF-mean shift restores the observation exactly
    np.testing.assert_allclose(m.observe(Xn), m.observe(X), rtol=0, atol=1e-9)
    # reversible w.r.t. the prior: prior draws stay prior draws, but they moved
    z = (Xn[:, st] - mean[sel]) / sd[sel]
    assert np.all(np.abs(z.mean(axis=0)) < 4 / np.sqrt(n))
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.03)
    c = np.mean((X[:, st] - mean[sel]) / sd[sel] * z, axis=0)
    np.testing.assert_allclose(c, np.sqrt(1 - 0.25), atol=0.03)


def test_a_second_update_moves_the_survivors_to_the_gaussian_update_of_the_mixture() -> None:
    """A GNSS fix after the span's own reading (an update of an updated belief): the target
    is the Kalman update of the mixture's moments (the measurement is linear here), and the
    survivors of its resampling are moved there, not left as copies."""
    from sinsd.aiding.gnss import PaperGnssMeasurement
    from sinsd.filters import MPF
    from sinsd.filters.mpf.belief import mixture_innovation
    from sinsd.models.paper import initial_state
    from sinsd.models.paper_span import SpanSinsModel

    m = SpanSinsModel()
    g = np.random.default_rng(11)
    x0, P0 = initial_state(m, r_ned=np.zeros(3), v_ned=np.array([5.0, 0.0, 0.0]),
                           q=np.array([1.0, 0.0, 0.0, 0.0]),
                           y0=np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]), pos_sd=3.0,
                           vel_sd=0.3, att_sd_rad=0.02)
    f = MPF(m, particles=100, roughening=1.0, resample_threshold=1.0)
    b = f.initialize(x0, P0, rng=g)
    b = f.predict(b, 0.1, rng=g)
    b, _ = f.update(b, m.observe(x0[None])[0], np.diag([1e-4] * 3 + [1e-6] * 3), rng=g)
    assert not b.pending
    meas = PaperGnssMeasurement("position", np.zeros(3))
    y, R = x0[:3] + np.array([2.0, -1.0, 0.5]), np.eye(3) * 1.5**2
    w0 = np.exp(b.log_weights)
    li = f._li
    # the target by hand: the Kalman update of the mixture's mean and covariance
    mean = w0 @ b.X
    D = b.X - mean
    cov = (D.T * w0) @ D
    cov[np.ix_(li, li)] += np.tensordot(w0, b.P, axes=1)
    H = np.zeros((3, m.n))
    H[:, :3] = np.eye(3)
    S = H @ cov @ H.T + R
    K = cov @ H.T @ np.linalg.inv(S)
    want_mean, want_cov = mean + K @ (y - H @ mean), cov - K @ S @ K.T
    Yh = meas.observe(b.X)
    C = np.asarray(meas.jacobian(b.X))[:, :, li]
    S_i = C @ b.P @ np.swapaxes(C, -1, -2) + R
    _, Dy, Smix, innov, _ = mixture_innovation(w0, Yh, S_i, y)
    M, Pi = f._target(b, w0, Dy, Smix, innov, None, meas)
    np.testing.assert_allclose(M, want_mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Pi, want_cov, rtol=0, atol=1e-9 * np.abs(want_cov).max())
    b2, _ = f.update(b, y, R, rng=g, measurement=meas)
    assert np.unique(b2.X, axis=0).shape[0] == 100  # moved, not copies
    np.testing.assert_allclose(b2.X[:, li].mean(axis=0), want_mean[li], rtol=0, atol=1e-8)


def test_span_variant_moves_at_every_measurement_and_not_at_every_reading() -> None:
    """The span-mean variant's defaults: jitter 1e-3 rad/√s, h = 1, and a resample-move at
    every update with a Measurement (a GNSS fix), while the span's own reading resamples only
    below N/2; an explicit ``resample_threshold`` applies to both."""
    from sinsd.aiding.gnss import PaperGnssMeasurement
    from sinsd.filters import MPF
    from sinsd.models.paper import initial_state
    from sinsd.models.paper_span import SpanSinsModel

    m = SpanSinsModel()
    f = MPF(m, particles=50)
    assert (f.attitude_jitter, f.roughening, f.resample_threshold,
            f.measurement_threshold) == (1e-3, 1.0, 0.5, 1.0)
    explicit = MPF(m, particles=50, resample_threshold=0.3, roughening=0.5,
                   attitude_jitter=1e-2)
    assert (explicit.attitude_jitter, explicit.roughening, explicit.resample_threshold,
            explicit.measurement_threshold) == (1e-2, 0.5, 0.3, 0.3)
    paper = MPF(SinsModel(), particles=50)  # the 28-state model keeps its defaults
    assert (paper.attitude_jitter, paper.roughening, paper.measurement_threshold) == (
        1e-2, 0.5, 0.5)
    g = np.random.default_rng(5)
    x0, P0 = initial_state(m, r_ned=np.zeros(3), v_ned=np.array([5.0, 0.0, 0.0]),
                           q=np.array([1.0, 0.0, 0.0, 0.0]),
                           y0=np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]), pos_sd=3.0,
                           vel_sd=0.3, att_sd_rad=0.02)
    b = f.initialize(x0, P0, rng=g)
    b = f.predict(b, 0.1, rng=g)
    # a reading with a loose R leaves the weights unequal (no resampling above N/2) ...
    b, d = f.update(b, m.observe(x0[None])[0], np.diag([1e-2] * 3 + [1e-4] * 3), rng=g)
    assert d.ess is not None and 25 < d.ess < 50
    assert np.ptp(b.log_weights) > 0.0
    # ... a fix resamples and moves however high the ESS
    meas = PaperGnssMeasurement("position", np.zeros(3))
    b2, d2 = f.update(b, x0[:3] + 0.5, np.eye(3) * 1.5**2, rng=g, measurement=meas)
    assert d2.ess is not None and d2.ess > 25
    np.testing.assert_array_equal(b2.log_weights, np.full(50, -np.log(50)))
    assert np.unique(b2.X, axis=0).shape[0] == 50
