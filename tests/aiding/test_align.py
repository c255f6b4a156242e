"""Heading alignment in motion from a uniform heading: the Gaussian sum over yaw decides the
heading from GNSS on the manoeuvring scenarios, and the decided heading stays within 5°."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd import quat
from sinsd.aiding.align import YawBank, wrap
from sinsd.aiding.gnss import NavGnssMeasurement
from sinsd.earth import earth_rate_ned
from sinsd.models.nav import NavModel, NavParams, split_epochs
from sinsd.sensors import SensorErrors
from sinsd.sim.truth import trajectory
from tests.aiding.imu_samples import noisy_imu

W_IE = earth_rate_ned(math.radians(56.47))
FS, GNSS_HZ, T = 100.0, 5.0, 15.0


def _align(name: str, seed: int) -> list[tuple[float, float, bool]]:
    """(t, heading error of the most probable member in degrees, decided) per GNSS epoch."""
    sensor = SensorErrors()
    truth = trajectory(name, np.arange(0, int(T * FS) + 1) / FS)
    rng = np.random.default_rng(seed)
    m = NavModel(NavParams(sensor=sensor))
    gy, ac = noisy_imu(truth, sensor, rng, FS)
    roll, pitch, _ = quat.to_euler(truth.q[0])
    bank = YawBank(m, r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], roll=roll, pitch=pitch,
                   pos_sd=2.0, vel_sd=0.3, yaw0=rng.uniform(-math.pi, math.pi))
    out = []
    for u in split_epochs(truth.t, gy, ac, t0=0.0, epoch_s=1.0 / GNSS_HZ):
        bank.predict(u)
        k = round(u.t[-1] * FS)
        bank.update(truth.r_ned[k] + rng.normal(0, 1.5, 3), np.eye(3) * 1.5**2,
                    NavGnssMeasurement("position", np.zeros(3), gy[k], W_IE))
        bank.update(truth.v_ned[k] + rng.normal(0, 0.1, 3), np.eye(3) * 0.1**2,
                    NavGnssMeasurement("velocity", np.zeros(3), gy[k], W_IE))
        err = float(wrap(quat.to_euler(bank.best().x[6:10])[2] - quat.to_euler(truth.q[k])[2]))
        out.append((float(u.t[-1]), math.degrees(err), bank.decided))
    return out


@pytest.mark.parametrize("name,seed", [("copter", 21), ("car", 22)])
def test_heading_is_decided_from_a_uniform_prior_and_stays_within_5_degrees(name, seed):
    rows = _align(name, seed)
    decided_at = next(t for t, _, d in rows if d)
    assert decided_at < 10.0
    after = [abs(e) for t, e, _ in rows if t >= decided_at + 2.0]
    assert after and max(after) < 5.0
    assert all(d for t, _, d in rows if t >= decided_at)  # a decision is not taken back


def test_bank_needs_two_members():
    from sinsd.aiding.align import YawBankSettings

    with pytest.raises(ValueError, match="members"):
        YawBank(NavModel(), r_ned=np.zeros(3), v_ned=np.zeros(3), roll=0.0, pitch=0.0,
                pos_sd=1.0, vel_sd=1.0, settings=YawBankSettings(members=1))
