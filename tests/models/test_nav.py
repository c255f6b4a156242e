"""The navigation model and its pre-integration: against brute-force integration, finite
differences, Monte Carlo noise, and ideal sensors on the truth scenarios."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from sinsd import quat
from sinsd.models.base import Model
from sinsd.models.nav import DBG as DBG_
from sinsd.models.nav import N_TANGENT, ImuEpoch, NavModel, NavParams, ned_covariance
from sinsd.models.preintegration import (
    preintegrate,
    psd_from_sample_sd,
    skew,
    so3_exp,
    so3_log,
    so3_right_jacobian,
)
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory

IDEAL = SensorErrors(accel_noise_sd=0.0, gyro_noise_sd=0.0, accel_scale_mean=0.0,
                     gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0)
Z3 = np.zeros(3)


def _rate(t):
    return np.stack([0.3 * np.sin(2 * t), 0.2 * np.cos(3 * t), 1.0 + 0.5 * np.sin(t)], -1)


def _force(t):
    return np.stack([1 + np.sin(5 * t), 2 * np.cos(2 * t), -9.8 + 0.3 * np.sin(7 * t)], -1)


def _brute(t, w, a, sub):
    """(ΔR, Δv, Δp) of samples w, a at times t (t[0] the epoch start), integrating the
    piecewise-linear interpolation of the samples with ``sub`` midpoint steps per interval."""
    R, v, p = np.eye(3), np.zeros(3), np.zeros(3)
    for k in range(t.size - 1):
        h = (t[k + 1] - t[k]) / sub
        for j in range(sub):
            s = (j + 0.5) / sub
            wm = (1 - s) * w[k] + s * w[k + 1]
            am = (1 - s) * a[k] + s * a[k + 1]
            Rm = R @ so3_exp(wm * h / 2)
            acc = Rm @ am
            p = p + v * h + 0.5 * h * h * acc
            v = v + h * acc
            R = R @ so3_exp(wm * h)
    return R, v, p


def test_protocol_and_dimensions():
    m = NavModel()
    assert isinstance(m, Model)
    assert (m.name, m.n, m.dim, m.n_obs) == ("nav", 22, 21, 0)


def test_retract_difference_round_trip_batched():
    m = NavModel()
    rng = np.random.default_rng(3)
    x, _ = m.initial_belief(r_ned=[1, 2, 3], v_ned=[4, 5, 6],
                            q=quat.from_euler(0.1, -0.2, 2.5), pos_sd=1, vel_sd=1,
                            att_sd_rad=0.1)
    d = rng.normal(size=(50, N_TANGENT)) * 0.3
    X = m.retract(x, d)
    np.testing.assert_allclose(m.difference(X, x), d, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(X[:, 6:10], axis=1), 1.0, atol=1e-14)
    for i in (0, 7, 49):  # batched equals per state
        np.testing.assert_array_equal(m.retract(x, d[i]), X[i])


def _se23(x):
    """The 5 × 5 matrix [[R, v, p], [0, 1, 0], [0, 0, 1]] of a state's navigation part."""
    X = np.eye(5)
    X[:3, :3], X[:3, 3], X[:3, 4] = quat.dcm(x[6:10]), x[3:6], x[0:3]
    return X


def test_retract_is_the_left_invariant_group_exponential():
    m = NavModel()
    rng = np.random.default_rng(5)
    x, _ = m.initial_belief(r_ned=[10, -20, 3], v_ned=[4, 5, 6],
                            q=quat.from_euler(0.4, -0.2, 2.5), pos_sd=1, vel_sd=1,
                            att_sd_rad=0.1)
    for _ in range(5):
        d = rng.normal(size=N_TANGENT) * [3, 3, 3, 1, 1, 1, .5, .5, .5, *[1e-3] * 12]
        A = np.zeros((5, 5))  # ξ^ of se₂(3)
        A[:3, :3], A[:3, 3], A[:3, 4] = skew(d[6:9]), d[3:6], d[0:3]
        got = m.retract(x, d)
        np.testing.assert_allclose(_se23(got), _se23(x) @ sla.expm(A), atol=1e-12)
        np.testing.assert_array_equal(got[10:], x[10:] + d[9:])


