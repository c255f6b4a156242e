"""The particle filters on the nav model: they stay on the truth with ideal sensors, report
their ESS, are deterministic under a seeded Generator, share one set of increments per epoch
across the cloud, and do not collapse under a position measurement."""

from __future__ import annotations

import numpy as np
import pytest

import sinsd.models.nav as nav_module
from sinsd.filters import make_filter
from sinsd.filters.pf_kernels import NavKernels
from sinsd.models.nav import NavModel, NavParams, split_epochs
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory

IDEAL = SensorErrors(accel_noise_sd=0.0, gyro_noise_sd=0.0, accel_scale_mean=0.0,
                     gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0)
FS = 100.0
SECONDS = 30
COUNTS = {"pf": 500, "mpf": 50}


class PositionAided(NavModel):
    """The nav model with a direct NED position observation y = p + e (a test stand-in
    for position aiding)."""

    n_obs = 3

    def observe(self, x):
        return np.asarray(x, float)[..., 0:3].copy()

    def observe_jacobian(self, x):
        x = np.asarray(x, float)
        H = np.zeros((*x.shape[:-1], 3, 21))
        H[..., [0, 1, 2], [0, 1, 2]] = 1.0
        return H


@pytest.fixture(scope="module")
def copter():
    truth = trajectory("copter", np.arange(0, int(SECONDS * FS) + 1) / FS)
    return truth, split_epochs(truth.t, truth.w_ib_b, truth.f_b, t0=0.0)


def _start(m, truth):
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=1.0, vel_sd=0.05, att_sd_rad=1e-3)
    P0[9:, 9:] = np.diag(np.full(12, 1e-12))  # ideal sensor: its errors are known
    return x0, P0


def _run(name, m, truth, epochs, seed, y_sd=None):
    f = make_filter(name, m, particles=COUNTS[name])
    rng = np.random.default_rng(seed)
    x0, P0 = _start(m, truth)
    b = f.initialize(x0, P0, rng=rng)
    ess, errs = [], []
    for u in epochs:
        k = int(np.searchsorted(truth.t, u.t[-1]))
        if y_sd is None:
            b, d = f.step(b, u.duration, np.zeros(0), np.zeros((0, 0)), u=u, rng=rng)
        else:
            y = truth.r_ned[k] + y_sd * rng.standard_normal(3)
            b, d = f.step(b, u.duration, y, np.eye(3) * y_sd**2, u=u, rng=rng)
        ess.append(d.ess)
        errs.append(np.linalg.norm(f.mean_cov(b)[0][:3] - truth.r_ned[k]))
    return f, b, np.asarray(ess), np.asarray(errs)


@pytest.mark.parametrize("name", ["pf", "mpf"])
def test_ideal_sensors_stay_on_the_truth_and_report_ess(copter, name):
    truth, epochs = copter
    m = NavModel(NavParams(sensor=IDEAL, sample_rate_hz=FS))
    f, b, ess, errs = _run(name, m, truth, epochs, seed=3)
    assert np.all(errs < 3.0)
    x, P = f.mean_cov(b)
    assert x.shape == (22,) and P.shape == (21, 21)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # No measurement: the weights never change, the ESS is the particle count.
    np.testing.assert_allclose(ess, COUNTS[name], rtol=1e-12)
    # The sensor errors' Gauss–Markov noise spreads the cloud (~10 m SD in 30 s); the mean
    # stays within a few metres of the truth and inside 3 SD.
    sd = np.sqrt(np.diag(P)[:3])
    err = x[:3] - truth.r_ned[-1]
    assert np.all(np.abs(err) < 3.0 * sd + 0.5)
    dq = m.difference(x, np.r_[truth.r_ned[-1], truth.v_ned[-1], truth.q[-1], x[10:]])[6:9]
    assert np.linalg.norm(dq) < 0.01  # rad


@pytest.mark.parametrize("name", ["pf", "mpf"])
def test_seeded_runs_repeat_exactly(copter, name):
    truth, epochs = copter
    m = NavModel(NavParams(sensor=IDEAL, sample_rate_hz=FS))
    short = epochs[:3]
    a = _run(name, m, truth, short, seed=5)[1]
    b = _run(name, m, truth, short, seed=5)[1]
    c = _run(name, m, truth, short, seed=6)[1]
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert not np.array_equal(a.mean, c.mean)


@pytest.mark.parametrize("name", ["pf", "mpf"])
def test_a_position_measurement_keeps_the_ess_up(copter, name):
    truth, epochs = copter
    m = PositionAided(NavParams(sensor=IDEAL, sample_rate_hz=FS))
    _, _, ess, errs = _run(name, m, truth, epochs, seed=7, y_sd=1.0)
    n = COUNTS[name]
    assert np.all((ess >= 1.0) & (ess <= n * (1 + 1e-12)))
    # The weights do move (the measurement is used) but the cloud does not collapse.
    assert ess.min() < n * (1 - 1e-6)
    assert np.median(ess) > 0.2 * n
    assert np.max(errs[5:]) < 2.0  # m, with a 1-m position fix every second


