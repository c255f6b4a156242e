"""The autopilot's own navigation solution in a log, to compare an estimate with.

``read_reference(path)`` returns a ``Reference``: arrays on the times of the solution's position
record, boot time in s (the time base of ``drivers.ulog``/``drivers.dataflash`` and of the
MAVLink decoder's ``time_boot_ms``/``time_usec``), geodetic position, NED velocity and roll,
pitch, yaw (rad, body FRD → NED, ZYX). Velocity and attitude logged at other times are
interpolated linearly onto the position times (yaw unwrapped first); outside their span
they are NaN.

- ULog: ``vehicle_global_position`` (``lat``/``lon`` float deg, ``alt_ellipsoid`` m: the datum
  of ``drivers.ulog``'s fixes), ``vehicle_local_position`` ``vx/vy/vz``, ``vehicle_attitude``
  ``q`` (scalar first, body → NED).
- DataFlash: the EKF's solution, ``XKF1``/``NKF1``/``EKF1`` (first present; core 0) for
  ``Roll/Pitch/Yaw`` deg and ``VN/VE/VD`` m/s, with ``AHR2`` ``Lat/Lng/Alt`` (deg, m above MSL,
  the datum of ``GPS``) for the position. ``ATT`` is not used: it is the solution the vehicle
  flew on, which is the DCM (no velocity, no position) when ``AHRS_EKF_USE`` is 0.
- .tlog: ``GLOBAL_POSITION_INT`` (``lat``/``lon`` × 1e-7 deg, ``alt`` mm above MSL,
  ``vx/vy/vz`` cm/s) and ``ATTITUDE`` (rad), time ``time_boot_ms``, from the system that sends
  ``GLOBAL_POSITION_INT`` first. A log holding several boots (boot time jumps back by more
  than 1 s) is split there and the segment with the longest position span is used. Rows with
  ``lat = lon = 0`` (no origin yet) are dropped, and so are rows the autopilot itself does not
  call an absolute position: where the log has ``EKF_STATUS_REPORT``, a row counts only while
  the latest report's ``flags`` has ``EKF_POS_HORIZ_ABS`` (ArduPilot sends
  ``GLOBAL_POSITION_INT`` before its EKF has an origin, with an altitude near 0 instead of
  the height above MSL). When the log's ``GPS_RAW_INT`` carry an ``alt_ellipsoid`` (the height
  the MAVLink decoder gives its fixes), the reference's MSL altitude is moved to the ellipsoid
  by the median geoid separation N = ``alt_ellipsoid − alt`` of those fixes, so that the two
  are compared on one datum (``alt_datum = "ellipsoid"``).

What was read is in ``Reference.source``; the choice is also logged.

:func:`accuracy` compares an estimate with a reference: RMSE of the horizontal and vertical
position (m, in the local NED frame at the first compared reference point) and of roll,
pitch and yaw (deg, each difference wrapped to [−180°, 180°)), on the estimate's times inside
the reference's span, and only on the estimate's boot that overlaps the reference most.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drivers.logformat import log_format

Array = NDArray[np.float64]
BOOT_JUMP_S = 1.0  # a boot time this far below the last one starts a new boot
EKF_POS_HORIZ_ABS = 16  # MAVLink ESTIMATOR_STATUS_FLAGS bit: the EKF has an absolute position
WGS84_A_M = 6378137.0  # WGS-84 semi-major axis (m)
WGS84_E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared
_log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Reference:
    """The autopilot's solution: ``t_s`` (N,) boot s; ``lat_deg``/``lon_deg``/``alt_m`` (N,);
    ``vel_ned_mps`` (N, 3); ``rpy_rad`` (N, 3) roll, pitch, yaw; ``alt_datum`` ``"ellipsoid"``
    or ``"msl"``; ``source`` the records read."""

    t_s: Array
    lat_deg: Array
    lon_deg: Array
    alt_m: Array
    vel_ned_mps: Array
    rpy_rad: Array
    alt_datum: str
    source: str

    def position_at(self, t_s: Array) -> Array:
        """(M, 3) lat deg, lon deg, alt m interpolated at ``t_s``; NaN outside the span."""
        return np.stack([interp(t_s, self.t_s, x)
                         for x in (self.lat_deg, self.lon_deg, self.alt_m)], axis=1)


def interp(t: Array, ts: Array, x: Array, *, angle: bool = False) -> Array:
    """``x(ts)`` linearly interpolated at ``t`` over the finite rows of ``x`` (NaN outside
    their span); an angle is unwrapped first and wrapped to (-π, π] after."""
    t = np.asarray(t, dtype=float)
    ok = np.isfinite(x)  # a NaN row (e.g. before the attitude's first record) is skipped
    ts, x = np.asarray(ts)[ok], np.asarray(x)[ok]
    if len(ts) == 0:
        return np.full(t.shape, math.nan)
    y = np.interp(t, ts, np.unwrap(x) if angle else x)
    y[(t < ts[0]) | (t > ts[-1])] = math.nan
    return np.angle(np.exp(1j * y)) if angle else y


def _on(t: Array, ts: Array, rpy: Array) -> Array:
    return np.stack([interp(t, ts, rpy[:, k], angle=True) for k in range(3)], axis=1)


def euler_from_quaternion(q: Array) -> Array:
    """(N, 3) roll, pitch, yaw (rad, ZYX) of (N, 4) body→NED quaternions, scalar first."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def read_reference(path: str | Path) -> Reference:
    """The solution logged in a ULog, DataFlash or .tlog file (see the module docstring)."""
    fmt = log_format(path)
    if fmt == "ulog":
        ref = _ulog(path)
    elif fmt == "dataflash":
        ref = _dataflash(path)
    elif fmt == "tlog":
        ref = _tlog(path)
    else:
        raise ValueError(f"{path}: a {fmt} log holds no navigation solution; expected a ULog, "
                         "DataFlash or .tlog file")
    _log.info("%s: reference %s, %d rows, %.1f s", path, ref.source, len(ref.t_s),
              ref.t_s[-1] - ref.t_s[0] if len(ref.t_s) else 0.0)
    return ref


