"""GNSS fusion into the paper model (28 states, the epoch's mean IMU reading its observation)
on the simulated copter with Table 1 errors: 1-s epochs cut at each fix's measurement time
(5 Hz behind a 0.11-s delay), each span predicted and updated with its own samples' mean.
Every Gaussian filter and the MPF stay at the fix noise where dead reckoning drifts by tens
of metres; a 50-m glitch is rejected and not followed.

The bootstrap PF is not among them: on 28 states with a span's mean reading (R = σ²/K) its
weights collapse onto one particle within seconds (docs/aiding.md)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sinsd.aiding.checks import GnssCheckLimits
from sinsd.aiding.fusion import AidingSettings, GnssFusion, span_mean_cov
from sinsd.aiding.gnss import PaperGnssMeasurement
from sinsd.aiding.timing import MeanSpan
from sinsd.filters import make_filter
from sinsd.models.paper import ModelParams, SinsModel, initial_state
from sinsd.models.paper_span import SpanSinsModel
from sinsd.sensors import SensorErrors
from sinsd.sim.gnss import GnssSim, GnssSimSettings
from sinsd.sim.truth import trajectory
from tests.aiding.imu_samples import noisy_imu

ORIGIN = (56.47, 84.95, 150.0)
FS, T = 100.0, 12.0
GLITCH = (6.0, 8.0)
BOUND_M = 3.0  # aided position error bound; dead reckoning leaves it within seconds
OPTIONS = {"mpf": {"particles": 60}}


def _truth(t):
    return trajectory("copter", t, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2])


def _fly(name: str, *, aided: bool = True, span: bool = False, outage_from: float | None = None):
    """(errors (K,) m at each epoch's end, counters, fusion) of one 12-s copter flight: the
    28-state model, or with ``span`` the span-mean model (spans of at most 0.1 s); with
    ``outage_from`` no fixes from that time on."""
    sensor = SensorErrors()
    truth = _truth(np.arange(0, int(T * FS) + 1) / FS)
    rng = np.random.default_rng(7)
    # Process noise for a manoeuvring copter: its specific force and rate change by ~1 m/s²
    # and ~0.3 rad/s within a second, far beyond the model's defaults (1e-4, 1e-6).
    p = ModelParams(sensor=sensor, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2],
                    q_accel=0.1, q_gyro=1e-3)
    m = SpanSinsModel(p) if span else SinsModel(p)
    gy, ac = noisy_imu(truth, sensor, rng, FS)
    sim = GnssSim(_truth, ORIGIN, rng, GnssSimSettings(
        delay_s=0.11, glitches=[(*GLITCH, (50.0, 0.0, 0.0))],
        outages=[] if outage_from is None else [(outage_from, T + 1.0)]))
    f = make_filter(name, m, **OPTIONS.get(name, {}))
    frng = np.random.default_rng(1)
    x0, P0 = initial_state(m, r_ned=truth.r_ned[0] + rng.normal(0, 1.0, 3),
                           v_ned=truth.v_ned[0], q=truth.q[0],
                           y0=np.concatenate([ac[0], gy[0]]), pos_sd=2.0, vel_sd=0.3,
                           att_sd_rad=0.02)
    b = f.initialize(x0, P0, rng=frng)
    floor = np.full(6, 5e-5)
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings(checks=GnssCheckLimits(check_pass_s=0.0)),
                        obs_cov=lambda n: m.obs_noise_cov(n, floor_sd=floor))
    errs = []
    for k in range(1, int(T) + 1):
        sel = (truth.t > k - 1) & (truth.t <= k)
        span = MeanSpan(float(k - 1), float(k), truth.t[sel], gy[sel], ac[sel])
        if aided:
            # The runtime closes an epoch once the fixes measured inside it can have arrived.
            fusion.offer(sim.fixes_until(k + 0.2))
            b = fusion.epoch(b, span, rng=frng)
        else:
            b = f.predict(b, span.duration, rng=frng)
            b, _ = f.update(b, span.y, fusion.steps.obs_cov(span.count), rng=frng)
        x, _ = f.mean_cov(b)
        errs.append(float(np.linalg.norm(x[:3] - truth.r_ned[round(k * FS)])))
    return np.array(errs), fusion.counters, fusion


def test_dead_reckoning_leaves_the_bound():
    errs, _, _ = _fly("ekf", aided=False)
    assert errs.max() > 5 * BOUND_M


@pytest.mark.parametrize("span", [False, True], ids=["28", "span"])
@pytest.mark.parametrize("name", ["ekf", "ukf", "ckf", "sckf", "mpf"])
def test_every_filter_stays_on_the_truth_and_rejects_the_glitch(name, span):
    errs, c, _ = _fly(name, span=span)
    assert errs.max() < BOUND_M, np.round(errs, 2)
    # the glitch's 10 fixes are gated out, the others fused
    assert c["rejected.position"] >= 9
    assert c["fused.position"] >= 5 * T - 12
    assert c["reset.position"] == 0 and c["late"] == 0


def test_lever_arm_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    x = np.zeros(28)
    x[0:3], x[3:6] = rng.normal(0, 5, 3), rng.normal(0, 2, 3)
    q = rng.normal(size=4)
    x[6:10] = q / np.linalg.norm(q) * 1.01  # off the unit sphere: C/|Q|² is still a rotation
    x[13:16] = rng.normal(0, 0.5, 3)
    for kind in ("position", "velocity"):
        h = PaperGnssMeasurement(kind, np.array([0.3, -0.2, 0.1]))
        H = h.jacobian(x)
        num = np.zeros_like(H)
        for j in range(28):
            d = np.zeros(28)
            d[j] = 1e-6
            num[:, j] = (h.observe(x + d) - h.observe(x - d)) / 2e-6
        np.testing.assert_allclose(H, num, atol=1e-7)
        np.testing.assert_allclose(h.jacobian(np.stack([x, x])), np.stack([H, H]))


def test_span_mean_covariance_is_the_random_walks():
    """The variance of a span's mean of a random walk about its end value: against 20 000
    simulated walks (the estimate's SE is 1 %, the bound 4 %), and q T / 3 for many evenly
    spread samples."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 0.2, 17))
    t_end = 0.21
    q = 2.5
    # W(t_end) − W(t_i) for each draw: increments of the walk backwards from t_end.
    grid = np.r_[t_end, t[::-1]]
    steps = rng.normal(0.0, 1.0, (20000, t.size)) * np.sqrt(q * -np.diff(grid))
    dev = np.cumsum(steps, axis=1).mean(axis=1)
    C = span_mean_cov(q, 1e-3 * q, t, t_end)
    assert C.shape == (6, 6) and np.count_nonzero(C - np.diag(np.diag(C))) == 0
    assert np.var(dev) == pytest.approx(C[0, 0], rel=0.04)
    assert C[3, 3] == pytest.approx(1e-3 * C[0, 0])
    even = np.linspace(0.0, 1.0, 2001)[1:]
    assert span_mean_cov(q, q, even, 1.0)[0, 0] == pytest.approx(q / 3, rel=1e-3)
    assert not span_mean_cov(q, q, np.array([]), 1.0).any()


def _level_epoch(m: SinsModel):
    """(EKF, x₀, P₀, a 1-s span of 100 noisy samples) for a level, slowly moving start."""
    f = make_filter("ekf", m)
    y0 = np.array([0.1, 0.0, -9.8, 0.01, 0.0, 0.02])
    x0, P0 = initial_state(m, r_ned=np.zeros(3), v_ned=np.array([1.0, 0, 0]),
                           q=np.array([1.0, 0, 0, 0]), y0=y0, pos_sd=2.0, vel_sd=0.3,
                           att_sd_rad=0.02)
    rng = np.random.default_rng(0)
    t = np.arange(1, 101) / 100.0
    gy = y0[3:] + rng.normal(0, 1e-3, (100, 3))
    ac = y0[:3] + rng.normal(0, 1e-2, (100, 3))
    return f, x0, P0, MeanSpan(0.0, 1.0, t, gy, ac)


def test_an_epoch_without_a_fix_is_one_step_with_the_epochs_mean():
    m = SinsModel()
    f, x0, P0, span = _level_epoch(m)
    t, gy = span.t, span.gyro
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings(zero_velocity=False))
    b = fusion.epoch(f.initialize(x0, P0), span)
    R = m.obs_noise_cov(100) + span_mean_cov(m.params.q_accel, m.params.q_gyro, t, 1.0)
    assert R[0, 0] > 2 * m.obs_noise_cov(100)[0, 0]  # the walk's term is not negligible
    ref, _ = f.update(f.predict(f.initialize(x0, P0), 1.0), span.y, R)
    np.testing.assert_allclose(f.mean_cov(b)[0], f.mean_cov(ref)[0], atol=1e-12)
    # cut in two: each part's samples, each part's mean
    a, rest = span.cut(0.37)
    assert a.count == 37 and rest.count == 63 and a.t_end == rest.t0 == 0.37
    np.testing.assert_allclose(a.y[3:], gy[:37].mean(axis=0))


def test_span_means_dead_reckon_where_the_end_values_drift():
    """Fixes stop at 6 s: the span-mean model, whose readings pin each span's mean specific
    force and rate, holds the position through the remaining 6 s far better than the
    28-state model, which observes the mean as the end value."""
    plain, _, _ = _fly("ekf", span=False, outage_from=6.0)
    span, _, _ = _fly("ekf", span=True, outage_from=6.0)
    assert span[5] < BOUND_M and plain[5] < BOUND_M  # aided up to the outage
    assert span[-1] < plain[-1] / 3, (span[-1], plain[-1])


def test_a_span_model_epoch_is_pieces_of_at_most_the_max_span():
    m = SpanSinsModel(max_span_s=0.1)
    f, x0, P0, span = _level_epoch(m)
    t, gy, ac = span.t, span.gyro, span.accel
    pieces = span.pieces(0.1)
    assert [p.count for p in pieces] == [10] * 10
    assert all(p.duration <= 0.1 + 1e-12 for p in pieces)
    assert pieces[0].t0 == 0.0 and pieces[-1].t_end == 1.0
    assert all(a.t_end == b.t0 for a, b in itertools.pairwise(pieces))
    fusion = GnssFusion(m, f, ORIGIN, AidingSettings(zero_velocity=False))
    b = fusion.epoch(f.initialize(x0, P0), span)
    ref = f.initialize(x0, P0)
    for p in pieces:  # mean samples: R is the sensor's over the piece's count alone
        ref, _ = f.update(f.predict(ref, p.duration), p.y, m.obs_noise_cov(p.count))
    np.testing.assert_allclose(f.mean_cov(b)[0], f.mean_cov(ref)[0], atol=1e-12)
    assert MeanSpan(0.0, 1.0, t[:1], gy[:1], ac[:1]).pieces(0.1)[0].count == 1
    # samples only at the span's ends: nothing to cut at, the span stays whole
    ends = MeanSpan(0.0, 1.0, np.array([0.0, 1.0]), gy[:2], ac[:2]).pieces(0.1)
    assert len(ends) == 1 and ends[0].count == 2
