"""sinsd payloads -> Foxglove channels, through the foxglove-sdk (``docs/view.md``).

One :class:`FoxgloveBridge` owns the channels of a ``foxglove.Context``; whatever sinks the
context has (a WebSocket server, an MCAP writer, both) receive every message. Each vehicle
(a daemon's key prefix ``P``, e.g. ``sinsd/uav1``) gets its own topics under ``/P``:

- ``/P/fix``: ``foxglove.LocationFix`` from the pose: lat, lon, alt, ENU covariance;
- ``/P/pose``: ``foxglove.PoseInFrame`` from the pose: NED position, attitude;
- ``/P/tf``: ``foxglove.FrameTransform``, ``P/enu``→``P/ned`` and ``P/ned``→``P/body``;
- ``/P/nav`` (the pose), ``/P/bias``, ``/P/timing``, ``/P/health``, ``/P/innovations``:
  the payloads as sent, JSON with their schema (``sinsd.<kind>/1``, ``sinsd/schemas``);
- ``/P/state``: ``sinsd.view.state/1``, the health state as a number for the Plot panel;
- ``/P/innovation/<kind>``: ``sinsd.view.innovation/1``, one message per measurement
  record (ν, σ, test ratio), kinds ``position``, ``velocity``, ``zupt``, ``zaru``.

Frames: ``P/ned`` is the daemon's NED frame (origin: the initial fix); ``P/body`` the IMU
body frame (translation = ``position_ned_m``, rotation = ``quaternion`` body→NED);
``P/enu`` a z-up frame with the same origin, so the 3-D panel's grid is level and up is up:
the rotation ENU←NED is the half turn about (1, 1, 0)/√2, q = (x, y, z, w) = (√½, √½, 0, 0),
mapping (N, E, D) to (x_E, y_N, z_U) = (E, N, −D).

The LocationFix covariance is diag(σ_E², σ_N², σ_D²) (m², ENU row-major; the vertical
variance is the same for up and down), type DIAGONAL_KNOWN; its colour is green while the
pose is ``valid`` and red when not.

Each message's header timestamp and its log time are one clock, the caller's ``stamp_ns``:
the receive time for a live view (the 3-D panel then finds every transform at "now"), the
payload's sensor time ``t`` for a replay's MCAP file (playback at the flight's pace). The
sensor time is always in the JSON channels' ``t``. An innovation record is stamped
``stamp_ns + (t_record − t)``: its measurement time on the same clock.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from typing import Any

import foxglove
from foxglove.channels import FrameTransformChannel, LocationFixChannel, PoseInFrameChannel
from foxglove.messages import (
    Color,
    FrameTransform,
    LocationFix,
    LocationFixPositionCovarianceType,
    Pose,
    PoseInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)

from sinsd.publish.payloads import TOPICS, Bias, Health, Innovations, Payload, Timing, topic_of
from sinsd.publish.payloads import Pose as SinsdPose
from sinsd.publish.schemas import SCHEMA_DIR

# Health state -> the number ``/P/state.code`` plots.
STATE_CODES = {"WAIT_INIT": 0, "ALIGNING": 1, "RUNNING": 2, "DEGRADED": 3, "STALE": 4}
INNOVATION_KINDS = ("position", "velocity", "velocity_ne", "zupt", "zaru")
_SQRT_HALF = math.sqrt(0.5)
ENU_FROM_NED_XYZW = (_SQRT_HALF, _SQRT_HALF, 0.0, 0.0)  # rotation ENU <- NED, (x, y, z, w)
VALID_COLOR = Color(r=0.1, g=0.8, b=0.2, a=1.0)
INVALID_COLOR = Color(r=0.9, g=0.1, b=0.1, a=1.0)

STATE_SCHEMA: dict[str, Any] = {
    "$id": "sinsd.view.state/1",
    "title": "health state as a number, for plots",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "sensor time, s"},
        "epoch": {"type": "integer"},
        "state": {"type": "string"},
        "code": {"type": "integer", "description": "WAIT_INIT 0, ALIGNING 1, RUNNING 2, "
                 "DEGRADED 3, STALE 4"},
        "nis": {"type": ["number", "null"]},
        "since_aided_s": {"type": ["number", "null"], "description": "s"},
        "nis_ratio": {"type": ["number", "null"], "description": "GNSS innovations' median "
                      "NIS / chi2 median over the window; ~1 honest, > max_nis_ratio "
                      "overconfident"},
        "degraded": {"type": "integer", "description": "number of DEGRADED reasons"},
    },
}
INNOVATION_SCHEMA: dict[str, Any] = {
    "$id": "sinsd.view.innovation/1",
    "title": "one measurement: innovation, its 1-sigma and the gate's test ratio",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "measurement time, s"},
        "epoch": {"type": "integer"},
        "innovation": {"type": "array", "items": {"type": "number"},
                       "description": "z - h(x), the measurement's unit (m, m/s, rad/s)"},
        "sigma": {"type": "array", "items": {"type": "number"},
                  "description": "sqrt of the innovation covariance diagonal, same unit"},
        "test_ratio": {"type": "number", "description": "rejected when > 1"},
        "rejected": {"type": "boolean"},
    },
}


def topic_root(prefix: str) -> str:
    """``sinsd/uav1`` -> ``/sinsd/uav1``: the vehicle's Foxglove topic prefix."""
    return "/" + prefix.strip("/")