def _ulog(path: str | Path) -> Reference:
    from drivers.ulog import boot_s, open_ulog, topic

    u = open_ulog(path)
    gp, lp, att = (topic(u, n) for n in
                   ("vehicle_global_position", "vehicle_local_position", "vehicle_attitude"))
    if gp is None:
        raise ValueError(f"{path}: no vehicle_global_position in the log")
    t = boot_s(gp)
    vel = np.full((len(t), 3), math.nan)
    if lp is not None:
        tl = boot_s(lp)
        vel = np.stack([interp(t, tl, lp[k].astype(float)) for k in ("vx", "vy", "vz")], axis=1)
    rpy = np.full((len(t), 3), math.nan)
    if att is not None:
        q = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1).astype(float)
        rpy = _on(t, boot_s(att), euler_from_quaternion(q))
    alt = gp["alt_ellipsoid"] if "alt_ellipsoid" in gp else gp["alt"]
    return Reference(t, gp["lat"].astype(float), gp["lon"].astype(float), alt.astype(float), vel,
                     rpy, "ellipsoid" if "alt_ellipsoid" in gp else "msl",
                     "vehicle_global_position + vehicle_local_position + vehicle_attitude")


def _dataflash(path: str | Path) -> Reference:
    from drivers.dataflash import boot_time_s, records
    from drivers.samples import Counters

    ekf_names = ("XKF1", "NKF1", "EKF1")
    ekf: dict[str, list] = {n: [] for n in ekf_names}
    ahr2: list = []
    for m in records(path, Counters()):
        name = m.get_type()
        if name in ekf and int(getattr(m, "C", 0)) == 0:
            ekf[name].append((boot_time_s(m), m.Roll, m.Pitch, m.Yaw, m.VN, m.VE, m.VD))
        elif name == "AHR2":
            ahr2.append((boot_time_s(m), m.Lat, m.Lng, m.Alt))
        elif name == "PARM" and m.Name == "AHRS_EKF_USE":
            _log.info("%s: AHRS_EKF_USE = %g", path, m.Value)
    name = next((n for n in ekf_names if ekf[n]), None)
    if name is None or not ahr2:
        raise ValueError(f"{path}: no EKF solution (one of {', '.join(ekf_names)}, and AHR2)")
    e = np.array(ekf[name], dtype=float)
    a = np.array(ahr2, dtype=float)
    t = e[:, 0]
    pos = [interp(t, a[:, 0], a[:, k]) for k in (1, 2, 3)]
    return Reference(t, *pos, e[:, 4:7], np.radians(e[:, 1:4]), "msl", f"{name} + AHR2")


