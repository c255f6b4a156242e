"""The MAVLink decoder: bytes in, ``ImuSample``/``GnssFix``/``AttitudePrior`` out, no I/O.

``MavlinkDecoder`` frames the byte stream itself rather than through pymavlink's
``parse_buffer``: on a bad CRC pymavlink's robust parser throws away the whole claimed frame,
which loses good packets after a stray 0xFD; this framer skips one byte and rescans, so a
corrupt stream or log loses only the bytes that are actually bad (one ``bad_data`` count per
contiguous bad run). Packets are decoded and signature-checked by pymavlink's own
``MAVLink.decode``.

Times are the autopilot's: ``time_usec`` × 1e-6 or ``time_boot_ms`` × 1e-3 s, as sent.
Messages, units, signing and source filtering: ``docs/mavlink.md``. The live link is
``drivers.mavlink_source``, the .tlog format ``drivers.tlog``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from drivers.adis16354 import G0_MPS2
from drivers.samples import AttitudePrior, Counters, GnssFix, ImuSample, Item

# pymavlink chooses MAVLink 1 or 2 from this variable when mavutil is first imported. Set it
# here, once, before that import: signing and the extension fields need MAVLink 2.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

mavlink = mavutil.mavlink
if getattr(mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":  # pragma: no cover
    raise ImportError("pymavlink was imported for MAVLink 1 before drivers.mavlink; "
                      "import drivers.mavlink first or set MAVLINK20=1")

IMU_MESSAGES = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU")
GNSS_MESSAGES = ("GPS_RAW_INT", "GPS2_RAW", "GPS_INPUT", "GLOBAL_POSITION_INT")
# The messages whose fixes come out without a ``gnss_message`` (GPS2_RAW, a second receiver,
# and GLOBAL_POSITION_INT, the autopilot's own fused solution, only when selected).
GNSS_AUTO = ("GPS_RAW_INT", "GPS_INPUT")
_HIGHRES_IMU_BITS = 0x3F  # xacc..zgyro of fields_updated
_V1, _V2 = 0xFE, 0xFD


def read_key_file(path: str | os.PathLike) -> bytes:
    """A MAVLink 2 signing key: 32 raw bytes, or 64 hex digits, in a file."""
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", "replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError(f"{path}: a signing key is 32 bytes (raw) or 64 hex digits")
    return key


def _nan_if(x: float, unknown: float) -> float:
    return math.nan if x == unknown else float(x)


class MavlinkDecoder:
    """MAVLink bytes -> ``ImuSample``/``GnssFix``/``AttitudePrior`` with counters. No I/O.

    Keyword-only configuration:

    - ``signing_key``: 32 bytes; when set, badly signed packets are rejected
      (``signature``), and so are unsigned ones unless ``allow_unsigned``, which accepts them
      and counts each under ``unsigned``. Timestamps must increase per stream; a new stream
      is accepted whatever its timestamp (the decoder has no clock), so signed logs replay.
    - ``source_system`` / ``source_component``: read IMU, GNSS and attitude messages only
      from this system / component (None = any); the others are rejected as
      ``other_system`` / ``other_component``. Messages the decoder does not read (HEARTBEAT…)
      count ``ignored`` whatever their source.
    - ``imu_message``: one of ``IMU_MESSAGES``; None locks onto the first IMU message seen, so
      two IMUs never mix in one epoch. ``imu_instance`` selects RAW_IMU's ``id``.
    - ``raw_imu_accel_lsb_mps2`` / ``raw_imu_gyro_lsb_radps``: RAW_IMU units (default
      ArduPilot's calibrated mg and mrad/s).
    - ``highres_require_updated``: HIGHRES_IMU without all six IMU bits in ``fields_updated``
      is rejected ``stale``.
    - ``mounting``: 3×3 rotation body←sensor; ``attitude_sigma_rad``: σ given to the
      autopilot's attitude as priors, ATTITUDE_QUATERNION or ATTITUDE (roll, pitch, yaw; ZYX)
      (the messages carry none).
    - ``on_packet``: called with each well-framed packet's bytes (the recorder's hook).

    GNSS: GPS_RAW_INT and GPS2_RAW (fix_type ≥ 2; ``alt_ellipsoid`` if sent, else MSL
    ``alt``; accuracies from h_acc/v_acc/vel_acc, 0 = unknown = NaN — never from eph/epv,
    which are DOP×100), GPS_INPUT (fields per ``ignore_flags``; its alt is MSL) and
    GLOBAL_POSITION_INT (the autopilot's fused solution: MSL alt, NED velocity, no accuracy).
    ``gnss_message``: one of ``GNSS_MESSAGES``, the only one that gives fixes (the others
    count ``ignored``); None gives the fixes of GPS_RAW_INT and GPS_INPUT. The NED velocity
    of a GPS_RAW_INT/GPS2_RAW fix comes from the latest GLOBAL_POSITION_INT received since the
    previous fix, else from vel/cog with an unknown (NaN) down component.
    """

    def __init__(self, *, signing_key: bytes | None = None, allow_unsigned: bool = False,
                 source_system: int | None = None, source_component: int | None = None,
                 imu_message: str | None = None, imu_instance: int = 0,
                 raw_imu_accel_lsb_mps2: float = 1e-3 * G0_MPS2,
                 raw_imu_gyro_lsb_radps: float = 1e-3, highres_require_updated: bool = True,
                 mounting: ArrayLike | None = None, attitude_sigma_rad: float = math.radians(2.0),
                 on_packet: Callable[[bytes], None] | None = None,
                 gnss_message: str | None = None) -> None:
        if imu_message is not None and imu_message not in IMU_MESSAGES:
            raise ValueError(f"imu_message must be one of {', '.join(IMU_MESSAGES)}, "
                             f"not {imu_message!r}")
        if gnss_message is not None and gnss_message not in GNSS_MESSAGES:
            raise ValueError(f"gnss_message must be one of {', '.join(GNSS_MESSAGES)}, "
                             f"not {gnss_message!r}")
        self.gnss_message = gnss_message
        self._fix_messages = GNSS_AUTO if gnss_message is None else (gnss_message,)
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")
        if allow_unsigned and signing_key is None:
            raise ValueError("allow_unsigned needs a signing_key (without one every packet "
                             "is accepted unsigned anyway)")
        for name, v in (("source_system", source_system),
                        ("source_component", source_component)):
            if v is not None and not 0 <= v <= 255:
                raise ValueError(f"{name} must be 0..255 or None, not {v!r}")
        self._mav = mavlink.MAVLink(None, 0, 0)
        self._mav.signing.secret_key = signing_key
        self._mav.signing.allow_unsigned_callback = self._allow_unsigned if allow_unsigned \
            else None
        self._frame_signed = False  # the packet being decoded carries a signature
        self._took_unsigned = False  # ... and was let through by allow_unsigned
        self._checker = mavlink.MAVLink(None, 0, 0)  # CRC-only, no signing state
        self.source_system = source_system
        self.source_component = source_component
        self.imu_message = imu_message
        self.imu_instance = imu_instance
        self._raw_a = float(raw_imu_accel_lsb_mps2)
        self._raw_g = float(raw_imu_gyro_lsb_radps)
        self._require_updated = highres_require_updated
        m = None if mounting is None else np.asarray(mounting, dtype=float).reshape(3, 3)
        self._mount = None if m is None or np.array_equal(m, np.eye(3)) else m
        self.attitude_sigma_rad = float(attitude_sigma_rad)
        self.on_packet = on_packet
        self.counters = Counters()
        self._buf = bytearray()
        self._garbage = 0
        self._imu_count = 0
        self._gpi_vel: np.ndarray | None = None
        self._handlers = {
            "RAW_IMU": self._raw_imu, "SCALED_IMU": self._scaled_imu,
            "SCALED_IMU2": self._scaled_imu, "SCALED_IMU3": self._scaled_imu,
            "HIGHRES_IMU": self._highres_imu, "GPS_RAW_INT": self._gps_raw_int,
            "GPS2_RAW": self._gps_raw_int,
            "GPS_INPUT": self._gps_input, "GLOBAL_POSITION_INT": self._global_position_int,
            "ATTITUDE_QUATERNION": self._attitude_quaternion, "ATTITUDE": self._attitude,
        }

    # -- bytes ----------------------------------------------------------------------------------
    def feed(self, data: bytes | bytearray) -> list[Item]:
        """Any chunk of a MAVLink byte stream (a datagram, a serial read, a log record)."""
        self._buf += data
        return self._scan(final=False)

    def flush(self) -> list[Item]:
        """End of stream: an incomplete frame left over is rescanned byte by byte (it may be a
        false header hiding good packets); what cannot be parsed is bad data."""
        out = self._scan(final=True)
        self._end_garbage()
        return out

    def _scan(self, *, final: bool) -> list[Item]:
        out: list[Item] = []
        buf = self._buf
        i, n = 0, len(buf)
        while i < n:
            flen = frame_len(buf, i)
            if flen is None:
                if buf[i] in (_V1, _V2) and n - i < 3 and not final:
                    break  # a header still arriving
                self._garbage += 1
                i += 1
                continue
            if n - i < flen:
                # Incomplete: wait for the rest, unless a complete CRC-valid packet starts
                # later inside the claimed span, which proves this header false.
                if final or self._later_packet(buf, i + 1, n):
                    self._garbage += 1
                    i += 1
                    continue
                break
            frame = buf[i:i + flen]
            self._frame_signed = buf[i] == _V2 and bool(buf[i + 2] & 0x01)
            self._took_unsigned = False
            try:
                msg = self._mav.decode(frame)
            except mavlink.MAVError as e:
                if "signature" in str(e).lower():  # framing and CRC were sound
                    self._end_garbage()
                    self.counters.inc("received")
                    self.counters.reject("signature")
                    if self.on_packet is not None:
                        self.on_packet(bytes(frame))
                    i += flen
                else:
                    self._garbage += 1
                    i += 1
                continue
            except Exception:  # a dialect bug must not take the daemon down
                self._garbage += 1
                i += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                # an id outside the dialect has no CRC_EXTRA, so its CRC cannot be checked:
                # treat it as noise rather than let a false header swallow good packets
                self._garbage += 1
                i += 1
                continue
            self._end_garbage()
            i += flen
            if self.on_packet is not None:
                self.on_packet(bytes(frame))
            if self._took_unsigned:
                self.counters.inc("unsigned")
            self._message(msg, out)
        del buf[:i]
        return out

    def _allow_unsigned(self, _mav, _msg_id: int) -> bool:
        """pymavlink's hook for a packet that fails the signature check: let it through if it
        carries no signature at all (a wrong signature is still rejected)."""
        if self._frame_signed:
            return False
        self._took_unsigned = True
        return True

    def _later_packet(self, buf: bytearray, j: int, n: int) -> bool:
        while j < n:
            b = buf[j]
            if b == _V2 or b == _V1:
                fl = frame_len(buf, j)
                if fl is not None and j + fl <= n and packet_ok(self._checker, buf[j:j + fl]):
                    return True
            j += 1
        return False

    def _end_garbage(self) -> None:
        if self._garbage:
            self.counters.inc("received")
            self.counters.reject("bad_data")
            self.counters.inc("bad_bytes", self._garbage)
            self._garbage = 0

    # -- messages -------------------------------------------------------------------------------
    def feed_message(self, msg) -> list[Item]:
        """An already-parsed pymavlink message (framing and signing are the caller's)."""
        out: list[Item] = []
        self._message(msg, out)
        return out

    def _message(self, msg, out: list[Item]) -> None:
        cnt = self.counters
        cnt.inc("received")
        try:
            h = self._handlers.get(msg.get_type())
            if h is None:
                cnt.inc("ignored")
                return
            if self.source_system is not None and msg.get_srcSystem() != self.source_system:
                reason = "other_system"
            elif (self.source_component is not None
                  and msg.get_srcComponent() != self.source_component):
                reason = "other_component"
            else:
                reason = h(msg, out)
        except Exception:
            reason = "bad_data"
        if reason is None:
            cnt.inc("accepted")
        elif reason == "ignored":
            cnt.inc("ignored")
        else:
            cnt.reject(reason)

    def _imu_selected(self, name: str, instance: int = 0) -> bool:
        if self.imu_message is None:
            self.imu_message = name  # lock onto the first IMU stream seen
        return name == self.imu_message and (name != "RAW_IMU" or instance == self.imu_instance)

    def _emit_imu(self, out: list[Item], t: float, acc: tuple, gyro: tuple, temp: float,
                  name: str) -> str | None:
        a = np.array(acc, dtype=float)
        g = np.array(gyro, dtype=float)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(g)) and math.isfinite(t)):
            return "invalid"
        if self._mount is not None:
            a, g = self._mount @ a, self._mount @ g
        self._imu_count += 1
        self.counters.inc("samples")
        out.append(ImuSample(t, a, g, temp, frozenset(), self._imu_count, name))
        return None

    def _raw_imu(self, m, out):
        if not self._imu_selected("RAW_IMU", getattr(m, "id", 0)):
            return "ignored"
        ka, kg = self._raw_a, self._raw_g
        temp = getattr(m, "temperature", 0)
        return self._emit_imu(out, m.time_usec * 1e-6, (m.xacc * ka, m.yacc * ka, m.zacc * ka),
                              (m.xgyro * kg, m.ygyro * kg, m.zgyro * kg),
                              temp * 0.01 if temp else math.nan, "RAW_IMU")

    def _scaled_imu(self, m, out):
        name = m.get_type()
        if not self._imu_selected(name):
            return "ignored"
        ka = 1e-3 * G0_MPS2
        temp = getattr(m, "temperature", 0)
        return self._emit_imu(out, m.time_boot_ms * 1e-3,
                              (m.xacc * ka, m.yacc * ka, m.zacc * ka),
                              (m.xgyro * 1e-3, m.ygyro * 1e-3, m.zgyro * 1e-3),
                              temp * 0.01 if temp else math.nan, name)

    def _highres_imu(self, m, out):
        if not self._imu_selected("HIGHRES_IMU"):
            return "ignored"
        if self._require_updated and (m.fields_updated & _HIGHRES_IMU_BITS) != _HIGHRES_IMU_BITS:
            return "stale"
        temp = m.temperature if m.fields_updated & 0x1000 else math.nan
        return self._emit_imu(out, m.time_usec * 1e-6, (m.xacc, m.yacc, m.zacc),
                              (m.xgyro, m.ygyro, m.zgyro), temp, "HIGHRES_IMU")

    def _gnss(self, out, fix: GnssFix) -> str | None:
        if not (abs(fix.lat_deg) <= 90 and abs(fix.lon_deg) <= 180
                and math.isfinite(fix.alt_m) and math.isfinite(fix.t_s)):
            return "invalid"
        self.counters.inc("fixes")
        out.append(fix)
        return None

    def _gps_raw_int(self, m, out):
        """GPS_RAW_INT or GPS2_RAW (the same fields)."""
        if m.get_type() not in self._fix_messages:
            return "ignored"
        if m.fix_type < 2:
            return "no_fix"
        alt_e = getattr(m, "alt_ellipsoid", 0)
        alt = (alt_e if alt_e else m.alt) * 1e-3
        if self._gpi_vel is not None:
            vel = self._gpi_vel
            self._gpi_vel = None
        elif m.vel != 65535 and m.cog != 65535:
            v, c = m.vel * 0.01, math.radians(m.cog * 0.01)
            vel = np.array([v * math.cos(c), v * math.sin(c), math.nan])
        else:
            vel = np.full(3, math.nan)
        return self._gnss(out, GnssFix(
            m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7, alt, vel,
            _nan_if(getattr(m, "h_acc", 0), 0) * 1e-3, _nan_if(getattr(m, "v_acc", 0), 0) * 1e-3,
            _nan_if(getattr(m, "vel_acc", 0), 0) * 1e-3, int(m.fix_type)))

    def _gps_input(self, m, out):
        if "GPS_INPUT" not in self._fix_messages:
            return "ignored"
        if m.fix_type < 2:
            return "no_fix"
        ign = m.ignore_flags
        nan = math.nan
        vh = not ign & 0x08
        vv = not ign & 0x10
        vel = np.array([m.vn if vh else nan, m.ve if vh else nan, m.vd if vv else nan],
                       dtype=float)
        return self._gnss(out, GnssFix(
            m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7, m.alt if not ign & 0x01 else nan,
            vel, m.horiz_accuracy if not ign & 0x40 else nan,
            m.vert_accuracy if not ign & 0x80 else nan,
            m.speed_accuracy if not ign & 0x20 else nan, int(m.fix_type)))

    def _global_position_int(self, m, out):
        """The velocity of the next GPS_RAW_INT/GPS2_RAW fix; a fix of its own only when it is
        the selected ``gnss_message`` (MSL alt, fix type 3, accuracies and satellites
        unknown), its time ``time_boot_ms``."""
        vel = np.array([m.vx, m.vy, m.vz], dtype=float) * 0.01
        if self.gnss_message != "GLOBAL_POSITION_INT":
            self._gpi_vel = vel
            return None
        if m.lat == 0 and m.lon == 0:
            return "no_fix"
        nan = math.nan
        return self._gnss(out, GnssFix(m.time_boot_ms * 1e-3, m.lat * 1e-7, m.lon * 1e-7,
                                       m.alt * 1e-3, vel, nan, nan, nan, 3, -1))

    def _attitude(self, m, out):
        """ATTITUDE (roll, pitch, yaw in rad, ZYX) as an attitude prior, like a quaternion."""
        e = np.array([m.roll, m.pitch, m.yaw], dtype=float)
        if not np.all(np.isfinite(e)):
            return "invalid"
        cr, sr = math.cos(e[0] / 2), math.sin(e[0] / 2)
        cp, sp = math.cos(e[1] / 2), math.sin(e[1] / 2)
        cy, sy = math.cos(e[2] / 2), math.sin(e[2] / 2)
        q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
        if q[0] < 0:
            q = -q
        out.append(AttitudePrior(m.time_boot_ms * 1e-3, q, self.attitude_sigma_rad))
        return None

    def _attitude_quaternion(self, m, out):
        q = np.array([m.q1, m.q2, m.q3, m.q4], dtype=float)
        n = float(np.linalg.norm(q))
        if not math.isfinite(n) or n < 0.5:
            return "invalid"
        q = q / n
        if q[0] < 0:
            q = -q
        out.append(AttitudePrior(m.time_boot_ms * 1e-3, q, self.attitude_sigma_rad))
        return None


def frame_len(buf: bytes, i: int) -> int | None:
    """Length of the packet starting at buf[i] from its header, or None if not a header."""
    if i + 3 > len(buf):
        return None
    b = buf[i]
    if b == _V2:
        inc = buf[i + 2]
        if inc & ~0x01:
            return None
        return buf[i + 1] + 12 + (13 if inc & 0x01 else 0)
    if b == _V1:
        return buf[i + 1] + 8
    return None


def packet_ok(checker, packet: bytes | bytearray) -> bool:
    """``packet`` is one whole packet of the dialect with a valid CRC (``checker``: a
    ``MAVLink`` object without signing state)."""
    try:
        return not isinstance(checker.decode(bytearray(packet)), mavlink.MAVLink_unknown)
    except Exception:
        return False