def test_initial_belief_holds_the_ned_sds_and_ned_covariance_rotates_the_blocks():
    m = NavModel()
    q = quat.from_euler(0.3, -0.4, 2.0)
    x, P = m.initial_belief(r_ned=Z3, v_ned=Z3, q=q, pos_sd=[1.0, 2.0, 5.0],
                            vel_sd=[0.1, 0.2, 0.3], att_sd_rad=0.01)
    R = quat.dcm(q)
    np.testing.assert_allclose(P[0:3, 0:3], R.T @ np.diag([1.0, 4.0, 25.0]) @ R, atol=1e-14)
    C = ned_covariance(x, P)
    np.testing.assert_allclose(C, np.diag(np.diag(C)), atol=1e-14)
    np.testing.assert_allclose(np.sqrt(np.diag(C))[:9], [1, 2, 5, .1, .2, .3, .01, .01, .01],
                               rtol=1e-12)
    # The NED errors of a sample equal T ξ to first order: δp = R ρ_p.
    d = np.zeros(N_TANGENT)
    d[0:3] = [1e-4, -2e-4, 3e-4]
    np.testing.assert_allclose(m.retract(x, d)[0:3] - x[0:3], R @ d[0:3], rtol=1e-12)


def test_error_propagation_is_linear_at_large_attitude_errors_without_sensor_errors():
    """The left-invariant coordinates' point: without sensor-error differences the one-epoch
    error map is the linear F ξ even at 0.27 rad, and F hardly depends on the attitude."""
    m = NavModel()
    truth = trajectory("circle", np.arange(0, 201) / 200.0)
    x, _ = m.initial_belief(r_ned=[1, 2, -3], v_ned=truth.v_ned[0], q=truth.q[0], pos_sd=1,
                            vel_sd=0.1, att_sd_rad=0.01)
    e0 = (m.sensor_error_mean[0:3], m.sensor_error_mean[3:6], m.sensor_error_mean[6:9],
          m.sensor_error_mean[9:12])
    (u,) = _epochs(truth, 200.0, 1, e0)
    x1, F = m.propagate_jacobian(x, u.duration, u)
    xi = np.zeros(N_TANGENT)
    xi[0:9] = [30, -20, 10, 2, -1, 3, 0.15, -0.1, 0.2]
    r = m.difference(m.propagate(m.retract(x, xi), u.duration, u), x1) - F @ xi
    assert np.linalg.norm(r) < 1e-4 * np.linalg.norm(F @ xi)
    xr = x.copy()
    xr[6:10] = quat.from_euler(0.5, -0.3, 2.0)
    _, Fr = m.propagate_jacobian(xr, u.duration, u)
    assert np.abs(Fr - F).max() < 1e-3  # Earth rate and the gravity gradient only
    assert np.abs(Fr[0:9, 0:9] - F[0:9, 0:9]).max() < 1e-4 * np.abs(F).max()


def test_manifold_mean_is_the_point_of_zero_mean_deviation():
    m = NavModel()
    rng = np.random.default_rng(4)
    x, _ = m.initial_belief(r_ned=Z3, v_ned=Z3, q=quat.from_euler(0.3, 0.1, -3.0), pos_sd=1,
                            vel_sd=1, att_sd_rad=0.1)
    X = m.retract(x, rng.normal(size=(40, N_TANGENT)) * 0.4)
    w = rng.random(40)
    w /= w.sum()
    xm = m.mean(X, w)
    np.testing.assert_allclose(w @ m.difference(X, xm), 0.0, atol=1e-9)


def test_increments_equal_brute_force_at_ten_times_the_rate():
    fs = 819.2
    t = np.arange(0, 820) / fs
    w, a = _rate(t), _force(t)
    inc = preintegrate(t[1:], w[1:], a[1:], t0=0.0, gyro0=w[0], accel0=a[0], b_g=Z3, s_g=Z3,
                       b_a=Z3, s_a=Z3, gyro_psd=0.0, accel_psd=0.0)
    R, v, p = _brute(t, w, a, 10)
    assert np.linalg.norm(so3_log(R.T @ inc.dR)) < 1e-8
    assert np.linalg.norm(v - inc.dv) < 1e-7  # |Δv| ≈ 10 m/s
    assert np.linalg.norm(p - inc.dp) < 1e-7
    assert inc.samples == 819 and inc.dt == pytest.approx(819 / fs)


