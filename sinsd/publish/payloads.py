"""The Zenoh payloads (``docs/zenoh.md``) as pydantic models. Field names are the contract.

Every payload carries ``schema`` (``sinsd.<kind>/1``), ``t`` (sensor time of the estimate, s:
the epoch's close, or with the nav model its last valid sample), ``epoch`` (index, from 0)
and ``filter`` (name of the filter that produced it). Values are finite: JSON has no NaN, and
a non-finite estimate is a bug the daemon's guard must catch before publishing, so building
such a payload raises.

The wire form is ``model.model_dump_json()`` (UTF-8 JSON, encoding application/json); a
subscriber decodes with :func:`parse_payload`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[float], Field(min_length=4, max_length=4)]
NonNeg = Annotated[float, Field(ge=0)]
HealthState = Literal["WAIT_INIT", "ALIGNING", "RUNNING", "DEGRADED", "STALE"]


# ``schema`` would shadow a BaseModel attribute: the field is ``schema_``, aliased on the wire.
_MODEL_CONFIG = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                           validate_by_name=True, validate_by_alias=True,
                           serialize_by_alias=True,
                           json_schema_serialization_defaults_required=True)


class _Payload(BaseModel):
    model_config = _MODEL_CONFIG

    # Declared here so that ``schema`` comes first on the wire; each payload narrows it.
    schema_: str = Field(alias="schema", description="payload schema name and version")
    t: float = Field(description="sensor time of the estimate, s: the epoch's close "
                     "(paper model) or its last valid sample (nav model)")
    epoch: int = Field(ge=0, description="epoch index, from 0")
    filter: str = Field(min_length=1, description="name of the filter (ekf, ukf, ckf, ...)")


class Pose(_Payload):
    """``<prefix>/pose``: navigation solution. Positions NED from the initial fix, m;
    ``quaternion`` body→NED, scalar first; ``euler_deg`` = [roll, pitch, yaw] (ZYX).
    ``valid`` is false until initialised and while the filter is not trusted."""

    schema_: Literal["sinsd.pose/1"] = Field("sinsd.pose/1", alias="schema")
    position_ned_m: Vec3
    position_sigma_m: Vec3
    lat_deg: float = Field(ge=-90, le=90)
    lon_deg: float = Field(ge=-180, le=180)
    alt_m: float
    velocity_ned_mps: Vec3
    velocity_sigma_mps: Vec3
    quaternion: Vec4
    euler_deg: Vec3
    valid: bool


class Bias(_Payload):
    """``<prefix>/bias``: the IMU error estimates (body/sensor axes x, y, z) with 1-σ twins.
    Biases in m/s² and rad/s; scale-factor errors dimensionless."""

    schema_: Literal["sinsd.bias/1"] = Field("sinsd.bias/1", alias="schema")
    accel_bias_mps2: Vec3
    accel_bias_mps2_sigma: Vec3
    gyro_bias_radps: Vec3
    gyro_bias_radps_sigma: Vec3
    accel_scale: Vec3
    accel_scale_sigma: Vec3
    gyro_scale: Vec3
    gyro_scale_sigma: Vec3


class Timing(_Payload):
    """``<prefix>/timing``: one filter step against its deadline. ``step_ms``: compute time of
    the step (monotonic clock); ``latency_ms``: epoch close to hand-over for publishing;
    ``samples``: valid IMU samples in the epoch."""

    schema_: Literal["sinsd.timing/1"] = Field("sinsd.timing/1", alias="schema")
    step_ms: NonNeg
    budget_ms: Annotated[float, Field(gt=0)]
    overrun: bool
    overruns_total: int = Field(ge=0)
    samples: int = Field(ge=0)
    latency_ms: NonNeg


class Health(_Payload):
    """``<prefix>/health``: state (``docs/daemon.md``), every counter of the daemon by name
    (bad frames by reason, gaps, rejected messages, repairs, publisher drops, …; monotonic
    since start; ``docs/counters.md``) and the last step's NIS (None before the first
    update; with the nav model None until a GNSS fix or a rest update is fused), the reasons
    of a DEGRADED epoch, the seconds since the last fused fix, the receiver checks the
    newest fix failed and the GNSS innovations' consistency ratio."""

    schema_: Literal["sinsd.health/1"] = Field("sinsd.health/1", alias="schema")
    state: HealthState
    counters: dict[str, Annotated[int, Field(ge=0)]]
    nis: Annotated[float, Field(ge=0)] | None
    degraded: list[str] = Field(default_factory=list,
                                description="why the epoch is DEGRADED (empty otherwise): "
                                "no_samples, gap, overrun, gnss_outage, ...")
    since_aided_s: NonNeg | None = Field(None, description="sensor seconds since the last "
                                         "fused GNSS fix; null before the first")
    gnss_checks_failed: list[str] = Field(default_factory=list,
                                          description="quality checks the newest fix failed "
                                          "(fix_type, satellites, h_acc, v_acc, s_acc)")
    nis_ratio: NonNeg | None = Field(
        None, description="median over the GNSS measurements of the last runtime.nis_window_s "
        "of NIS / median of chi2(m): about 1 when the covariance is honest, c when it is c "
        "times too small; above runtime.max_nis_ratio the epoch is DEGRADED (overconfident); "
        "null without aiding or with fewer than 30 measurements in the window")


