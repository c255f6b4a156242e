"""Typed values that sources hand to the runtime, and the counters they keep.

Units are SI (``docs/conventions.md``); times are *sensor* time in seconds (the bridge's clock
for the CAN bridge, the autopilot's ``time_usec``/``time_boot_ms`` for MAVLink, the autopilot's
boot time for ULog and DataFlash logs), never the host's clock.
Vectors are body axes (FRD) after the configured mounting rotation.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# Reasons a frame/message is rejected. Each is a counter ``rejected.<reason>``.
REJECT_REASONS: dict[str, str] = {
    "crc": "bridge CRC-8/SAE-J1850 mismatch",
    "dlc": "bridge frame with a length other than 8",
    "unknown_id": "CAN identifier not in the bridge layout (or extended/remote frame)",
    "error_frame": "CAN error frame reported by the interface",
    "unpaired": "IMU half whose other half (same SAMPLE_CTR) never arrived",
    "partner_rejected": "sound IMU half whose other half was rejected (the sample's fault is "
                        "counted under that half's reason only)",
    "stale": "ND = 0 in an IMU word (bridge) or IMU fields not updated (HIGHRES_IMU)",
    "no_sync": "IMU half before the first IMU_SYNC (no sensor time yet): dropped",
    "duplicate": "IMU half repeated for a SAMPLE_CTR already paired",
    "bad_data": "MAVLink garbage, bad CRC or bad length (one count per resynchronisation)",
    "signature": "MAVLink 2 message unsigned or badly signed while a key is configured",
    "no_fix": "GNSS message with fix type < 2",
    "invalid": "MAVLink values out of range (NaN reading, |lat| > 90°, zero quaternion)",
    "other_system": "MAVLink IMU/GNSS/attitude message from a system other than source_system",
    "other_component": "MAVLink IMU/GNSS/attitude message from a component other than "
                       "source_component",
    "time_backwards": "autopilot log record not later than the previous accepted one of its "
                      "stream",
    "bad_record": "autopilot log bytes that are not a record (one count per resynchronisation) "
                  "or a file its reader reports corrupt",
}


@dataclass(frozen=True, slots=True, eq=False)
class ImuSample:
    """One IMU reading in body axes.

    ``t_s`` sensor time (s); ``accel_mps2`` specific force (3,) m/s²; ``gyro_radps`` inertial
    rate (3,) rad/s; ``temperature_c`` (NaN if unknown); ``flags`` e.g. ``alarm``, ``gap``,
    ``saturated`` or a bridge flag name; ``sample_index`` the bridge's unwrapped data-ready
    counter (or a per-stream message count for MAVLink); ``source`` ``"BRIDGE"`` or the MAVLink
    message name.
    """

    t_s: float
    accel_mps2: Array
    gyro_radps: Array
    temperature_c: float
    flags: frozenset[str]
    sample_index: int
    source: str

    def to_json(self) -> dict:
        """The ``sinsd decode --json`` line for this sample."""
        return {"t": self.t_s, "sample": self.sample_index,
                "accel_mps2": [float(x) for x in self.accel_mps2],
                "gyro_radps": [float(x) for x in self.gyro_radps],
                "flags": sorted(self.flags), "message": self.source}


@dataclass(frozen=True, slots=True, eq=False)
class GnssFix:
    """A GNSS solution: geodetic position (deg, deg, ellipsoid height m), NED velocity m/s (3,),
    1-σ accuracies in m and m/s (NaN = unknown), MAVLink ``GPS_FIX_TYPE`` (3 = 3-D), satellites
    used (-1 = unknown)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity_ned_mps: Array
    h_acc_m: float
    v_acc_m: float
    vel_acc_mps: float
    fix_type: int
    satellites: int = -1

    def to_json(self) -> dict:
        out = {"t": self.t_s, "lat_deg": self.lat_deg, "lon_deg": self.lon_deg,
               "alt_m": self.alt_m, "velocity_ned_mps": [_num(x) for x in self.velocity_ned_mps],
               "h_acc_m": _num(self.h_acc_m), "v_acc_m": _num(self.v_acc_m),
               "fix_type": self.fix_type}
        if self.satellites >= 0:
            out["satellites"] = self.satellites
        return {"gnss": out}


@dataclass(frozen=True, slots=True, eq=False)
class AttitudePrior:
    """An external attitude: quaternion body→NED, scalar first (4,), with a 1-σ per axis (rad)."""

    t_s: float
    quaternion: Array
    sigma_rad: float


Item = ImuSample | GnssFix | AttitudePrior


def without_imu(items: list[Item]) -> tuple[list[Item], int]:
    """The items that are not IMU samples, and how many IMU samples were dropped: what a
    GNSS link's stream keeps (its IMU messages would be a second time base)."""
    kept = [it for it in items if not isinstance(it, ImuSample)]
    return kept, len(items) - len(kept)