@pytest.mark.parametrize("kind", ["point", "mean"])
def test_sensor_error_jacobians_match_finite_differences(kind):
    t = np.arange(1, 201) / 200.0
    bg, sg = np.array([1e-3, -2e-3, 5e-4]), np.array([2e-3, 1e-3, -1e-3])
    ba, sa = np.array([0.02, -0.01, 0.03]), np.array([0.01, 0.012, 0.008])
    gy, ac = (1 + sg) * _rate(t) + bg, (1 + sa) * _force(t) + ba

    def run(g, a):
        return preintegrate(t, gy, ac, t0=0.0, b_g=g[:3], s_g=g[3:], b_a=a[:3], s_a=a[3:],
                            gyro_psd=0.0, accel_psd=0.0, kind=kind)

    g0, a0 = np.concatenate([bg, sg]), np.concatenate([ba, sa])
    base = run(g0, a0)
    num_g, num_a = np.zeros((9, 6)), np.zeros((6, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        rp, rm = run(g0 + e, a0), run(g0 - e, a0)
        num_g[:3, i] = (so3_log(base.dR.T @ rp.dR) - so3_log(base.dR.T @ rm.dR)) / 2e-6
        num_g[3:6, i] = (rp.dv - rm.dv) / 2e-6
        num_g[6:, i] = (rp.dp - rm.dp) / 2e-6
        rp, rm = run(g0, a0 + e), run(g0, a0 - e)
        num_a[:3, i] = (rp.dv - rm.dv) / 2e-6
        num_a[3:, i] = (rp.dp - rm.dp) / 2e-6
    ana_g = np.vstack([base.J_R_g, base.J_v_g, base.J_p_g])
    ana_a = np.vstack([base.J_v_a, base.J_p_a])
    assert np.abs(ana_g - num_g).max() < 1e-4 * np.abs(num_g).max()
    assert np.abs(ana_a - num_a).max() < 1e-4 * np.abs(num_a).max()


def test_right_jacobian_first_order():
    rng = np.random.default_rng(5)
    phi, d = rng.normal(size=3), rng.normal(size=3) * 1e-6
    lhs = so3_exp(phi + d)
    rhs = so3_exp(phi) @ so3_exp(so3_right_jacobian(phi) @ d)
    assert np.abs(lhs - rhs).max() < 1e-11


@pytest.mark.parametrize("fs", [819.2, 100.0])
def test_increment_covariance_matches_monte_carlo(fs):
    """Σ from the white-noise density equals the sample covariance of the increments of
    noisy samples, and is the same at 819.2 SPS and 100 Hz (one density, two rates)."""
    rng = np.random.default_rng(6)
    gpsd, apsd = psd_from_sample_sd(0.00375, 819.2), psd_from_sample_sd(0.0017, 819.2)
    t = np.arange(1, int(fs) + 1) / fs
    w, a = _rate(t), _force(t)
    ref = preintegrate(t, w, a, t0=0.0, b_g=Z3, s_g=Z3, b_a=Z3, s_a=Z3, gyro_psd=gpsd,
                       accel_psd=apsd, kind="mean")
    n = 400
    errs = np.empty((n, 9))
    for i in range(n):
        gn = w + rng.normal(size=w.shape) * np.sqrt(gpsd * fs)
        an = a + rng.normal(size=a.shape) * np.sqrt(apsd * fs)
        r = preintegrate(t, gn, an, t0=0.0, b_g=Z3, s_g=Z3, b_a=Z3, s_a=Z3, gyro_psd=gpsd,
                         accel_psd=apsd, kind="mean")
        errs[i] = np.concatenate([so3_log(ref.dR.T @ r.dR), r.dv - ref.dv, r.dp - ref.dp])
    C = np.cov(errs.T)
    sd_mc, sd = np.sqrt(np.diag(C)), np.sqrt(np.diag(ref.cov))
    # 400 draws: the SD of a sample SD is ~3.5 %.
    np.testing.assert_allclose(sd_mc, sd, rtol=0.15)
    nees = np.einsum("ij,jk,ik->i", errs, np.linalg.inv(ref.cov), errs)
    assert 8.0 < nees.mean() < 10.0


def test_same_density_same_covariance_at_two_rates():
    gpsd, apsd = psd_from_sample_sd(0.00375, 819.2), psd_from_sample_sd(0.0017, 819.2)
    covs = []
    for fs in (819.2, 100.0):
        t = np.arange(1, round(fs) + 1) / fs
        covs.append(preintegrate(t, _rate(t), _force(t), t0=0.0, b_g=Z3, s_g=Z3, b_a=Z3,
                                 s_a=Z3, gyro_psd=gpsd, accel_psd=apsd, kind="mean").cov)
    sd1, sd2 = np.sqrt(np.diag(covs[0])), np.sqrt(np.diag(covs[1]))
    np.testing.assert_allclose(sd1, sd2, rtol=0.02)


def _epochs(truth, fs, seconds, errors=None):
    """ImuEpochs of a truth sampled at ``fs`` Hz, 1-s epochs (ideal sensor unless errors =
    (s_a, s_g, b_a, b_g) are given)."""
    gy, ac = truth.w_ib_b, truth.f_b
    if errors is not None:
        sa, sg, ba, bg = errors
        gy, ac = (1 + sg) * gy + bg, (1 + sa) * ac + ba
    out, k0 = [], 0
    for e in range(1, seconds + 1):
        k1 = round(e * fs)
        out.append(ImuEpoch(truth.t[k0 + 1:k1 + 1], gy[k0 + 1:k1 + 1], ac[k0 + 1:k1 + 1],
                            float(truth.t[k0]), gy[k0], ac[k0]))
        k0 = k1
    return out


@pytest.mark.parametrize("scenario", ["static", "accel", "circle"])
@pytest.mark.parametrize("fs", [819.2, 50.0])
def test_ideal_sensor_navigates_the_truth(scenario, fs):
    m = NavModel(NavParams(sensor=IDEAL, sample_rate_hz=fs))
    truth = trajectory(scenario, np.arange(0, round(60 * fs) + 1) / fs)
    x, _ = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                            pos_sd=1, vel_sd=0.1, att_sd_rad=0.01)
    for u in _epochs(truth, fs, 60):
        x = m.propagate(x, u.duration, u)
    assert np.linalg.norm(x[:3] - truth.r_ned[-1]) < 5e-3
    assert np.linalg.norm(quat.attitude_error(x[6:10], truth.q[-1])) < 1e-7


def test_transition_jacobian_matches_finite_differences():
    m = NavModel()
    truth = trajectory("circle", np.arange(0, 201) / 200.0)
    rng = np.random.default_rng(1)
    x, P = m.initial_belief(r_ned=[1, 2, -3], v_ned=truth.v_ned[0], q=truth.q[0], pos_sd=1,
                            vel_sd=0.1, att_sd_rad=0.01)
    x = m.retract(x, rng.normal(size=21) * np.sqrt(np.diag(P)))
    e0 = (m.sensor_error_mean[0:3], m.sensor_error_mean[3:6], m.sensor_error_mean[6:9],
          m.sensor_error_mean[9:12])
    (u,) = _epochs(truth, 200.0, 1, e0)
    x1, F = m.propagate_jacobian(x, u.duration, u)
    np.testing.assert_array_equal(x1, m.propagate(x, u.duration, u))
    num = np.zeros_like(F)
    sd = np.sqrt(np.diag(P))
    for i in range(21):
        e = np.zeros(21)
        e[i] = h = 1e-4 * sd[i]
        xp = m.propagate(m.retract(x, e), u.duration, u)
        xm = m.propagate(m.retract(x, -e), u.duration, u)
        num[:, i] = (m.difference(xp, x1) - m.difference(xm, x1)) / (2 * h)
    # Column-scaled: an error of 1 % of one prior SD's effect at most.
    scale = np.abs(num).max(axis=0) + 1e-12
    assert np.max(np.abs(F - num) / scale) < 1e-2


def test_sensor_errors_are_corrected_to_first_order():
    """A state carrying the true sensor errors, far from the increments' linearisation point
    (no re-linearisation), navigates as the ideal sensor does, to second order."""
    fs = 200.0
    m = NavModel(NavParams(sample_rate_hz=fs, relinearize_sd=10.0))
    truth = trajectory("circle", np.arange(0, int(30 * fs) + 1) / fs)
    err = m.sensor_error_mean + 0.5 * m.sensor_error_sd * np.array([1, -1, 1] * 4)
    epochs = _epochs(truth, fs, 30, (err[0:3], err[3:6], err[6:9], err[9:12]))
    x, _ = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                            pos_sd=1, vel_sd=0.1, att_sd_rad=0.01)
    x[10:22] = err
    for u in epochs:
        m.increments(u, np.concatenate([x[:10], m.sensor_error_mean]))  # lin at the prior
        x = m.propagate(x, u.duration, u)
        x[10:22] = err  # hold the errors (the Gauss–Markov decay over 30 s is ~3e-3 of them)
    assert np.linalg.norm(x[:3] - truth.r_ned[-1]) < 0.5