def _tlog(path: str | Path) -> Reference:
    import drivers.mavlink  # noqa: F401  (first: it fixes pymavlink to MAVLink 2 for the process)

    # isort: split
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    gpi: list[tuple[float, ...]] = []
    att: list[tuple[float, ...]] = []
    sep: list[float] = []  # alt_ellipsoid − alt of the GPS_RAW_INT fixes, m
    sysid, seg, last = None, 0, -math.inf
    ekf_abs: bool | None = None  # the latest EKF_STATUS_REPORT's POS_HORIZ_ABS (None: none yet)
    ekf_seen = False
    not_abs = 0
    try:
        while (m := conn.recv_match(type=["GLOBAL_POSITION_INT", "ATTITUDE",
                                          "EKF_STATUS_REPORT", "GPS_RAW_INT"])) is not None:
            kind = m.get_type()
            if sysid is None and kind == "GLOBAL_POSITION_INT":
                sysid = m.get_srcSystem()
            if sysid is not None and m.get_srcSystem() != sysid:
                continue
            if kind == "EKF_STATUS_REPORT":
                ekf_abs, ekf_seen = bool(m.flags & EKF_POS_HORIZ_ABS), True
                continue
            if kind == "GPS_RAW_INT":
                alt_e = getattr(m, "alt_ellipsoid", 0)
                if m.fix_type >= 3 and alt_e:
                    sep.append((alt_e - m.alt) * 1e-3)
                continue
            if sysid is None:
                continue
            t = m.time_boot_ms * 1e-3
            if t < last - BOOT_JUMP_S:
                seg += 1
                ekf_abs = None  # a new boot: its EKF has not reported yet
            last = t
            if kind == "ATTITUDE":
                att.append((seg, t, m.roll, m.pitch, m.yaw))
            elif m.lat or m.lon:
                if ekf_seen and not ekf_abs:
                    not_abs += 1
                    continue
                gpi.append((seg, t, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                            m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
    finally:
        conn.close()
    if not gpi:
        raise ValueError(f"{path}: no GLOBAL_POSITION_INT with an absolute position in the log")
    if not_abs:
        _log.info("%s: %d GLOBAL_POSITION_INT rows dropped (EKF_STATUS_REPORT without "
                  "POS_HORIZ_ABS)", path, not_abs)
    g = np.array(gpi, dtype=float)
    a = np.array(att, dtype=float).reshape(-1, 5)
    spans = {s: np.ptp(g[g[:, 0] == s, 1]) for s in np.unique(g[:, 0])}
    best = max(spans, key=lambda s: spans[s])
    boots = seg + 1
    if boots > 1:
        _log.info("%s: %d boots; using boot %d (%.1f s of positions)", path, boots,
                  int(best) + 1, spans[best])
    g, a = g[g[:, 0] == best], a[a[:, 0] == best]
    t = g[:, 1]
    alt, datum = g[:, 4], "msl"
    if sep:
        n_m = float(np.median(sep))
        alt, datum = alt + n_m, "ellipsoid"
        _log.info("%s: reference altitude moved to the ellipsoid by N = %.2f m (GPS_RAW_INT "
                  "alt_ellipsoid − alt)", path, n_m)
    return Reference(t, g[:, 2], g[:, 3], alt, g[:, 5:8], _on(t, a[:, 1], a[:, 2:5]), datum,
                     "GLOBAL_POSITION_INT + ATTITUDE"
                     + (" (EKF_STATUS_REPORT: absolute position only)" if ekf_seen else "")
                     + (f" (boot {int(best) + 1} of {boots})" if boots > 1 else ""))


# --- comparison --------------------------------------------------------------------------

@dataclass(frozen=True)
class Accuracy:
    """RMSE of an estimate against a reference: ``horizontal_m``, ``vertical_m``, ``roll_deg``,
    ``pitch_deg``, ``yaw_deg``, over ``n`` compared times spanning ``span_s`` s."""

    n: int
    span_s: float
    horizontal_m: float
    vertical_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float

    def row(self) -> str:
        """One line: ``h 0.50 m, v 1.46 m, roll 0.32°, pitch 0.29°, yaw 2.6° (n, span)``."""
        return (f"h {self.horizontal_m:.2f} m, v {self.vertical_m:.2f} m, roll "
                f"{self.roll_deg:.2f}°, pitch {self.pitch_deg:.2f}°, yaw {self.yaw_deg:.2f}° "
                f"({self.n} times over {self.span_s:.0f} s)")


def ecef(lat_deg: Array, lon_deg: Array, h_m: Array) -> Array:
    """(N, 3) WGS-84 Earth-centred Earth-fixed position (m) of geodetic lat, lon (deg), h (m):
    x = (R_N + h) cos φ cos λ, y = (R_N + h) cos φ sin λ, z = (R_N (1 − e²) + h) sin φ,
    R_N = a / √(1 − e² sin² φ)."""
    lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
    h = np.asarray(h_m, float)
    rn = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(rn + h) * np.cos(lat) * np.cos(lon), (rn + h) * np.cos(lat) * np.sin(lon),
                     (rn * (1.0 - WGS84_E2) + h) * np.sin(lat)], axis=-1)


