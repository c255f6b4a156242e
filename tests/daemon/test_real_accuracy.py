"""GNSS-aided replays of the real autopilot logs against the autopilot's own solution in the
same log, on its boot time (``sinsd replay --compare``): each log whole, through the daemon's
own loop, configured by ``config/replay-minimal.toml`` alone (the vehicle and the Zenoh
endpoint; every other choice is the replay's default for an autopilot log).

Targets, the same for every log: horizontal RMSE ≤ 2 m, vertical ≤ 3 m, roll and pitch
≤ 2°, yaw ≤ 5°. A log that misses one is held to the figure it reaches instead (a regression
bound, with the shortfall in ``docs/aiding.md``); the figures are in that page's real-log
table. The replays are deterministic (the filter's randomness is seeded, fixes and samples
come in log order), up to overrun decisions, which only warn here.

Run time: the four whole logs take ~60 s on a quiet 2-core machine (most of it the two
.tlogs' GNSS updates at 4–5 Hz), hence ``slow``.
"""

from __future__ import annotations

import math

import pytest

from sinsd.cli.replay import compare_replay, replay_config
from sinsd.config import load_config
from tests.conftest import REPO, real_log

MINIMAL = REPO / "config" / "replay-minimal.toml"
TARGET = {"horizontal_m": 2.0, "vertical_m": 3.0, "roll_deg": 2.0, "pitch_deg": 2.0,
          "yaw_deg": 5.0}
# A log that misses a target: the bound it is held to instead (what it reaches, with margin).
SHORTFALL: dict[str, dict[str, float]] = {}
LOGS = ("px4_pixhawk6c_quad_62s.ulg", "arducopter33_erle_pxf_152s.BIN",
        "arducopter_sitl_543s.tlog", "ardurover_sitl_10hz_302s.tlog")


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.parametrize("name", LOGS)
def test_real_log_replay_meets_the_accuracy_targets(real_logs, name):
    path = real_log(real_logs, name)
    cfg = replay_config(load_config(MINIMAL), str(path), "max")
    acc, counters, poses = compare_replay(cfg, config_path=MINIMAL)
    # the whole log: every pose valid once the receiver is trusted, and compared
    assert sum(p.valid for p in poses) >= 0.9 * len(poses)
    assert acc.n >= 0.85 * len(poses) and acc.span_s > 45.0
    assert counters["aiding.fused.position"] > 0
    bounds = {**TARGET, **SHORTFALL.get(name, {})}
    got = {k: getattr(acc, k) for k in TARGET}
    assert all(math.isfinite(v) for v in got.values())
    over = {k: round(v, 2) for k, v in got.items() if v > bounds[k]}
    assert not over, f"{name}: {acc.row()}; over the bounds: {over}"
