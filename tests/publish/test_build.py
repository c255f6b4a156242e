"""Payloads from runtime outputs of both models: each quantity read through its model's layout
(the nav covariance is over the 21-dim left-invariant tangent: its position and velocity σ are
those of the NED covariance R P_ρρ Rᵀ), and every payload valid against the committed
schemas."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinsd import quat
from sinsd.publish import payloads as P
from sinsd.publish import schemas as S
from sinsd.publish.build import estimate_payloads, health_payload, timing_payload
from sinsd.runtime import Runtime, Settings
from tests.runtime.fakes import FakeClock, samples

# (x slice, P slice) per published block, written out independently of the builder.
PAPER = {"r": (0, 0), "v": (3, 3), "s_a": (16, 16), "s_g": (19, 19), "b_a": (22, 22),
         "b_g": (25, 25)}
NAV = {"r": (0, 0), "v": (3, 3), "s_a": (10, 9), "s_g": (13, 12), "b_a": (16, 15),
       "b_g": (19, 18)}
FIELDS = {"r": ("pose", "position_ned_m", "position_sigma_m"),
          "v": ("pose", "velocity_ned_mps", "velocity_sigma_mps"),
          "s_a": ("bias", "accel_scale", "accel_scale_sigma"),
          "s_g": ("bias", "gyro_scale", "gyro_scale_sigma"),
          "b_a": ("bias", "accel_bias_mps2", "accel_bias_mps2_sigma"),
          "b_g": ("bias", "gyro_bias_radps", "gyro_bias_radps_sigma")}


def _outputs(model: str):
    clock = FakeClock()
    rt = Runtime(Settings(model=model, rate_hz=1.0), clock=clock)
    ss = samples(0.0, 3.05)
    outs = []
    for i in range(0, len(ss), 25):
        clock.advance(0.25)
        outs += rt.feed(ss[i:i + 25], clock())
    return outs


def _schema(name: str) -> dict:
    return json.loads((S.SCHEMA_DIR / name).read_text(encoding="utf-8"))


@pytest.mark.parametrize(("model", "layout"), [("paper", PAPER), ("nav", NAV)])
def test_payloads_follow_the_models_layout_and_validate(model, layout) -> None:
    outs = _outputs(model)
    assert len(outs) == 3 and all(o.model == model for o in outs)
    o = outs[-1]
    pose, bias = estimate_payloads(o)
    got = {"pose": pose, "bias": bias}
    sd = np.sqrt(np.diagonal(o.P))
    ned = {}
    if model == "nav":  # body-frame ρ_p, ρ_v: σ per NED axis from R P_ρρ Rᵀ
        R = quat.dcm(o.x[6:10])
        ned = {b: np.sqrt(np.diagonal(R @ o.P[i:i + 3, i:i + 3] @ R.T)) for b, i in
               (("r", 0), ("v", 3))}
    for block, (ix, ip) in layout.items():
        topic, value, sigma = FIELDS[block]
        assert getattr(got[topic], value) == o.x[ix:ix + 3].tolist(), block
        if block in ned:
            np.testing.assert_allclose(getattr(got[topic], sigma), ned[block], rtol=1e-12)
        else:
            assert getattr(got[topic], sigma) == sd[ip:ip + 3].tolist(), block
    q = o.x[6:10] / np.linalg.norm(o.x[6:10])
    np.testing.assert_allclose(pose.quaternion, q, rtol=0, atol=1e-15)
    assert pose.t == o.t and pose.valid
    for name, payload in (("pose", pose), ("bias", bias),
                          ("timing", timing_payload(o, latency_ms=1.0)),
                          ("health", health_payload(o))):
        assert S.validate(json.loads(P.to_json(payload)), _schema(f"{name}.json")) == []
    st = P.Status(pose=pose, bias=bias, timing=timing_payload(o, latency_ms=1.0),
                  health=health_payload(o), uptime_s=3.0, version="0")
    assert S.validate(json.loads(P.to_json(st)), _schema("status.json")) == []


def test_nav_health_has_no_nis_and_the_paper_model_one() -> None:
    assert health_payload(_outputs("nav")[-1]).nis is None
    nis = health_payload(_outputs("paper")[-1]).nis
    assert nis is not None and nis > 0