def ned_of(lat_deg: Array, lon_deg: Array, h_m: Array,
           origin: tuple[float, float, float]) -> Array:
    """(N, 3) north, east, down (m) of geodetic points in the local frame at ``origin``
    (lat deg, lon deg, h m): C_ne (p_e − p_e0) with C_ne the ECEF → NED rotation at the
    origin."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    d = ecef(lat_deg, lon_deg, h_m) - ecef(np.array([origin[0]]), np.array([origin[1]]),
                                          np.array([origin[2]]))[0]
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    c = np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])
    return d @ c.T


def boot_segments(t_s: Array) -> list[slice]:
    """Runs of ``t_s`` (arrival order) split where the time jumps back by more than
    ``BOOT_JUMP_S`` (a reboot of the autopilot)."""
    t = np.asarray(t_s, float)
    cuts = [0, *(np.nonzero(np.diff(t) < -BOOT_JUMP_S)[0] + 1).tolist(), len(t)]
    return [slice(a, b) for a, b in itertools.pairwise(cuts) if b > a]


def wrap_deg(a: Array) -> Array:
    """Angles (deg) wrapped to [−180, 180)."""
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


def accuracy(t_s: Array, lat_deg: Array, lon_deg: Array, alt_m: Array, rpy_rad: Array,
             ref: Reference) -> Accuracy:
    """RMSE of an estimate (times ``t_s`` in arrival order, geodetic position, (N, 3) roll,
    pitch, yaw rad) against ``ref`` interpolated at its times: on the estimate's boot (see
    :func:`boot_segments`) that overlaps the reference's span most, at the times where the
    reference has a position and an attitude. Horizontal and vertical errors in the NED frame
    at the first compared reference point; angle errors wrap(est − ref). ValueError when no
    time is compared."""
    t = np.asarray(t_s, float)
    segs = boot_segments(t)
    if not segs:
        raise ValueError("no estimate to compare")

    def overlap(s: slice) -> float:
        return max(0.0, min(t[s].max(), ref.t_s[-1]) - max(t[s].min(), ref.t_s[0]))

    sel = max(segs, key=overlap)
    t = t[sel]
    pos = ref.position_at(t)
    rr = np.stack([interp(t, ref.t_s, ref.rpy_rad[:, k], angle=True) for k in range(3)], axis=1)
    ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(rr), axis=1)
    if not ok.any():
        raise ValueError("the estimate's times are outside the reference's span")
    idx = np.arange(sel.start, sel.stop)[ok]
    pos, rr = pos[ok], rr[ok]
    origin = (float(pos[0, 0]), float(pos[0, 1]), float(pos[0, 2]))
    est = ned_of(np.asarray(lat_deg, float)[idx], np.asarray(lon_deg, float)[idx],
                 np.asarray(alt_m, float)[idx], origin)
    d = est - ned_of(pos[:, 0], pos[:, 1], pos[:, 2], origin)
    ang = wrap_deg(np.degrees(np.asarray(rpy_rad, float)[idx] - rr))

    def rms(x: Array) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    return Accuracy(int(ok.sum()), float(t[ok][-1] - t[ok][0]),
                    rms(np.hypot(d[:, 0], d[:, 1])), rms(d[:, 2]), *(rms(ang[:, k])
                                                                    for k in range(3)))
