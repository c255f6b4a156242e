"""Every Gaussian filter runs the nav model: with ideal sensors on the manoeuvring scenarios
each stays on the truth (the paper model's epoch means do not; see docs/nav-model.md)."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import make_filter
from sinsd.models.nav import ImuEpoch, NavModel, NavParams
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory

IDEAL = SensorErrors(accel_noise_sd=0.0, gyro_noise_sd=0.0, accel_scale_mean=0.0,
                     gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0)
FS = 200.0


def _epochs(truth, seconds):
    out, k0 = [], 0
    for e in range(1, seconds + 1):
        k1 = round(e * FS)
        out.append(ImuEpoch(truth.t[k0 + 1:k1 + 1], truth.w_ib_b[k0 + 1:k1 + 1],
                            truth.f_b[k0 + 1:k1 + 1], float(truth.t[k0]), truth.w_ib_b[k0],
                            truth.f_b[k0]))
        k0 = k1
    return out


@pytest.fixture(scope="module", params=["copter", "car"])
def case(request):
    truth = trajectory(request.param, np.arange(0, int(60 * FS) + 1) / FS)
    return truth, _epochs(truth, 60)


@pytest.mark.parametrize("name", ["ekf", "ukf", "ckf", "sckf"])
def test_ideal_sensor_position_error_below_half_a_metre_at_60_s(case, name):
    truth, epochs = case
    m = NavModel(NavParams(sensor=IDEAL, sample_rate_hz=FS))
    f = make_filter(name, m)
    # A small attitude SD: a sigma-point mean averages C(δθ) f over the points, which
    # lowers the expected vertical specific force by ~σ²g and sinks the mean by σ²g t²/2
    # (0.44 m in 60 s at σ = 5 mrad) — the belief's right answer, not an integration error.
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=1.0, vel_sd=0.05, att_sd_rad=1e-3)
    P0[9:, 9:] = np.diag(np.full(12, 1e-12))  # ideal sensor: its errors are known
    b = f.initialize(x0, P0)
    for u in epochs:
        b, d = f.step(b, u.duration, np.zeros(0), np.zeros((0, 0)), u=u)
        assert d.innovation.size == 0 and np.isfinite(d.min_factor_diag)
    x, P = f.mean_cov(b)
    assert np.linalg.norm(x[:3] - truth.r_ned[-1]) < 0.5
    assert P.shape == (21, 21) and np.all(np.linalg.eigvalsh(P) > 0)


def test_particle_filters_refuse_an_input_for_the_paper_model():
    from sinsd.models.paper import SinsModel

    m = SinsModel()
    rng = np.random.default_rng(0)
    for name in ("pf", "mpf"):
        f = make_filter(name, m, particles=10)
        b = f.initialize(np.r_[np.zeros(6), 1.0, np.zeros(21)], np.eye(28) * 1e-6, rng=rng)
        with pytest.raises(ValueError, match="no epoch input"):
            f.predict(b, 1.0, u=object(), rng=rng)