def frame_ids(prefix: str) -> tuple[str, str, str]:
    """The vehicle's (ENU, NED, body) frame ids."""
    p = prefix.strip("/")
    return f"{p}/enu", f"{p}/ned", f"{p}/body"


def timestamp(ns: int) -> Timestamp:
    """``ns`` nanoseconds (≥ 0) as a Foxglove (sec, nsec) timestamp."""
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def time_ns(t: float) -> int:
    """``t`` s as integer nanoseconds ≥ 0 (round to nearest)."""
    return max(0, round(t * 1e9))


def location_fix(pose: SinsdPose, prefix: str, stamp_ns: int) -> LocationFix:
    """The map's message: geodetic position, ENU covariance diag(σ_E², σ_N², σ_D²) m²."""
    sn, se, sd = pose.position_sigma_m
    cov = [se * se, 0.0, 0.0, 0.0, sn * sn, 0.0, 0.0, 0.0, sd * sd]
    return LocationFix(timestamp=timestamp(stamp_ns), frame_id=frame_ids(prefix)[2],
                       latitude=pose.lat_deg, longitude=pose.lon_deg, altitude=pose.alt_m,
                       position_covariance=cov,
                       position_covariance_type=LocationFixPositionCovarianceType.DiagonalKnown,
                       color=VALID_COLOR if pose.valid else INVALID_COLOR)


def _position(pose: SinsdPose) -> Vector3:
    n, e, d = pose.position_ned_m
    return Vector3(x=n, y=e, z=d)


def _attitude(pose: SinsdPose) -> Quaternion:
    w, x, y, z = pose.quaternion  # the payload's quaternion is scalar first
    return Quaternion(x=x, y=y, z=z, w=w)


def body_pose(pose: SinsdPose) -> Pose:
    """Position NED (m) and attitude body→NED."""
    return Pose(position=_position(pose), orientation=_attitude(pose))


def pose_in_frame(pose: SinsdPose, prefix: str, stamp_ns: int) -> PoseInFrame:
    """The body pose in the vehicle's NED frame."""
    return PoseInFrame(timestamp=timestamp(stamp_ns), frame_id=frame_ids(prefix)[1],
                       pose=body_pose(pose))


