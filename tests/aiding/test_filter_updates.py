"""Every filter conditions a nav belief on a GNSS measurement (the ``measurement`` argument of
``update``): with no lever arm the position measurement is linear and each Gaussian filter's
update is the Kalman filter's; an aided copter run stays on the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd.aiding.gnss import NavGnssMeasurement
from sinsd.earth import earth_rate_ned
from sinsd.filters import make_filter
from sinsd.models.nav import NavModel, NavParams, split_epochs
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory
from tests.aiding.imu_samples import noisy_imu

W_IE = earth_rate_ned(math.radians(56.47))
GAUSSIAN = ["ekf", "ukf", "ckf", "sckf"]


def _belief(m: NavModel):
    x0, P0 = m.initial_belief(r_ned=np.array([1.0, 2.0, -3.0]), v_ned=np.array([4.0, 0, 0]),
                              q=np.array([1.0, 0, 0, 0]), pos_sd=5.0, vel_sd=0.5,
                              att_sd_rad=0.02)
    return x0, P0


@pytest.mark.parametrize("name", GAUSSIAN)
def test_linear_position_update_equals_the_kalman_filter(name):
    m = NavModel()
    x0, P0 = _belief(m)
    h = NavGnssMeasurement("position", np.zeros(3), np.zeros(3), W_IE)
    R = np.diag([1.0, 1.0, 4.0])
    y = x0[:3] + np.array([2.0, -1.0, 3.0])
    f = make_filter(name, m)
    b, d = f.update(f.initialize(x0, P0), y, R, measurement=h)
    x, P = f.mean_cov(b)
    H = h.jacobian(x0)
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(m.difference(x, x0), K @ (y - x0[:3]), atol=1e-9)
    np.testing.assert_allclose(P, P0 - K @ S @ K.T, atol=1e-9)
    np.testing.assert_allclose(d.innovation, y - x0[:3], atol=1e-12)
    assert d.nis == pytest.approx(float((y - x0[:3]) @ np.linalg.solve(S, y - x0[:3])))


class _PaperPosition:
    """The paper state's NED position (its first three components), a linear measurement."""

    dim = 3

    def observe(self, x):
        return np.asarray(x)[..., :3]

    def jacobian(self, x):
        return np.eye(3, 28)


def _paper_prior():
    """The paper model level at rest, 5 m / 0.5 m/s / 0.02 rad prior SDs: (model, x0, P0)."""
    from sinsd.models.paper import SinsModel, initial_state

    m = SinsModel()
    x0, P0 = initial_state(m, r_ned=np.zeros(3), v_ned=np.zeros(3),
                           q=np.array([1.0, 0, 0, 0]), y0=np.array([0, 0, -9.8, 0, 0, 0]),
                           pos_sd=5.0, vel_sd=0.5, att_sd_rad=0.02)
    return m, x0, P0


def test_particle_filter_weights_by_the_measurement():
    m, x0, P0 = _paper_prior()
    f = make_filter("pf", m, particles=4000)
    rng = np.random.default_rng(5)
    b = f.initialize(x0, P0, rng=rng)
    y = x0[:3] + np.array([4.0, 0.0, 0.0])
    b, d = f.update(b, y, np.eye(3), rng=rng, measurement=_PaperPosition())
    x, _ = f.mean_cov(b)
    # The Kalman answer moves north by 4·25/26 = 3.85 m; 4000 particles get it within ~0.25 m.
    assert x[0] - x0[0] == pytest.approx(4.0 * 25 / 26, abs=0.25)
    assert d.ess is not None and d.ess < 4000


def test_mpf_on_the_paper_model_updates_with_a_measurement():
    m, x0, P0 = _paper_prior()
    f = make_filter("mpf", m, particles=50)
    rng = np.random.default_rng(5)
    b = f.initialize(x0, P0, rng=rng)
    y = x0[:3] + np.array([4.0, 0.0, 0.0])
    b, d = f.update(b, y, np.eye(3), rng=rng, measurement=_PaperPosition())
    x, P = f.mean_cov(b)
    # r is a Kalman state of every particle: the Kalman answer, 4·25/26 m north, σ² 25/26.
    assert x[0] - x0[0] == pytest.approx(4.0 * 25 / 26, abs=1e-6)
    assert P[0, 0] == pytest.approx(25 / 26, rel=1e-6)
    np.testing.assert_allclose(d.innovation, y - x0[:3], atol=1e-9)


@pytest.mark.parametrize("name", ["ekf", "sckf"])
def test_gnss_aided_copter_stays_on_the_truth(name):
    fs = 100.0
    sensor = SensorErrors()
    truth = trajectory("copter", np.arange(0, int(60 * fs) + 1) / fs)
    rng = np.random.default_rng(11)
    m = NavModel(NavParams(sensor=sensor, sample_rate_hz=819.2))
    gy, ac = noisy_imu(truth, sensor, rng, fs)
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0] + rng.normal(0, 1.0, 3),
                              v_ned=truth.v_ned[0], q=truth.q[0], pos_sd=1.0, vel_sd=0.1,
                              att_sd_rad=0.01)
    f = make_filter(name, m)
    b = f.initialize(x0, P0)
    errs = []
    for u in split_epochs(truth.t, gy, ac, t0=0.0):
        b = f.predict(b, u.duration, u=u)
        k = round(u.t[-1] * fs)
        h = NavGnssMeasurement("position", np.zeros(3), gy[k], W_IE)
        y = truth.r_ned[k] + rng.normal(0, 1.5, 3)
        b, _ = f.update(b, y, np.eye(3) * 1.5**2, measurement=h)
        hv = NavGnssMeasurement("velocity", np.zeros(3), gy[k], W_IE)
        b, _ = f.update(b, truth.v_ned[k] + rng.normal(0, 0.1, 3), np.eye(3) * 0.01,
                        measurement=hv)
        errs.append(np.linalg.norm(f.mean_cov(b)[0][:3] - truth.r_ned[k]))
    # Unaided, these errors drift by kilometres in a minute; aided they stay at the fix noise.
    assert max(errs[10:]) < 5.0 and np.sqrt(np.mean(np.square(errs[10:]))) < 2.5
