"""The online consistency check: the GNSS innovations' median NIS ratio."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from sinsd.aiding.consistency import ConsistencyMonitor


@dataclass
class _Rec:
    t: float
    kind: str
    innovation: np.ndarray
    nis: float


def _records(rng: np.random.Generator, t: np.ndarray, scale: float) -> list[_Rec]:
    """Position and horizontal-velocity records whose innovations are ``scale`` times the
    variance their S says (S = I)."""
    out = []
    for ti in t:
        nu3 = rng.standard_normal(3) * math.sqrt(scale)
        nu2 = rng.standard_normal(2) * math.sqrt(scale)
        out += [_Rec(ti, "position", nu3, float(nu3 @ nu3)),
                _Rec(ti, "velocity_ne", nu2, float(nu2 @ nu2))]
    return out


def test_the_ratio_measures_how_many_times_too_small_the_covariance_is():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 30.0, 0.2)
    for scale in (1.0, 3.0, 10.0):
        m = ConsistencyMonitor(window_s=30.0)
        m.offer(_records(rng, t, scale), now=t[-1])
        r = m.ratio()
        assert r is not None and abs(r / scale - 1.0) < 0.2, (scale, r)
        assert m.overconfident() == (scale > 4.0)


def test_a_glitch_does_not_flag_a_consistent_filter_but_persistent_outliers_do():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 30.0, 0.2)
    recs = _records(rng, t, 1.0)
    for r in recs:  # a 50-m jump for 3 s: every position record then far out
        if 10.0 <= r.t < 13.0 and r.kind == "position":
            r.nis = 2500.0
    m = ConsistencyMonitor()
    m.offer(recs, now=t[-1])
    assert not m.overconfident() and m.ratio() < 1.5
    for r in recs:  # outliers in most records
        if r.t >= 10.0:
            r.nis *= 50.0
    m.clear()
    m.offer(recs, now=t[-1])
    assert m.overconfident()


def test_the_window_slides_and_empties_in_an_outage():
    rng = np.random.default_rng(5)
    m = ConsistencyMonitor(window_s=10.0, min_count=20)
    m.offer(_records(rng, np.arange(0.0, 10.0, 0.2), 30.0), now=10.0)
    assert m.overconfident() and m.count == 100
    m.offer(_records(rng, np.arange(10.0, 20.0, 0.2), 1.0), now=20.0)
    assert m.count == 100 and not m.overconfident()  # only the consistent half is left
    m.offer([], now=40.0)  # no fix for 20 s
    assert m.count == 0 and m.ratio() is None and not m.overconfident()


def test_other_records_and_non_finite_nis_are_left_out():
    m = ConsistencyMonitor(min_count=1)
    m.offer([_Rec(0.0, "zupt", np.zeros(3), 100.0),
             _Rec(0.0, "position", np.zeros(3), math.nan)], now=0.0)
    assert m.count == 0
    m.offer([_Rec(0.0, "velocity", np.ones(3), 2.366)], now=0.0)
    assert m.ratio() == pytest.approx(1.0, rel=1e-3)


@pytest.mark.parametrize("kw", [{"window_s": 0.0}, {"window_s": math.nan}, {"min_count": 0},
                                {"max_ratio": 0.0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError, match="consistency"):
        ConsistencyMonitor(**kw)
