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
  ``lat = lon = 0`` (no origin yet) are dropped.

What was read is in ``Reference.source``; the choice is also logged.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drivers.logformat import log_format

Array = NDArray[np.float64]
BOOT_JUMP_S = 1.0  # a boot time this far below the last one starts a new boot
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
    sysid, seg, last = None, 0, -math.inf
    try:
        while (m := conn.recv_match(type=["GLOBAL_POSITION_INT", "ATTITUDE"])) is not None:
            if sysid is None and m.get_type() == "GLOBAL_POSITION_INT":
                sysid = m.get_srcSystem()
            if m.get_srcSystem() != sysid:
                continue
            t = m.time_boot_ms * 1e-3
            if t < last - BOOT_JUMP_S:
                seg += 1
            last = t
            if m.get_type() == "ATTITUDE":
                att.append((seg, t, m.roll, m.pitch, m.yaw))
            elif m.lat or m.lon:
                gpi.append((seg, t, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                            m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
    finally:
        conn.close()
    if not gpi:
        raise ValueError(f"{path}: no GLOBAL_POSITION_INT with a position in the log")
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
    return Reference(t, g[:, 2], g[:, 3], g[:, 4], g[:, 5:8], _on(t, a[:, 1], a[:, 2:5]), "msl",
                     "GLOBAL_POSITION_INT + ATTITUDE"
                     + (f" (boot {int(best) + 1} of {boots})" if boots > 1 else ""))
