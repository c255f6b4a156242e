"""Payload models (docs/zenoh.md) and their committed JSON Schemas."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from sinsd.publish import payloads as P
from sinsd.publish import schemas as S
from tests.publish import samples

TOPIC_FIELDS = {
    "pose": {"position_ned_m", "position_sigma_m", "lat_deg", "lon_deg", "alt_m",
             "velocity_ned_mps", "velocity_sigma_mps", "quaternion", "euler_deg", "valid"},
    "bias": {"accel_bias_mps2", "gyro_bias_radps", "accel_scale", "gyro_scale",
             "accel_bias_mps2_sigma", "gyro_bias_radps_sigma", "accel_scale_sigma",
             "gyro_scale_sigma"},
    "timing": {"step_ms", "budget_ms", "overrun", "overruns_total", "samples", "latency_ms"},
    "health": {"state", "counters", "nis", "degraded", "since_aided_s", "gnss_checks_failed",
               "nis_ratio"},
    "innovations": {"records"},
}
COMMON = {"schema", "t", "epoch", "filter"}


@pytest.mark.parametrize("topic", list(TOPIC_FIELDS))
def test_wire_fields_are_the_contract(topic: str) -> None:
    payload = samples.ALL[topic](3)
    wire = json.loads(P.to_json(payload))
    assert set(wire) == TOPIC_FIELDS[topic] | COMMON
    assert wire["schema"] == f"sinsd.{topic}/1"
    assert (wire["t"], wire["epoch"], wire["filter"]) == (3.0, 3, "sckf")
    assert next(iter(wire)) == "schema"
    assert P.topic_of(payload) == topic
    assert P.TOPICS[topic] is type(payload)


@pytest.mark.parametrize("topic", list(TOPIC_FIELDS))
def test_round_trip(topic: str) -> None:
    payload = samples.ALL[topic](7)
    assert P.parse_payload(P.to_json(payload)) == payload


def test_status_round_trip_and_nulls() -> None:
    st = P.Status(pose=samples.pose(2), health=samples.health(2), uptime_s=12.5, version="0.1")
    wire = json.loads(P.to_json(st))
    assert wire["schema"] == "sinsd.status/1"
    assert wire["bias"] is None and wire["timing"] is None
    assert wire["pose"]["schema"] == "sinsd.pose/1"
    assert P.parse_payload(P.to_json(st)) == st


@pytest.mark.parametrize("change", [
    {"position_ned_m": [1.0, 2.0]},                # wrong length
    {"quaternion": [1.0, 0.0, 0.0]},
    {"lat_deg": float("nan")},                      # JSON has no NaN
    {"alt_m": float("inf")},
    {"epoch": -1},
    {"filter": ""},
    {"schema": "sinsd.bias/1"},                     # wrong schema for the model
    {"extra_field": 1},
])
def test_bad_pose_rejected(change: dict) -> None:
    data = json.loads(P.to_json(samples.pose(1))) | change
    with pytest.raises(ValidationError):
        P.Pose.model_validate(data)


def test_health_rejects_unknown_state_and_negative_counter() -> None:
    base = json.loads(P.to_json(samples.health()))
    with pytest.raises(ValidationError):
        P.Health.model_validate(base | {"state": "OK"})
    with pytest.raises(ValidationError):
        P.Health.model_validate(base | {"counters": {"gaps": -1}})
    assert P.Health.model_validate(base | {"nis": None}).nis is None


def test_parse_payload_unknown_schema() -> None:
    with pytest.raises(ValueError, match="unknown schema"):
        P.parse_payload(b'{"schema": "sinsd.nope/1"}')


def test_committed_schemas_are_current() -> None:
    generated = S.json_schemas()
    committed = {p.name for p in S.SCHEMA_DIR.glob("*.json")}
    assert committed == set(generated) == {"pose.json", "bias.json", "timing.json",
                                           "health.json", "innovations.json", "status.json"}
    for name, schema in generated.items():
        on_disk = json.loads((S.SCHEMA_DIR / name).read_text(encoding="utf-8"))
        assert on_disk == schema, f"{name} is stale: run python -m sinsd.publish.schemas"
        assert on_disk["$id"] == f"sinsd.{name.removesuffix('.json')}/1"


def _schema(name: str) -> dict:
    return json.loads((S.SCHEMA_DIR / name).read_text(encoding="utf-8"))


@pytest.mark.parametrize("topic", list(TOPIC_FIELDS))
def test_samples_validate_against_committed_schema(topic: str) -> None:
    schema = _schema(f"{topic}.json")
    assert S.validate(json.loads(P.to_json(samples.ALL[topic](4))), schema) == []
    assert set(schema["required"]) == TOPIC_FIELDS[topic] | COMMON


def test_status_validates_against_committed_schema() -> None:
    st = P.Status(pose=samples.pose(), bias=samples.bias(), timing=samples.timing(),
                  health=samples.health(), uptime_s=1.0, version="0.1.0")
    assert S.validate(json.loads(P.to_json(st)), _schema("status.json")) == []
    empty = P.Status(uptime_s=0.0, version="0.1.0")
    assert S.validate(json.loads(P.to_json(empty)), _schema("status.json")) == []


@pytest.mark.parametrize(("topic", "change", "fragment"), [
    ("pose", {"position_ned_m": [1, 2]}, "fewer than 3"),
    ("pose", {"valid": "yes"}, "expected boolean"),
    ("pose", {"schema": "sinsd.pose/2"}, "expected 'sinsd.pose/1'"),
    ("pose", {"lat_deg": 100.0}, "maximum"),
    ("bias", {"gyro_scale": [0, 0, 0, 0]}, "more than 3"),
    ("timing", {"samples": 1.5}, "expected integer"),
    ("timing", {"budget_ms": 0}, "exclusiveMinimum"),
    ("health", {"state": "FINE"}, "expected one of"),
    ("health", {"nis": "x"}, "anyOf"),
    ("health", {"bonus": 1}, "unexpected 'bonus'"),
])
def test_validator_catches_bad_payloads(topic: str, change: dict, fragment: str) -> None:
    data = json.loads(P.to_json(samples.ALL[topic]())) | change
    errors = S.validate(data, _schema(f"{topic}.json"))
    assert any(fragment in e for e in errors), errors


def test_validator_reports_missing_and_refuses_unknown_keywords() -> None:
    data = json.loads(P.to_json(samples.timing()))
    del data["step_ms"]
    assert S.validate(data, _schema("timing.json")) == ["$: missing 'step_ms'"]
    with pytest.raises(ValueError, match="unsupported"):
        S.validate("x", {"pattern": "^a"})


def test_write_and_check(tmp_path, monkeypatch) -> None:
    paths = S.write_schemas(tmp_path)
    assert sorted(p.name for p in paths) == sorted(S.json_schemas())
    monkeypatch.setattr(S, "SCHEMA_DIR", tmp_path)
    assert S.main(["--check"]) == 0
    (tmp_path / "pose.json").write_text("{}\n")
    assert S.main(["--check"]) == 1


def test_a_horizontal_velocity_record_has_two_components_and_old_records_still_validate(
        ) -> None:
    """``velocity_ne`` (a GNSS ground speed and course without a vertical speed) carries ν
    and S for north and east only; every other kind keeps three, and a record of the earlier
    form (3 components) validates against the committed schema unchanged."""
    ne = P.InnovationRecord(t=1.2, kind="velocity_ne", innovation=[0.2, -0.1],
                            variance=[0.1, 0.1], test_ratio=0.03, rejected=False)
    inn = P.Innovations(t=2.0, epoch=2, filter="sckf",
                        records=[*samples.innovations(2).records, ne])
    wire = json.loads(P.to_json(inn))
    assert S.validate(wire, _schema("innovations.json")) == []
    assert P.parse_payload(P.to_json(inn)) == inn
    with pytest.raises(ValidationError, match="3 innovation and variance"):
        P.InnovationRecord(t=1.2, kind="velocity", innovation=[0.2, -0.1],
                           variance=[0.1, 0.1], test_ratio=0.03, rejected=False)
    with pytest.raises(ValidationError, match="2 innovation and variance"):
        P.InnovationRecord(t=1.2, kind="velocity_ne", innovation=[0.2, -0.1, 0.0],
                           variance=[0.1, 0.1, 0.1], test_ratio=0.03, rejected=False)
    bad = json.loads(P.to_json(inn))
    bad["records"][0]["innovation"] = [0.1]
    assert any("fewer than 2" in e for e in S.validate(bad, _schema("innovations.json")))
