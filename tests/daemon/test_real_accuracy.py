"""GNSS-aided replays of the real autopilot logs against the autopilot's own solution in the
same log, on its boot time (``sinsd replay --compare``), through the daemon's own loop,
configured by ``config/replay-minimal.toml`` alone (the vehicle and the Zenoh endpoint;
every other choice is the replay's default for an autopilot log).

Targets, the same for every log: horizontal RMSE ≤ 2 m, vertical ≤ 3 m, roll and pitch
≤ 2°, yaw ≤ 5°. A log that misses one would be held to the figure it reaches instead (a
regression bound, its shortfall in ``docs/aiding.md``); all four meet them. The ULog is
replayed whole (its crash at 116 s is what failed before); the others up to a boot time that
keeps the test's cost down yet spans what failed or was fragile: the DataFlash log to 110 s
(48 s of flight, where a 10° heading prior let its yaw wander by 10°), the standing SITL
copter to 130 s (88 s compared; its heading drifted at 0.25°/s before the calibrated prior
and the zero-rate update), the rover to 100 s (58 s compared; its reference altitude was 0 m
until 42 s). The whole-log figures are in the real-log table of
``docs/aiding.md`` (``sinsd replay --compare``). The replays are deterministic (the filter's
randomness is seeded, items come in log order), up to overrun decisions, which only warn.

Run time: ~50 s for the four on the shared 2-core machine at load ≈ 9 (~20 s of CPU), hence
``slow``.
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
LOGS = {  # file: replayed up to this boot time (s; None: whole)
    "px4_pixhawk6c_quad_62s.ulg": None,
    "arducopter33_erle_pxf_152s.BIN": 110.0,
    "arducopter_sitl_543s.tlog": 130.0,
    "ardurover_sitl_10hz_302s.tlog": 100.0,
}


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.parametrize("name", list(LOGS))
def test_real_log_replay_meets_the_accuracy_targets(real_logs, name):
    path = real_log(real_logs, name)
    cfg = replay_config(load_config(MINIMAL), str(path), "max")
    acc, counters, poses = compare_replay(cfg, config_path=MINIMAL, until_s=LOGS[name])
    # every pose valid once the receiver is trusted; compared wherever the reference has one
    assert sum(p.valid for p in poses) >= 0.9 * len(poses)
    assert acc.n > 45 and acc.span_s > 45.0
    assert counters["aiding.fused.position"] > 0
    bounds = {**TARGET, **SHORTFALL.get(name, {})}
    got = {k: getattr(acc, k) for k in TARGET}
    assert all(math.isfinite(v) for v in got.values())
    over = {k: round(v, 2) for k, v in got.items() if v > bounds[k]}
    assert not over, f"{name}: {acc.row()}; over the bounds: {over}"