class InnovationRecord(BaseModel):
    """One measurement of an epoch: its time (s), kind, innovation ν = z − h(x̂) and the
    diagonal of its covariance S (units of the measurement: m, m/s or rad/s), the test ratio
    νᵀS⁻¹ν / (gate² · m) (rejected when > 1) and whether it was rejected. ν and S have
    m = 3 components (NED for GNSS), except ``velocity_ne`` (a horizontal GNSS velocity
    without a vertical one): m = 2, north and east."""

    model_config = _MODEL_CONFIG

    t: float
    kind: Literal["position", "velocity", "velocity_ne", "zupt", "zaru"]
    innovation: Annotated[list[float], Field(min_length=2, max_length=3)]
    variance: Annotated[list[NonNeg], Field(min_length=2, max_length=3)]
    test_ratio: NonNeg
    rejected: bool

    @model_validator(mode="after")
    def _dimension(self) -> InnovationRecord:
        m = 2 if self.kind == "velocity_ne" else 3
        if len(self.innovation) != m or len(self.variance) != m:
            raise ValueError(f"a {self.kind} record has {m} innovation and variance "
                             f"components (got {len(self.innovation)} and "
                             f"{len(self.variance)})")
        return self


class Innovations(_Payload):
    """``<prefix>/innovations``: every measurement fused or rejected in the epoch, in time
    order (published only for epochs that had one)."""

    schema_: Literal["sinsd.innovations/1"] = Field("sinsd.innovations/1", alias="schema")
    records: list[InnovationRecord]


class Status(BaseModel):
    """``<prefix>/status`` (queryable): the latest of each payload (None until the first),
    time since start (s) and the daemon's version."""

    model_config = _MODEL_CONFIG

    schema_: Literal["sinsd.status/1"] = Field("sinsd.status/1", alias="schema")
    pose: Pose | None = None
    bias: Bias | None = None
    timing: Timing | None = None
    health: Health | None = None
    innovations: Innovations | None = None
    uptime_s: NonNeg
    version: str


Payload = Pose | Bias | Timing | Health | Innovations

# key suffix under the prefix -> model; the suffix is also the Status field name.
TOPICS: dict[str, type[Pose] | type[Bias] | type[Timing] | type[Health] | type[Innovations]] = {
    "pose": Pose, "bias": Bias, "timing": Timing, "health": Health,
    "innovations": Innovations,
}
SCHEMAS: dict[str, type[BaseModel]] = {
    "sinsd.pose/1": Pose, "sinsd.bias/1": Bias, "sinsd.timing/1": Timing,
    "sinsd.health/1": Health, "sinsd.innovations/1": Innovations,
    "sinsd.status/1": Status,
}


def topic_of(payload: Payload) -> str:
    """The key suffix (``pose``, ``bias``, …) a payload is published under."""
    return payload.schema_.split(".", 1)[1].split("/", 1)[0]


def to_json(payload: BaseModel) -> bytes:
    """Wire form: UTF-8 JSON with the contract's field names (``schema``, not ``schema_``)."""
    return payload.model_dump_json().encode()


def parse_payload(data: bytes | str) -> BaseModel:
    """Decode any sinsd payload by its ``schema`` field. Raises ``ValueError`` if unknown."""
    import json

    obj = json.loads(data)
    name = obj.get("schema") if isinstance(obj, dict) else None
    model = SCHEMAS.get(name) if isinstance(name, str) else None
    if model is None:
        raise ValueError(f"unknown schema {name!r}; known: {', '.join(SCHEMAS)}")
    return model.model_validate(obj)
