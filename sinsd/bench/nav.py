"""Benchmarks of the navigation model: pre-integration of one epoch at the sensor's rate, and
one propagation of the mean, its Jacobian and its noise factor from the increments.

Figures are medians and 10–90 % spreads over ``repeats`` runs (ms); the paper model's
propagation and Jacobian of one state are timed in the same run as the baseline, so the ratio
is what to compare across machines.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from sinsd.models.nav import ImuEpoch, NavModel
from sinsd.models.paper import SinsModel
from sinsd.sim.truth import trajectory


def _times(fn: Callable[[], object], repeats: int,
           clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    a = np.array(ts) * 1e3
    return {"median_ms": float(np.median(a)), "p10_ms": float(np.percentile(a, 10)),
            "p90_ms": float(np.percentile(a, 90))}


def bench_nav(*, rate_hz: float = 819.2, repeats: int = 50,
              clock: Callable[[], float] = time.perf_counter) -> dict[str, dict[str, float]]:
    """Timings (ms) of one 1-s epoch at ``rate_hz`` on the circle scenario, by ``clock``
    (``time.perf_counter``, or ``time.thread_time`` for CPU time)."""
    n = round(rate_hz)
    t = np.arange(n + 1) / rate_hz
    truth = trajectory("circle", t)
    nav = NavModel()
    x, _ = nav.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=3.0, vel_sd=0.1, att_sd_rad=0.02)

    def epoch() -> ImuEpoch:
        return ImuEpoch(t[1:], truth.w_ib_b[1:], truth.f_b[1:], 0.0, truth.w_ib_b[0],
                        truth.f_b[0])

    u = epoch()
    nav.increments(u, x)
    dt = u.duration
    paper = SinsModel()
    xp = np.zeros(28)
    xp[:16] = truth.state()[0, :16]
    xp[16:] = paper.params.sensor.mean_vector()
    return {
        "preintegrate": _times(lambda: nav.increments(epoch(), x), repeats, clock),
        "nav_propagate": _times(lambda: nav.propagate(x, dt, u), repeats, clock),
        "nav_jacobian": _times(lambda: nav.propagate_jacobian(x, dt, u), repeats, clock),
        "nav_noise_factor": _times(lambda: nav.process_noise_factor(x, dt, u), repeats, clock),
        "paper_propagate": _times(lambda: paper.propagate(xp, 1.0), repeats, clock),
        "paper_jacobian": _times(lambda: paper.propagate_jacobian(xp, 1.0), repeats, clock),
    }