def _num(x: float) -> float | None:
    """JSON has no NaN: unknown accuracies are written as null."""
    x = float(x)
    return None if x != x else x


# The counters every source has from the start (see :class:`Counters`).
SOURCE_COUNTERS = ("received", "accepted", "ignored", "samples", "fixes", "missing_samples",
                   "reconnects", "bus_errors")


class Counters(Mapping[str, int]):
    """Counters a source keeps, as a flat mapping of dotted names to ints.

    Top-level: ``received``, ``accepted``, ``ignored`` (valid but unused, e.g. a HEARTBEAT or
    another system's message), ``samples``, ``fixes``, ``missing_samples`` (counter gaps:
    samples of which neither half arrived), ``reconnects``, ``bus_errors``; when they occur,
    ``bad_bytes`` and ``unsigned`` (MAVLink), ``disconnects`` (TCP peer hang-ups),
    ``resyncs`` (the bridge's counter went backwards: a restart). Grouped:
    ``rejected.<reason>`` (see ``REJECT_REASONS``), ``flagged.<flag>`` (per emitted sample:
    ``alarm``, ``gap``, ``saturated`` or a bridge flag name), ``bridge.<flag>`` (rising edges
    of BRIDGE_FLAGS bits), ``diag.<bit>`` (rising edges of DIAG_STAT bits).

    ``rejections`` is the total counted by :meth:`reject` (kept apart from the names, so a
    merged or prefixed copy keeps it): a consumer asks it, not the key names.

    Frame arithmetic, exact at any time for the bridge decoder:
    ``received == accepted + ignored + sum(rejected) + pending`` (``pending`` = halves still
    waiting for their partner; zero after ``flush()``).
    """

    __slots__ = ("_c", "_rejections")

    def __init__(self, keys: Iterable[str] = SOURCE_COUNTERS) -> None:
        self._c: dict[str, int] = dict.fromkeys(keys, 0)
        self._rejections = 0

    def __getitem__(self, key: str) -> int:
        return self._c[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._c)

    def __len__(self) -> int:
        return len(self._c)

    def __repr__(self) -> str:
        return f"Counters({self._c!r})"

    def inc(self, key: str, n: int = 1) -> None:
        self._c[key] = self._c.get(key, 0) + n

    def reject(self, reason: str, n: int = 1) -> None:
        self.inc("rejected." + reason, n)
        self._rejections += n

    @property
    def rejections(self) -> int:
        """Everything :meth:`reject` counted (including merged counters' rejections)."""
        return self._rejections

    def flag(self, name: str, n: int = 1) -> None:
        self.inc("flagged." + name, n)

    def group(self, prefix: str) -> dict[str, int]:
        """E.g. ``group("rejected")`` -> ``{"crc": 3, ...}``."""
        p = prefix + "."
        return {k[len(p):]: v for k, v in self._c.items() if k.startswith(p)}

    # Totals and groups by name (the dotted keys above), read-only.
    received = property(lambda self: self._c["received"], doc="every unit offered")
    accepted = property(lambda self: self._c["accepted"], doc="units passed on")
    missing_samples = property(lambda self: self._c["missing_samples"],
                               doc="samples lost, from counter gaps")
    reconnects = property(lambda self: self._c["reconnects"], doc="link re-opens")
    rejected = property(lambda self: self.group("rejected"), doc="rejections by reason")
    flagged = property(lambda self: self.group("flagged"), doc="flags by name")
    bridge_flags = property(lambda self: self.group("bridge"), doc="bridge flag counts")

    def as_dict(self) -> dict[str, int | dict[str, int]]:
        """Nested, JSON-ready: top-level ints plus ``rejected``/``flagged``/``bridge`` objects."""
        out: dict[str, int | dict[str, int]] = {}
        for k, v in self._c.items():
            if "." in k:
                g, name = k.split(".", 1)
                out.setdefault(g, {})[name] = v  # type: ignore[index]
            else:
                out[k] = v
        for g in ("rejected", "flagged", "bridge"):
            out.setdefault(g, {})
        return out

    def summary(self) -> dict:
        """The ``sinsd decode`` summary object."""
        # "alarm" is always present (0 when none), as the decode contract names it.
        return {"received": self.received, "accepted": self.accepted,
                "rejected": self.rejected, "flagged": {"alarm": 0, **self.flagged},
                "missing_samples": self.missing_samples}

    def merge(self, other: Mapping[str, int], prefix: str = "") -> None:
        """Add ``other``'s counts (names prefixed by ``prefix``) and, if it is a ``Counters``,
        its rejections."""
        for k, v in other.items():
            self.inc(prefix + k, int(v))
        if isinstance(other, Counters):
            self._rejections += other._rejections