def transforms(pose: SinsdPose, prefix: str,
               stamp_ns: int) -> tuple[FrameTransform, FrameTransform]:
    """ENU→NED (fixed, see the module docstring) and NED→body at ``stamp_ns``."""
    enu, ned, body = frame_ids(prefix)
    ts = timestamp(stamp_ns)
    qx, qy, qz, qw = ENU_FROM_NED_XYZW
    return (FrameTransform(timestamp=ts, parent_frame_id=enu, child_frame_id=ned,
                           translation=Vector3(x=0.0, y=0.0, z=0.0),
                           rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            FrameTransform(timestamp=ts, parent_frame_id=ned, child_frame_id=body,
                           translation=_position(pose), rotation=_attitude(pose)))


def state_message(health: Health) -> dict[str, Any]:
    """``/P/state``: the health state with its number (``STATE_CODES``)."""
    return {"t": health.t, "epoch": health.epoch, "state": health.state,
            "code": STATE_CODES[health.state], "nis": health.nis,
            "since_aided_s": health.since_aided_s, "nis_ratio": health.nis_ratio,
            "degraded": len(health.degraded)}


def innovation_messages(inn: Innovations) -> list[tuple[str, float, dict[str, Any]]]:
    """(kind, t, message) per record: innovation ν, σ = √diag(S), test ratio, rejected."""
    return [(r.kind, r.t, {"t": r.t, "epoch": inn.epoch, "innovation": list(r.innovation),
                           "sigma": [math.sqrt(v) for v in r.variance],
                           "test_ratio": r.test_ratio, "rejected": r.rejected})
            for r in inn.records]


def _json_schema(name: str, body: dict[str, Any] | bytes) -> foxglove.Schema:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    return foxglove.Schema(name=name, encoding="jsonschema", data=data)


def _payload_schemas() -> dict[str, foxglove.Schema]:
    """Kind -> the committed JSON Schema of that payload (``sinsd/schemas``)."""
    out = {}
    for kind, model in TOPICS.items():
        name = model.model_fields["schema_"].default
        out[kind] = _json_schema(name, (SCHEMA_DIR / f"{kind}.json").read_bytes())
    return out


@dataclass
class VehicleChannels:
    """The channels of one vehicle (see the module docstring for the topics)."""

    prefix: str
    fix: Any
    pose: Any
    tf: Any
    payload: dict[str, foxglove.Channel]
    state: foxglove.Channel
    innovation: dict[str, foxglove.Channel] = field(default_factory=dict)

    def channels(self) -> list[Any]:
        """Every channel of the vehicle."""
        return [self.fix, self.pose, self.tf, self.state, *self.payload.values(),
                *self.innovation.values()]


@dataclass
class BridgeStats:
    """Counts since start: ``payloads`` handled, Foxglove ``messages`` logged."""

    payloads: int = 0
    messages: int = 0
    vehicles: int = 0


class FoxgloveBridge:
    """Logs sinsd payloads on a ``foxglove.Context``'s channels, one set per vehicle.

    Thread-safe: Zenoh callbacks of several subscribers may call :meth:`handle` at once.
    """

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self._schemas = _payload_schemas()
        self._vehicles: dict[str, VehicleChannels] = {}
        self._lock = threading.Lock()
        self.stats = BridgeStats()

    @property
    def prefixes(self) -> list[str]:
        with self._lock:
            return list(self._vehicles)

    def vehicle(self, prefix: str) -> VehicleChannels:
        """The channels of ``prefix``, advertised the first time it is asked for."""
        with self._lock:
            ch = self._vehicles.get(prefix)
            if ch is None:
                ch = self._vehicles[prefix] = self._create(prefix)
                self.stats.vehicles += 1
            return ch

    def _create(self, prefix: str) -> VehicleChannels:
        root, ctx = topic_root(prefix), self.context
        payload = {kind: foxglove.Channel(
            f"{root}/{'nav' if kind == 'pose' else kind}", schema=schema,
            message_encoding="json", context=ctx) for kind, schema in self._schemas.items()}
        inn_schema = _json_schema(INNOVATION_SCHEMA["$id"], INNOVATION_SCHEMA)
        return VehicleChannels(
            prefix=prefix,
            fix=LocationFixChannel(f"{root}/fix", context=ctx),
            pose=PoseInFrameChannel(f"{root}/pose", context=ctx),
            tf=FrameTransformChannel(f"{root}/tf", context=ctx),
            payload=payload,
            state=foxglove.Channel(f"{root}/state",
                                   schema=_json_schema(STATE_SCHEMA["$id"], STATE_SCHEMA),
                                   message_encoding="json", context=ctx),
            innovation={k: foxglove.Channel(f"{root}/innovation/{k}", schema=inn_schema,
                                            message_encoding="json", context=ctx)
                        for k in INNOVATION_KINDS})

    def handle(self, prefix: str, payload: Payload, *, stamp_ns: int,
               raw: bytes | None = None) -> int:
        """Log one payload of vehicle ``prefix`` at ``stamp_ns`` (header stamp and log time,
        ns ≥ 0); returns the number of messages logged. ``raw``: the payload's wire bytes
        when the caller has them (logged as is on the JSON channel)."""
        ch = self.vehicle(prefix)
        kind = topic_of(payload)
        data = raw if raw is not None else payload.model_dump_json().encode()
        stamp_ns = max(0, int(stamp_ns))
        ch.payload[kind].log(data, log_time=stamp_ns)
        n = 1
        if isinstance(payload, SinsdPose):
            ch.fix.log(location_fix(payload, prefix, stamp_ns), log_time=stamp_ns)
            ch.pose.log(pose_in_frame(payload, prefix, stamp_ns), log_time=stamp_ns)
            for tf in transforms(payload, prefix, stamp_ns):
                ch.tf.log(tf, log_time=stamp_ns)
            n += 4
        elif isinstance(payload, Health):
            ch.state.log(json.dumps(state_message(payload)).encode(), log_time=stamp_ns)
            n += 1
        elif isinstance(payload, Innovations):
            for kind_, t, msg in innovation_messages(payload):
                at = max(0, stamp_ns + round((t - payload.t) * 1e9))
                ch.innovation[kind_].log(json.dumps(msg).encode(), log_time=at)
                n += 1
        elif not isinstance(payload, Bias | Timing):
            raise TypeError(f"not a sinsd payload: {type(payload).__name__}")
        with self._lock:
            self.stats.payloads += 1
            self.stats.messages += n
        return n

    def close(self) -> None:
        """Unadvertise every channel."""
        with self._lock:
            vehicles, self._vehicles = list(self._vehicles.values()), {}
        for v in vehicles:
            for c in v.channels():
                c.close()
