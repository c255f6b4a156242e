"""GNSS quality checks: trust earned by a continuous pass, failures counted per check,
unknown values counted and not failed, trust withdrawn after a failing streak."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from drivers.samples import GnssFix
from sinsd.aiding.checks import GnssCheckLimits, GnssQuality

GOOD = GnssFix(0.0, 56.0, 85.0, 150.0, np.zeros(3), 1.0, 1.5, 0.2, 3, 12)


def _at(t: float, **kw) -> GnssFix:
    return replace(GOOD, t_s=t, **kw)


def test_trust_after_a_continuous_pass_and_reset_by_a_failure():
    q = GnssQuality(GnssCheckLimits(check_pass_s=2.0))
    assert [q.offer(_at(t)) for t in (0.0, 1.0)] == [False, False]
    assert not q.offer(_at(1.5, h_acc_m=9.0))  # resets the pass
    assert [q.offer(_at(t)) for t in (2.0, 3.0, 4.0)] == [False, False, True]
    assert q.trusted and q.counters["trusted"] == 1
    assert q.counters["failed.h_acc"] == 1 and q.counters["checked"] == 6


def test_each_failed_check_is_counted_and_a_trusted_receiver_rejects_bad_fixes():
    q = GnssQuality(GnssCheckLimits(check_pass_s=2.0))
    assert [q.offer(_at(t)) for t in (0.0, 1.0, 2.0)] == [False, False, True]
    assert not q.offer(_at(3.0, fix_type=2, satellites=4, vel_acc_mps=2.0))
    assert q.last_failed == ("fix_type", "satellites", "s_acc")
    assert q.trusted  # one bad fix does not withdraw trust
    assert q.offer(_at(4.0))


def test_a_failing_streak_withdraws_trust():
    q = GnssQuality(GnssCheckLimits(check_pass_s=3.0))
    for t in range(4):
        q.offer(_at(float(t)))
    assert q.trusted
    for t in (4.0, 5.0, 6.0, 7.0):
        q.offer(_at(t, v_acc_m=50.0))
    assert not q.trusted and q.counters["untrusted"] == 1
    assert not q.offer(_at(8.0))  # the pass must be earned again


def test_unknown_values_are_counted_not_failed():
    q = GnssQuality(GnssCheckLimits(check_pass_s=0.0))
    assert q.offer(_at(0.0, h_acc_m=math.nan, satellites=-1))
    assert q.counters["unknown.h_acc"] == 1 and q.counters["unknown.satellites"] == 1
    assert q.counters["failed.h_acc"] == 0
