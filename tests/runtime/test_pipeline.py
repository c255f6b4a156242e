"""The runtime pipeline with a fake clock: initialisation, deadline policies, the guard,
STALE and recovery, determinism and reconfiguration."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drivers.samples import Counters
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.filters.registry import FilterOptions
from sinsd.runtime import DEGRADED, RUNNING, STALE, WAIT_INIT, Reason, Runtime, Settings
from sinsd.state import R
from tests.runtime.fakes import FakeClock, Fix, SlowFilter, samples

RATE = 2.0  # epochs per second


def make(clock=None, *, step_s=0.0, break_at=None, **kw):
    clock = clock or FakeClock()
    made: list[SlowFilter] = []

    def factory(name, model, settings):
        f = SlowFilter(name, model, clock, step_s=step_s if not made else 0.0,
                       break_at=break_at if not made else None)
        made.append(f)
        return f

    s = replace(Settings(rate_hz=RATE, model="paper"), **kw)
    return Runtime(s, clock=clock, filter_factory=factory), clock, made


def feed_seconds(rt, clock, t0, t1, *, per=0.25):
    """Feed samples [t0, t1) in batches of ``per`` s, advancing the clock with sensor time."""
    outs = []
    ss = samples(t0, t1, seed=round(t0 * 1000))
    t = t0
    while t < t1 - 1e-9:
        clock.advance(per)
        outs += rt.feed([s for s in ss if t <= s.t_s < t + per], clock())
        t += per
    return outs


def test_config_init_runs_from_the_first_epoch_with_r_scaled_by_count():
    rt, clock, made = make()
    outs = feed_seconds(rt, clock, 0.0, 3.1)
    assert [o.epoch for o in outs] == list(range(6))
    assert outs[0].state == RUNNING and outs[0].valid
    assert outs[0].origin == DEFAULT_ORIGIN
    assert np.isfinite(outs[-1].x).all()
    assert all(o.samples == 50 for o in outs)
    # R = per-sample variance / count (the floor is below it here)
    R0 = made[0].seen_R[0]
    np.testing.assert_allclose(np.diag(R0)[:3], 0.0017**2 / 50)
    assert outs[-1].counters["init"] == 1 and outs[-1].counters["updates"] == 6


def test_observation_noise_floor_applies():
    rt, clock, made = make(obs_floor=(0.01,) * 6)
    feed_seconds(rt, clock, 0.0, 1.1)
    np.testing.assert_allclose(np.diag(made[0].seen_R[0]), 1e-4)


def test_gnss_init_waits_for_a_good_3d_fix_and_takes_it_as_origin():
    rt, clock, _ = make(init_mode="gnss", min_accuracy_m=3.0)
    outs = feed_seconds(rt, clock, 0.0, 1.1)
    assert outs and all(o.state == WAIT_INIT and not o.valid and o.x is None for o in outs)
    clock.advance(0.1)
    rt.feed([Fix(fix_type=2), Fix(h_acc_m=10.0), Fix(h_acc_m=float("nan")),
             Fix(vel_acc_mps=5.0)], clock())
    c = rt.counters.snapshot()
    assert (c["gnss.rejected.not_3d"], c["gnss.rejected.accuracy"],
            c["gnss.rejected.velocity_accuracy"]) == (1, 2, 1)
    outs = feed_seconds(rt, clock, 1.1, 2.1)
    assert all(o.state == WAIT_INIT for o in outs)
    rt.feed([Fix(lat_deg=56.5, lon_deg=85.0, alt_m=200.0, h_acc_m=1.0, v_acc_m=2.0)], clock())
    outs = feed_seconds(rt, clock, 2.1, 3.1)
    o = outs[0]
    assert o.state in (RUNNING, DEGRADED) and o.valid
    assert o.origin == (56.5, 85.0, 200.0)
    np.testing.assert_allclose(np.sqrt(np.diag(o.P)[R]), [1.0, 1.0, 2.0], rtol=0.05)


def test_overrun_warn_counts_and_degrades_but_keeps_the_filter():
    rt, clock, _ = make(step_s=0.3, budget_ms=200.0, on_overrun="warn")
    outs = feed_seconds(rt, clock, 0.0, 2.1)
    assert all(o.overrun for o in outs)
    assert outs[-1].overruns_total == len(outs)
    assert all(o.state == DEGRADED and "overrun" in o.degraded for o in outs)
    assert all(o.filter == "sckf" and o.updated for o in outs)
    assert outs[0].step_ms == pytest.approx(300.0)


def test_overrun_skip_publishes_a_prediction_next():
    rt, clock, _ = make(step_s=0.3, budget_ms=200.0, on_overrun="skip")
    outs = feed_seconds(rt, clock, 0.0, 3.1)
    # the first step overruns; the next one skips its update (a prediction), and so on
    assert outs[0].overrun and outs[0].updated
    assert not outs[1].updated and "skipped_update" in outs[1].degraded
    assert outs[-1].counters["skipped_updates"] >= 2
    assert all(o.valid and np.isfinite(o.x).all() for o in outs)


def test_overrun_fallback_switches_filter_through_mean_and_cov():
    rt, clock, _ = make(step_s=0.3, budget_ms=200.0, on_overrun="fallback", fallback="ekf")
    outs = feed_seconds(rt, clock, 0.0, 1.1)
    assert outs[0].overrun and outs[0].filter == "sckf"
    assert rt.filter.name == "ekf" and rt.counters["fallbacks"] == 1
    x_before, P_before = outs[-1].x, outs[-1].P
    x_conv, P_conv = rt.filter.mean_cov(rt.belief)
    np.testing.assert_allclose(x_conv, x_before, atol=1e-12)
    np.testing.assert_allclose(P_conv, P_before, rtol=1e-6, atol=1e-14)
    outs = feed_seconds(rt, clock, 1.1, 2.1)
    assert all(o.filter == "ekf" and not o.overrun for o in outs)
    assert outs[-1].state == RUNNING and outs[-1].counters["fallbacks"] == 1


@pytest.mark.parametrize("how", ["nan", "raise"])
def test_guard_reinitialises_from_the_last_good_estimate(how):
    rt, clock, _ = make(break_at={3: how}, reinit_inflation=10.0)
    outs = feed_seconds(rt, clock, 0.0, 2.6)
    good, bad, after = outs[2], outs[3], outs[4]
    assert not bad.valid and "reinit" in bad.degraded and bad.state == DEGRADED
    np.testing.assert_array_equal(bad.x, good.x)
    np.testing.assert_allclose(bad.P, 10.0 * good.P, rtol=1e-12)
    assert rt.counters["reinits"] == 1
    key = "reinits.filter_error" if how == "raise" else "reinits.nonfinite_mean"
    assert rt.counters[key] == 1
    # The inflated estimate is valid again unless its σ now exceeds max_valid_sigma_m.
    sd_h = float(np.sqrt(after.P[0, 0] + after.P[1, 1]))
    assert after.valid == (sd_h <= rt.settings.max_valid_sigma_m)
    assert np.isfinite(after.x).all() and after.updated
    assert all(np.isfinite(o.x).all() for o in outs)


def test_stale_on_silence_and_recovery_when_samples_return():
    rt, clock, _ = make(stale_timeout_s=2.0)
    outs = feed_seconds(rt, clock, 0.0, 2.1)
    assert outs[-1].state == RUNNING
    clock.advance(1.0)
    assert rt.tick(clock()) is None
    clock.advance(1.5)
    h = rt.tick(clock())
    assert h is not None and h.state == STALE and h.kind == "health"
    assert rt.tick(clock()) is None  # once per second while stale
    clock.advance(1.0)
    assert rt.tick(clock()).state == STALE
    # 5 s without samples, then they return
    outs = feed_seconds(rt, clock, 7.1, 9.1)
    assert outs[0].state == DEGRADED and "gap" in outs[1].degraded
    assert outs[-1].state == RUNNING
    c = outs[-1].counters
    assert c["stale"] == 1 and c["recoveries"] == 1 and c["gaps"] == 1
    assert np.isfinite(outs[-1].x).all()


def test_few_samples_and_source_rejections_degrade():
    rt, clock, _ = make()
    feed_seconds(rt, clock, 0.0, 2.0)
    ss = samples(2.0, 2.6)
    kept = ss[:20] + ss[40:]  # 30 of 50 in epoch [2, 2.5)
    clock.advance(0.6)
    outs = rt.feed(kept, clock())
    assert Reason.FEW_SAMPLES in outs[-1].degraded
    src = Counters()
    rt.counters.attach_source(lambda: src, prefix="imu.can.")
    src.reject("crc", 3)
    outs = feed_seconds(rt, clock, 2.6, 3.6)
    assert Reason.SOURCE_REJECTIONS in outs[0].degraded
    assert outs[-1].state == RUNNING
    assert outs[-1].counters["imu.can.rejected.crc"] == 3


def test_source_rejections_come_from_the_typed_total_not_key_names():
    """A counter whose name merely contains ``.rejected.`` does not degrade an epoch; a
    rejection counted by ``Counters.reject`` does, whatever its name after prefixing."""
    rt, clock, _ = make()
    feed_seconds(rt, clock, 0.0, 1.0)
    src = Counters()
    rt.counters.attach_source(lambda: src, prefix="gnss.")
    src.inc("looks.rejected.like_one", 5)
    outs = feed_seconds(rt, clock, 1.0, 2.0)
    assert all(Reason.SOURCE_REJECTIONS not in o.degraded for o in outs)
    assert outs[-1].counters["gnss.looks.rejected.like_one"] == 5
    merged = Counters(())
    merged.merge(src, prefix="x.")  # a merged copy keeps the typed total
    src.reject("bad_data")
    merged.merge(src, prefix="y.")
    assert merged.rejections == 1
    outs = feed_seconds(rt, clock, 2.0, 3.0)
    assert Reason.SOURCE_REJECTIONS in outs[0].degraded
    assert outs[-1].counters["degraded.source_rejections"] == 1


def test_same_items_same_outputs_whatever_the_batching():
    def run(per):
        rt, clock, _ = make()
        return feed_seconds(rt, clock, 0.0, 4.1, per=per)

    a, b = run(0.25), run(0.37)
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa.x, ob.x)
        np.testing.assert_array_equal(oa.P, ob.P)


def test_reconfigure_keeps_the_estimate():
    rt, clock, _ = make()
    outs = feed_seconds(rt, clock, 0.0, 2.1)
    x = outs[-1].x
    rt.reconfigure(replace(rt.settings, kind="ekf", budget_ms=50.0))
    assert rt.filter.name == "ekf" and rt.deadline.budget_ms == 50.0
    np.testing.assert_allclose(rt.filter.mean_cov(rt.belief)[0], x)
    outs = feed_seconds(rt, clock, 2.1, 3.1)
    assert outs[-1].filter == "ekf" and outs[-1].budget_ms == 50.0


def test_reconfigure_rebuilds_only_for_options_the_filter_takes():
    """A new ``particles`` or ``attitude_jitter`` rebuilds an mpf, never an sckf (whose
    rebuild would also undo a fallback in force)."""
    rt, clock, made = make()
    feed_seconds(rt, clock, 0.0, 1.1)
    n = len(made)
    rt.reconfigure(replace(rt.settings, filter_options=FilterOptions(particles=500,
                                                                     attitude_jitter=0.02)))
    assert len(made) == n  # sckf: both ignored
    rt.reconfigure(replace(rt.settings, kind="mpf"))
    assert len(made) == n + 1 and made[-1].name == "mpf"
    rt.reconfigure(replace(rt.settings, filter_options=FilterOptions(particles=500,
                                                                     attitude_jitter=0.03)))
    assert len(made) == n + 2
    rt.reconfigure(replace(rt.settings, filter_options=FilterOptions(particles=200,
                                                                     attitude_jitter=0.03)))
    assert len(made) == n + 3
    rt.reconfigure(replace(rt.settings, kind="pf"))
    assert len(made) == n + 4
    rt.reconfigure(replace(rt.settings, filter_options=FilterOptions(particles=200)))
    assert len(made) == n + 4  # pf takes no attitude_jitter
    rt.reconfigure(replace(rt.settings, budget_ms=100.0))
    assert len(made) == n + 4
