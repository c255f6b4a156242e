"""The simulated receiver: rate, arrival delay, noise statistics, outages, glitches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd.aiding.gnss import fix_to_ned
from sinsd.sim.gnss import GnssSim, GnssSimSettings
from sinsd.sim.truth import trajectory

ORIGIN = (56.47, 84.95, 150.0)


def _truth(t):
    return trajectory("copter", t, lat0_rad=math.radians(ORIGIN[0]), h0_m=ORIGIN[2])


def test_rate_delay_noise_outage_and_glitch():
    s = GnssSimSettings(rate_hz=5.0, delay_s=0.1, outages=[(10.0, 20.0)],
                        glitches=[(30.0, 33.0, (50.0, 0.0, 0.0))])
    sim = GnssSim(_truth, ORIGIN, np.random.default_rng(0), s)
    fixes = sim.fixes_until(5.0) + sim.fixes_until(60.0)
    t = np.array([f.t_s for f in fixes])
    assert t[0] == pytest.approx(0.1) and np.all(np.diff(t) > 0)
    assert not np.any((t - 0.1 >= 10.0) & (t - 0.1 < 20.0))
    assert len(fixes) == 300 - 50  # 60 s at 5 Hz, less the outage
    t_m = t - 0.1
    tr = _truth(t_m)
    err = np.array([fix_to_ned(f.lat_deg, f.lon_deg, f.alt_m, ORIGIN) for f in fixes]) - tr.r_ned
    glitch = (t_m >= 30.0) & (t_m < 33.0)
    assert np.all(err[glitch, 0] > 40.0)
    clean = err[~glitch]
    assert np.std(clean[:, 0]) == pytest.approx(1.5, rel=0.15)
    assert abs(np.mean(clean[:, 0])) < 0.3
    verr = np.array([f.velocity_ned_mps for f in fixes]) - tr.v_ned
    assert np.std(verr) == pytest.approx(0.1, rel=0.15)


def test_same_seed_same_fixes_and_bad_settings_refused():
    a = GnssSim(_truth, ORIGIN, np.random.default_rng(3)).fixes_until(3.0)
    b = GnssSim(_truth, ORIGIN, np.random.default_rng(3)).fixes_until(3.0)
    assert [f.lat_deg for f in a] == [f.lat_deg for f in b]
    with pytest.raises(ValueError, match="rate_hz"):
        GnssSimSettings(rate_hz=0.0)
    with pytest.raises(ValueError, match="outage"):
        GnssSimSettings(outages=[(5.0, 4.0)])
