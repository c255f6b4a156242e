"""IMU-only drift on the real PX4 and ArduCopter logs: the nav model against the paper model,
both started from the autopilot's own solution (figures in docs/nav-model.md)."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.study.drift import imu_only_drift
from tests.drivers.conftest import real_log, real_logs_dir

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def logs():
    d = real_logs_dir()
    if not d.is_dir():
        pytest.skip(f"real logs absent: {d} is not a folder (set SINSD_REAL_LOGS)")
    return d


@pytest.mark.parametrize("name", ["px4_pixhawk6c_quad_62s.ulg",
                                  "arducopter33_erle_pxf_152s.BIN"])
def test_nav_drifts_less_than_paper_over_ten_second_windows(logs, name):
    r = imu_only_drift(real_log(logs, name), window_s=10.0, step_s=5.0)
    s = r.summary()
    assert s["nav"]["windows"] == s["paper"]["windows"] >= 10
    assert np.all(np.isfinite(r.drift_m["nav"])) and np.all(np.isfinite(r.drift_m["paper"]))
    # The sample-rate model should not be worse than the epoch-mean one; both numbers are
    # reported in docs/nav-model.md.
    assert s["nav"]["median_m"] < s["paper"]["median_m"]
    assert s["nav"]["p90_m"] < s["paper"]["p90_m"]
