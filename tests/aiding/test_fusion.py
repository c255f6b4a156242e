"""GNSS fusion on the simulated copter with Table 1 errors: each fix fused at its measurement
time behind a receive delay; a 50-m glitch rejected and counted; a 30-s outage dead-reckoned
with an honest σ and recovered; every fix accounted for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd.aiding.checks import GnssCheckLimits
from sinsd.aiding.fusion import AidingSettings, GnssFusion
from sinsd.aiding.gnss import NavGnssMeasurement
from sinsd.earth import earth_rate_ned
from sinsd.filters import make_filter
from sinsd.models.nav import NavModel, NavParams, ned_covariance, split_epochs
from sinsd.sensors import SensorErrors
from sinsd.sim.gnss import GnssSim, GnssSimSettings
from sinsd.sim.truth import trajectory
from tests.aiding.imu_samples import noisy_imu

ORIGIN = (56.47, 84.95, 150.0)
FS, T = 100.0, 120.0
GLITCH = (40.0, 43.0)
OUTAGE = (60.0, 90.0)


def _truth(t):
    return trajectory("copter", t, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2])


@pytest.fixture(scope="module")
def flown():
    sensor = SensorErrors()
    truth = _truth(np.arange(0, int(T * FS) + 1) / FS)
    rng = np.random.default_rng(2024)
    m = NavModel(NavParams(sensor=sensor, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2]))
    gy, ac = noisy_imu(truth, sensor, rng, FS)
    sim = GnssSim(_truth, ORIGIN, rng, GnssSimSettings(
        delay_s=0.11, outages=[OUTAGE], glitches=[(*GLITCH, (50.0, 0.0, 0.0))]))
    f = make_filter("ekf", m)
    x0, P0 = m.initial_belief(r_ned=truth.r_ned[0] + rng.normal(0, 2, 3), v_ned=truth.v_ned[0],
                              q=truth.q[0], pos_sd=3.0, vel_sd=0.3, att_sd_rad=0.02)
    b = f.initialize(x0, P0)
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings(checks=GnssCheckLimits(check_pass_s=2.0)))
    rows, records = [], []
    for u in split_epochs(truth.t, gy, ac, t0=0.0):
        # The runtime closes an epoch once the fixes measured inside it can have arrived.
        fusion.offer(sim.fixes_until(float(u.t[-1]) + 0.2))
        b = fusion.epoch(b, u)
        records += fusion.innovations
        x, P = f.mean_cov(b)
        C = ned_covariance(x, P)  # the tangent's ρ_p is body-frame
        k = round(u.t[-1] * FS)
        rows.append((float(u.t[-1]), float(np.linalg.norm(x[:2] - truth.r_ned[k, :2])),
                     math.sqrt(C[0, 0] + C[1, 1])))
    return np.array(rows), records, fusion


def test_aided_error_stays_at_the_fix_noise(flown):
    rows, _, _ = flown
    t, err, _ = rows.T
    aided = (t > 5.0) & ((t < OUTAGE[0]) | (t > OUTAGE[1] + 5.0))
    assert err[aided].max() < 2.0 and np.sqrt(np.mean(err[aided] ** 2)) < 1.0


def test_glitch_is_rejected_counted_and_not_followed(flown):
    rows, records, fusion = flown
    pos = [r for r in records if r.kind == "position"]
    in_glitch = [r for r in pos if GLITCH[0] <= r.t < GLITCH[1]]
    assert len(in_glitch) == 15 and all(r.rejected for r in in_glitch)
    assert not any(r.rejected for r in pos if not GLITCH[0] <= r.t < GLITCH[1] + 0.5)
    assert fusion.counters["rejected.position"] == 15
    assert fusion.counters["reset.position"] == 0  # 3 s is shorter than reset_after_s
    t, err, _ = rows.T
    assert err[(t >= GLITCH[0]) & (t <= GLITCH[1] + 1)].max() < 2.0


def test_outage_is_dead_reckoned_with_an_honest_sigma_and_recovered(flown):
    rows, _, fusion = flown
    t, err, sd = rows.T
    out = (t > OUTAGE[0] + 1) & (t <= OUTAGE[1])
    assert sd[out][-1] > 3 * sd[(t > 20) & (t < 40)].mean()  # σ grows while dead-reckoning
    assert np.all(err[out] < 3.0 * sd[out])
    after = (t > OUTAGE[1] + 3) & (t < OUTAGE[1] + 10)
    assert err[after].max() < 2.0
    assert fusion.seconds_since_fused(float(t[-1])) < 1.0


def test_every_fix_is_accounted_for(flown):
    _, _, fusion = flown
    c = fusion.counters
    handled = (c["fused.position"] + c["rejected.position"] + c["not_trusted"] + c["late"]
               + len(fusion._pending))
    assert c["received"] == handled
    assert c["late"] == 0


@pytest.mark.parametrize("kind", ["position", "velocity"])
def test_reset_sets_the_block_to_the_fix_in_ned(kind):
    """A reset puts the state at the fix and that block's NED covariance at the fix's
    (the tangent's body-frame block Cᵀ R C), with no cross-covariances."""
    m = NavModel(NavParams(lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2]))
    f = make_filter("ekf", m)
    q = np.array([0.9, 0.1, -0.2, 0.37])
    x0, P0 = m.initial_belief(r_ned=[5.0, -3.0, 1.0], v_ned=[1.0, 2.0, 0.0], q=q,
                              pos_sd=[3.0, 4.0, 6.0], vel_sd=[0.3, 0.2, 0.5], att_sd_rad=0.05)
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings())
    h = NavGnssMeasurement(kind, np.array([0.5, 0.1, -0.2]), np.array([0.1, 0.0, 0.2]),
                           earth_rate_ned(math.radians(ORIGIN[0])))
    y = np.array([10.0, 20.0, -1.0]) if kind == "position" else np.array([3.0, -1.0, 0.2])
    R = np.diag([1.0, 2.25, 4.0]) if kind == "position" else np.diag([0.09, 0.16, 0.25])
    R[0, 1] = R[1, 0] = 0.2 * math.sqrt(R[0, 0] * R[1, 1])
    x, P = f.mean_cov(fusion._reset(f.initialize(x0, P0), kind, y, R, h, None))
    np.testing.assert_allclose(h.observe(x), y, atol=1e-12)
    C = ned_covariance(x, P)
    blk = slice(0, 3) if kind == "position" else slice(3, 6)
    np.testing.assert_allclose(C[blk, blk], R, atol=1e-12)
    rest = np.ones(21, bool)
    rest[blk] = False
    np.testing.assert_array_equal(P[blk][:, rest], 0.0)