def test_bad_input_is_a_clear_error():
    m = NavModel()
    x, _ = m.initial_belief(r_ned=Z3, v_ned=Z3, q=[1, 0, 0, 0], pos_sd=1, vel_sd=1,
                            att_sd_rad=0.1)
    with pytest.raises(TypeError, match="ImuEpoch"):
        m.propagate(x, 1.0, None)
    u = ImuEpoch(np.array([0.5, 1.0]), np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    with pytest.raises(ValueError, match="differs"):
        m.propagate(x, 2.0, u)
    with pytest.raises(ValueError, match="non-decreasing"):
        preintegrate(np.array([1.0, 0.5]), np.zeros((2, 3)), np.zeros((2, 3)), t0=0.0, b_g=Z3,
                     s_g=Z3, b_a=Z3, s_a=Z3, gyro_psd=0.0, accel_psd=0.0)


def test_split_epochs_covers_every_sample_once_and_chains_the_boundaries():
    from sinsd.models.nav import split_epochs

    t = np.array([0.0, 0.3, 0.6, 0.9, 1.0, 1.4, 3.2, 3.5])
    g = np.arange(24, dtype=float).reshape(8, 3)
    eps = split_epochs(t, g, -g, t0=0.0)
    assert [list(e.t) for e in eps] == [[0.3, 0.6, 0.9, 1.0], [1.4], [3.2, 3.5]]
    assert [e.t0 for e in eps] == [0.0, 1.0, 1.4]
    assert eps[0].gyro0 is None and np.array_equal(eps[1].gyro0, g[4])
    assert np.array_equal(eps[2].accel0, -g[5])


def test_second_order_moments_are_those_of_the_bch_term():
    """μ and Q₂ against the sample moments of b = ½ ad_a c (a = F_nn ξ_n, c = F_ne δe) of
    Gaussian draws, and b itself against the one-epoch map's residual f(x ⊕ ξ) ⊖ f(x) − F ξ
    with large body-frame errors and gyro-bias errors."""
    m = NavModel(NavParams(relinearize_sd=np.inf))  # the first-order corrected increments
    truth = trajectory("circle", np.arange(0, 201) / 200.0)
    x, P = m.initial_belief(r_ned=[1, 2, -3], v_ned=truth.v_ned[0], q=truth.q[0], pos_sd=300,
                            vel_sd=20, att_sd_rad=0.1)
    P[DBG_, DBG_] = np.eye(3) * 1e-5  # gyro biases of 3 mrad/s
    P[0:3, 18:21] = P[18:21, 0:3] = 0.5 * np.sqrt(300**2 * 1e-5) * np.eye(3)  # correlated
    e0 = (m.sensor_error_mean[0:3], m.sensor_error_mean[3:6], m.sensor_error_mean[6:9],
          m.sensor_error_mean[9:12])
    (u,) = _epochs(truth, 200.0, 1, e0)
    x1, F = m.propagate_jacobian(x, u.duration, u)
    mu, Q2 = m.second_order_moments(F, P)

    def bch(xi):
        a, c = xi[..., :9] @ F[:9, :9].T, xi[..., 9:] @ F[:9, 9:].T
        ap, av, at = a[..., 0:3], a[..., 3:6], a[..., 6:9]
        cp, cv, ct = c[..., 0:3], c[..., 3:6], c[..., 6:9]
        x_ = np.cross
        return 0.5 * np.concatenate([x_(at, cp) + x_(ap, ct), x_(at, cv) + x_(av, ct),
                                     x_(at, ct)], axis=-1)

    rng = np.random.default_rng(8)
    xi = rng.multivariate_normal(np.zeros(N_TANGENT), P, size=200_000)
    b = bch(xi)
    sd = np.sqrt(np.diag(Q2)[:9])
    assert np.all(np.abs(b.mean(axis=0) - mu[:9]) < 5 * sd / np.sqrt(xi.shape[0]) + 1e-12)
    np.testing.assert_allclose(np.cov(b.T), Q2[:9, :9], rtol=0.03, atol=0.03 * sd.max() ** 2)
    assert np.abs(mu).max() > 0 and np.all(Q2[9:] == 0)
    one = np.zeros(N_TANGENT)
    one[:9] = [300, -200, 100, 20, -10, 30, 0.15, -0.1, 0.2]
    one[18:21] = [3e-3, -3e-3, 2e-3]
    r = m.difference(m.propagate(m.retract(x, one), u.duration, u), x1) - F @ one
    np.testing.assert_allclose(r[:6], bch(one)[:6], atol=0.25 * np.abs(bch(one)[:6]).max())