def test_the_cloud_shares_one_preintegration_per_epoch(copter, monkeypatch):
    truth, _ = copter
    calls = []
    real = nav_module.preintegrate
    monkeypatch.setattr(nav_module, "preintegrate",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    m = NavModel(NavParams(sample_rate_hz=FS))  # Table-1 errors: a cloud spread over prior SDs
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=1.0, vel_sd=0.05, att_sd_rad=1e-3)
    for name in ("pf", "mpf"):
        calls.clear()
        f = make_filter(name, m, particles=COUNTS[name])
        rng = np.random.default_rng(0)
        b = f.initialize(x0, P0, rng=rng)
        for u in split_epochs(truth.t, truth.w_ib_b, truth.f_b, t0=0.0)[:3]:
            b, _ = f.step(b, u.duration, np.zeros(0), np.zeros((0, 0)), u=u, rng=rng)
        assert len(calls) == 3, name


def test_batched_transition_and_noise_equal_the_per_state_ones(copter):
    truth, epochs = copter
    # One set of increments for all (no re-integration at a single state's own errors).
    m = NavModel(NavParams(sample_rate_hz=FS, relinearize_sd=1e9))
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=1.0, vel_sd=0.05, att_sd_rad=1e-2)
    rng = np.random.default_rng(1)
    X = m.retract(x0, rng.standard_normal((6, 21)) @ np.linalg.cholesky(P0).T)
    u = epochs[0]
    m.increments(u, m._lin_point(X))  # the batch's increments, cached for the single states
    Xp, F = m.propagate_jacobian(X, u.duration, u)
    G = m.process_noise_factor(X, u.duration, u)
    for i, x in enumerate(X):
        xi, Fi = m.propagate_jacobian(x, u.duration, u)
        np.testing.assert_allclose(Xp[i], xi, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(F[i], Fi, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(G[i], m.process_noise_factor(x, u.duration, u),
                                   rtol=1e-12, atol=1e-18)
    # The PF's noise kernel is G(x) ε.
    e = rng.standard_normal((21, X.shape[0]))
    np.testing.assert_allclose(NavKernels(m).noise_from_normals(X.T, u.duration, u, e),
                               np.einsum("nij,jn->in", G, e), rtol=1e-12, atol=1e-18)


def test_mpf_attitude_jitter_enters_the_attitude_block_only(copter):
    """The jitter σ_j adds σ_j² |dt| I to the predicted attitude block (tangent δθ) and
    nothing elsewhere; the particle part is the attitude alone."""
    truth, epochs = copter
    m = NavModel(NavParams(sensor=IDEAL))
    x0, P0 = _start(m, truth)
    out = {}
    for j in (0.0, 0.01):
        f = make_filter("mpf", m, particles=4, attitude_jitter=j)
        b = f.initialize(x0, P0, rng=np.random.default_rng(1))
        out[j] = f.predict(b, epochs[0].duration, u=epochs[0], rng=np.random.default_rng(2)).P
    d = out[0.01] - out[0.0]
    th = slice(6, 9)
    np.testing.assert_allclose(d[:, th, th], np.broadcast_to(1e-4 * epochs[0].duration *
                                                             np.eye(3), d[:, th, th].shape),
                               rtol=1e-9, atol=1e-15)
    d[:, th, th] = 0.0
    assert np.abs(d).max() < 1e-15
    from sinsd.filters.mpf.nav import NAV_PARTITION
    assert NAV_PARTITION.nonlinear == (6, 7, 8, 9)


@pytest.mark.parametrize("name", ["pf", "mpf"])
def test_on_the_nav_model_every_update_resamples_unless_told_otherwise(copter, name):
    """The nav defaults resample (and move) after every update: the weights leave each update
    uniform. With τ = ½ a high-ESS update keeps its weights."""
    truth, epochs = copter
    m = PositionAided(NavParams(sensor=IDEAL, sample_rate_hz=FS))
    x0, P0 = _start(m, truth)
    u = epochs[0]
    y = truth.r_ned[int(np.searchsorted(truth.t, u.t[-1]))]
    for tau, uniform in ((None, True), (0.5, False)):
        f = make_filter(name, m, particles=COUNTS[name], resample_threshold=tau)
        rng = np.random.default_rng(11)
        b = f.initialize(x0, P0, rng=rng)
        b, d = f.step(b, u.duration, y, np.eye(3) * 25.0, u=u, rng=rng)
        assert d.ess > 0.5 * COUNTS[name]  # a broad fix: no resampling is due by the ESS
        lw = b.log_weights
        assert np.allclose(lw, lw[0], rtol=0, atol=1e-12) == uniform
