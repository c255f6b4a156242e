"""A fix with a ground speed and course but no vertical speed (MAVLink GPS_RAW_INT without a
GLOBAL_POSITION_INT) is fused as a 2-D north/east velocity, in both models (docs/aiding.md)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sinsd.aiding.checks import GnssCheckLimits
from sinsd.aiding.fusion import AidingSettings, GnssFusion
from sinsd.aiding.gnss import NavGnssMeasurement, PaperGnssMeasurement
from sinsd.aiding.timing import MeanSpan
from sinsd.earth import earth_rate_ned
from sinsd.filters import make_filter
from sinsd.models.nav import NavModel, NavParams, ned_covariance, split_epochs
from sinsd.models.paper import ModelParams, SinsModel, initial_state
from sinsd.sensors import SensorErrors
from sinsd.sim.gnss import GnssSim
from sinsd.sim.truth import trajectory
from tests.aiding.imu_samples import noisy_imu

ORIGIN = (56.47, 84.95, 150.0)
FS, T = 100.0, 6.0
W_IE = earth_rate_ned(math.radians(ORIGIN[0]))


def _truth(t):
    return trajectory("copter", t, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2])


def _imu(sensor: SensorErrors, truth, rng):
    return noisy_imu(truth, sensor, rng, FS)


def _blank(fix, rows: slice):
    """The fix with the velocity components ``rows`` unknown (NaN)."""
    v = np.array(fix.velocity_ned_mps, float)
    v[rows] = math.nan
    return dataclasses.replace(fix, velocity_ned_mps=v)


def _fly(model: str, velocity: str):
    """(horizontal velocity errors m/s at each epoch's end, records, fusion) of a 6-s copter
    flight started 1 m/s off in north, with fixes carrying ``velocity``: "full" (NED), "ne"
    (down unknown) or "none" (position only)."""
    sensor = SensorErrors()
    truth = _truth(np.arange(0, int(T * FS) + 1) / FS)
    rng = np.random.default_rng(11)
    gy, ac = _imu(sensor, truth, rng)
    sim = GnssSim(_truth, ORIGIN, rng)
    v0 = truth.v_ned[0] + np.array([1.0, 0.0, 0.0])
    settings = AidingSettings(checks=GnssCheckLimits(check_pass_s=0.0), zero_velocity=False)
    if model == "nav":
        m = NavModel(NavParams(sensor=sensor, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2]))
        f = make_filter("ekf", m)
        x0, P0 = m.initial_belief(r_ned=truth.r_ned[0], v_ned=v0, q=truth.q[0], pos_sd=2.0,
                                  vel_sd=1.0, att_sd_rad=0.02)
        fusion = GnssFusion(m, f, ORIGIN, settings)
        epochs = split_epochs(truth.t, gy, ac, t0=0.0)
    else:
        m = SinsModel(ModelParams(sensor=sensor, lat0_rad=math.radians(ORIGIN[0]),
                                  h0_m=ORIGIN[2], q_accel=0.1, q_gyro=1e-3))
        f = make_filter("ekf", m)
        x0, P0 = initial_state(m, r_ned=truth.r_ned[0], v_ned=v0, q=truth.q[0],
                               y0=np.concatenate([ac[0], gy[0]]), pos_sd=2.0, vel_sd=1.0,
                               att_sd_rad=0.02)
        floor = np.full(6, 5e-5)
        fusion = GnssFusion(m, f, ORIGIN, settings,
                            obs_cov=lambda n: m.obs_noise_cov(n, floor_sd=floor))
        epochs = []
        for k in range(1, int(T) + 1):
            sel = (truth.t > k - 1) & (truth.t <= k)
            epochs.append(MeanSpan(float(k - 1), float(k), truth.t[sel], gy[sel], ac[sel]))
    b = f.initialize(x0, P0)
    blank = {"ne": slice(2, 3), "none": slice(0, 3), "full": slice(0, 0)}[velocity]
    errs, records = [], []
    for u in epochs:
        t_end = float(u.t[-1])
        fusion.offer([_blank(fx, blank) for fx in sim.fixes_until(t_end + 0.2)])
        b = fusion.epoch(b, u)
        records += fusion.innovations
        x, _ = f.mean_cov(b)
        v = x[3:6]
        errs.append(float(np.linalg.norm(v[:2] - truth.v_ned[round(t_end * FS), :2])))
    return np.array(errs), records, fusion


@pytest.mark.parametrize("model", ["nav", "paper"])
def test_ground_speed_and_course_correct_the_horizontal_velocity(model):
    """With position alone a 1 m/s velocity error lingers (velocity is observed only through
    the position's drift); the 2-D velocity removes it in the first epoch and tracks as well
    as a full NED velocity does. Each fix gives one 2-component ``velocity_ne`` record,
    counted as a fused velocity."""
    ne, recs, fusion = _fly(model, "ne")
    full, _, _ = _fly(model, "full")
    pos_only, _, _ = _fly(model, "none")
    assert ne[0] < 0.3 < 0.7 < pos_only[0]
    rms = {k: float(np.sqrt(np.mean(e**2))) for k, e in
           (("ne", ne), ("full", full), ("none", pos_only))}
    assert abs(rms["ne"] - rms["full"]) < 0.05 and rms["ne"] < 0.7 * rms["none"], rms
    vel = [r for r in recs if r.kind.startswith("velocity")]
    assert vel and {r.kind for r in vel} == {"velocity_ne"}
    assert all(r.innovation.shape == (2,) and r.variance.shape == (2,) for r in vel)
    c = fusion.counters
    assert c["fused.velocity"] == sum(not r.rejected for r in vel) > 5 * (T - 2)
    assert c["fused.position"] == c["fused.velocity"]


def test_horizontal_velocity_is_the_velocity_s_first_two_rows():
    rng = np.random.default_rng(5)
    m = NavModel()
    x, _ = m.initial_belief(r_ned=rng.normal(0, 5, 3), v_ned=rng.normal(0, 3, 3),
                            q=np.array([0.9, 0.1, -0.2, 0.37]) / 1.0035, pos_sd=1, vel_sd=1,
                            att_sd_rad=0.1)
    ell, gyro = np.array([0.3, -0.2, 0.1]), np.array([0.1, -0.3, 0.2])
    full, ne = (NavGnssMeasurement(k, ell, gyro, W_IE) for k in ("velocity", "velocity_ne"))
    assert ne.dim == 2
    np.testing.assert_array_equal(ne.observe(x), full.observe(x)[:2])
    np.testing.assert_array_equal(ne.jacobian(x), full.jacobian(x)[:2])
    xp = np.zeros(28)
    xp[3:6], xp[6:10], xp[13:16] = [1.0, 2.0, -0.5], [1.0, 0, 0, 0], [0.1, 0.2, 0.3]
    pf, pn = PaperGnssMeasurement("velocity", ell), PaperGnssMeasurement("velocity_ne", ell)
    assert pn.dim == 2
    np.testing.assert_array_equal(pn.observe(xp), pf.observe(xp)[:2])
    np.testing.assert_array_equal(pn.jacobian(np.stack([xp, xp])),
                                  pf.jacobian(np.stack([xp, xp]))[:, :2])


def test_reset_to_a_horizontal_velocity_keeps_the_down_velocity():
    """A reset from a north/east velocity sets those two and their covariance; the down
    velocity keeps its mean and variance."""
    m = NavModel(NavParams(lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2]))
    f = make_filter("ekf", m)
    q = np.array([0.9, 0.1, -0.2, 0.37])
    x0, P0 = m.initial_belief(r_ned=[5.0, -3.0, 1.0], v_ned=[1.0, 2.0, 0.7], q=q,
                              pos_sd=[3.0, 4.0, 6.0], vel_sd=[0.3, 0.2, 0.5], att_sd_rad=0.05)
    b0 = f.initialize(x0, P0)
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings())
    h = NavGnssMeasurement("velocity_ne", np.zeros(3), np.zeros(3), W_IE)
    y, R = np.array([3.0, -1.0]), np.diag([0.09, 0.16])
    x, P = f.mean_cov(fusion._reset(b0, "velocity_ne", y, R, h, None))
    np.testing.assert_allclose(h.observe(x), y, atol=1e-12)
    C, C0 = ned_covariance(x, P), ned_covariance(x0, P0)
    np.testing.assert_allclose(C[3:5, 3:5], R, atol=1e-12)
    assert x[5] == pytest.approx(x0[5]) and C[5, 5] == pytest.approx(C0[5, 5])
