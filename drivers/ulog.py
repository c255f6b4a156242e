"""PX4 ULog (``.ulg``) through pyulog: IMU samples and GNSS fixes in boot-time order.

IMU: ``sensor_combined`` (the IMU PX4 itself selected and calibrated), body axes FRD:
``accelerometer_m_s2[0..2]`` specific force m/s², ``gyro_rad[0..2]`` rad/s, time ``timestamp``
µs since boot × 1e-6 s (the gyro sample time; a non-zero ``accelerometer_timestamp_relative``
is the accelerometer's offset from it, ``2147483647`` meaning invalid). A non-zero
``accelerometer_clipping``/``gyro_clipping`` flags the sample ``clipped``: a raw sample inside
its integration interval hit the sensor's range, so the interval's mean is still PX4's best
value (its EKF2 keeps fusing it) and the sample is kept and counted, not dropped as
``saturated`` (dropping a clipped interval loses the whole of a hard impact's velocity
change).

GNSS: ``vehicle_gps_position`` (the receiver PX4 selected or blended), else ``sensor_gps``.
``lat``/``lon`` int × 1e-7 deg, ``alt_ellipsoid`` int mm × 1e-3 (``alt``, above MSL, when the
ellipsoid height is absent or zero), ``vel_n/e/d_m_s`` m/s (NaN when ``vel_ned_valid`` is 0),
``eph``/``epv`` m and ``s_variance_m_s`` m/s as the 1-σ accuracies, ``fix_type`` (MAVLink
``GPS_FIX_TYPE`` values), ``satellites_used``; time ``timestamp_sample`` if set, else
``timestamp``, µs since boot.

Attitude (when asked for): ``vehicle_attitude`` ``q[0..3]`` (body FRD → NED, scalar first), time
``timestamp_sample`` if set, else ``timestamp``, as ``AttitudePrior``s with a 1-σ of
``drivers.logformat.ATTITUDE_PRIOR_SD_RAD`` (the topic carries none), or
``UNALIGNED_ATTITUDE_PRIOR_SD_RAD`` while the log's ``estimator_status_flags`` (lowest
instance) say the heading is not yet aligned in flight (``cs_mag_aligned_in_flight`` = 0 in
the latest record at or before the attitude's time): EKF2 re-aligns it after take-off.
Those flag records yield no item and count as ``ignored``.

Every data record of every topic counts once: the records read above are accepted or rejected
(``drivers.logformat.Gate``), all others are ``ignored``; a file pyulog reports corrupt adds
one ``rejected.bad_record``, and each dropout the logger recorded counts under ``dropouts``.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from drivers.logformat import (
    ATTITUDE_PRIOR_SD_RAD,
    UNALIGNED_ATTITUDE_PRIOR_SD_RAD,
    Gate,
    in_time_order,
    pick_instance,
)
from drivers.samples import Counters, GnssFix, Item

IMU_TOPIC = "sensor_combined"
GNSS_TOPICS = ("vehicle_gps_position", "sensor_gps")
ATTITUDE_TOPIC = "vehicle_attitude"
STATUS_FLAGS_TOPIC = "estimator_status_flags"
ALIGNED_FLAG = "cs_mag_aligned_in_flight"
RELATIVE_TIMESTAMP_INVALID = 2147483647
_log = logging.getLogger(__name__)


def open_ulog(path: str | Path):
    """The parsed ``pyulog.ULog``; a file that is not a ULog raises ValueError."""
    from pyulog import ULog

    try:
        return ULog(str(path))
    except OSError:
        raise
    except Exception as exc:  # pyulog raises bare Exceptions on a bad header
        raise ValueError(f"{path}: not a readable ULog ({exc})") from None


def topic(ulog, name: str, multi_id: int | None = None) -> dict[str, np.ndarray] | None:
    """The field arrays of a topic instance (lowest ``multi_id`` if None), or None."""
    found = [d for d in ulog.data_list if d.name == name
             and (multi_id is None or d.multi_id == multi_id)]
    if not found:
        return None
    return min(found, key=lambda d: d.multi_id).data


def boot_s(data: dict[str, np.ndarray]) -> np.ndarray:
    """Sample time in s since boot: ``timestamp_sample`` where non-zero, else ``timestamp``."""
    t = data["timestamp"].astype(np.int64)
    if "timestamp_sample" in data:
        ts = data["timestamp_sample"].astype(np.int64)
        t = np.where(ts > 0, ts, t)
    return t * 1e-6


def read_ulog(path: str | Path, *, counters: Counters, imu_instance: int | None = None,
              gnss_topic: str | None = None, attitude: bool = False,
              info: dict[str, str] | None = None) -> list[Item]:
    """``ImuSample``s and ``GnssFix``es of a ULog, in boot-time order, counted into
    ``counters``. ``imu_instance`` picks a ``sensor_combined`` ``multi_id`` (default the
    lowest); ``gnss_topic`` one of ``GNSS_TOPICS`` (default the first present); ``attitude``
    adds ``vehicle_attitude`` as ``AttitudePrior``s. ``info`` receives the choices as text
    (``imu``, ``gnss``, ``attitude``, ``time``, ``gnss_accuracy``)."""
    ulog = open_ulog(path)
    gate = Gate(counters)
    out: list[Item] = []
    imu_ids = [d.multi_id for d in ulog.data_list if d.name == IMU_TOPIC]
    imu_id = pick_instance(IMU_TOPIC, path, imu_ids, imu_instance)
    present = [n for n in GNSS_TOPICS if topic(ulog, n) is not None]
    if gnss_topic is not None and gnss_topic not in GNSS_TOPICS:
        raise ValueError(f"gnss_topic: {gnss_topic!r} is not one of {', '.join(GNSS_TOPICS)}")
    gnss = gnss_topic or (present[0] if present else None)
    _log.info("%s: ULog, IMU %s[%d], GNSS %s, time = µs since boot", path, IMU_TOPIC, imu_id,
              gnss or "none")
    used = {(IMU_TOPIC, imu_id)}
    _imu(gate, out, topic(ulog, IMU_TOPIC, imu_id))
    if gnss is not None:
        data = topic(ulog, gnss)
        if data is None:
            raise ValueError(f"{path}: no {gnss} records; present: {', '.join(present)}")
        used.add((gnss, min(d.multi_id for d in ulog.data_list if d.name == gnss)))
        _gnss(gate, out, gnss, data)
    att = topic(ulog, ATTITUDE_TOPIC) if attitude else None
    if att is not None:
        used.add((ATTITUDE_TOPIC, min(d.multi_id for d in ulog.data_list
                                      if d.name == ATTITUDE_TOPIC)))
        q = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1).astype(float)
        t_att = boot_s(att)
        sd = _attitude_sd(topic(ulog, STATUS_FLAGS_TOPIC), t_att)
        for t, qi, s in zip(t_att, q, sd, strict=True):
            gate.attitude(out, ATTITUDE_TOPIC, float(t), qi, float(s))
    if info is not None:
        info.update(imu=f"{IMU_TOPIC}[{imu_id}]", gnss=gnss or "none",
                    attitude=ATTITUDE_TOPIC if att is not None else "none",
                    time="µs since boot (timestamp; timestamp_sample for GNSS and attitude)",
                    gnss_accuracy="eph/epv/s_variance_m_s from the receiver")
    for d in ulog.data_list:
        if (d.name, d.multi_id) not in used:
            gate.ignore(len(d.data["timestamp"]))
    if ulog.file_corruption:
        gate.reject("bad_record")
    if ulog.dropouts:
        counters.inc("dropouts", len(ulog.dropouts))
    return in_time_order(out)


def _attitude_sd(flags: dict[str, np.ndarray] | None, t_s: np.ndarray) -> np.ndarray:
    """1-σ (rad) of the attitude priors at ``t_s``: ``UNALIGNED_ATTITUDE_PRIOR_SD_RAD`` where
    the latest ``estimator_status_flags`` record at or before t has ``cs_mag_aligned_in_flight``
    = 0 (and before the first record), else ``ATTITUDE_PRIOR_SD_RAD``; the latter everywhere
    when the log has no such flags."""
    if flags is None or ALIGNED_FLAG not in flags:
        return np.full(len(t_s), ATTITUDE_PRIOR_SD_RAD)
    tf = boot_s(flags)
    order = np.argsort(tf, kind="stable")
    tf, aligned = tf[order], flags[ALIGNED_FLAG][order] != 0
    i = np.searchsorted(tf, t_s, side="right") - 1
    ok = (i >= 0) & aligned[np.maximum(i, 0)]
    return np.where(ok, ATTITUDE_PRIOR_SD_RAD, UNALIGNED_ATTITUDE_PRIOR_SD_RAD)


def _imu(gate: Gate, out: list[Item], d: dict[str, np.ndarray]) -> None:
    t = d["timestamp"] * 1e-6
    acc = np.stack([d[f"accelerometer_m_s2[{i}]"] for i in range(3)], axis=1).astype(float)
    gyr = np.stack([d[f"gyro_rad[{i}]"] for i in range(3)], axis=1).astype(float)
    rel = d.get("accelerometer_timestamp_relative")
    if rel is not None:
        acc[rel == RELATIVE_TIMESTAMP_INVALID] = math.nan
    clip = np.zeros(len(t), dtype=bool)
    for k in ("accelerometer_clipping", "gyro_clipping"):
        if k in d:
            clip |= d[k] != 0
    clipped = frozenset({"clipped"})
    for i in range(len(t)):
        gate.imu(out, IMU_TOPIC, float(t[i]), acc[i], gyr[i],
                 flags=clipped if clip[i] else frozenset())


def _gnss(gate: Gate, out: list[Item], name: str, d: dict[str, np.ndarray]) -> None:
    t = boot_s(d)
    alt_mm = d["alt"].astype(float)
    if "alt_ellipsoid" in d:
        alt_mm = np.where(d["alt_ellipsoid"] != 0, d["alt_ellipsoid"], alt_mm)
    vel = np.stack([d[f"vel_{a}_m_s"] for a in "ned"], axis=1).astype(float)
    if "vel_ned_valid" in d:
        vel[d["vel_ned_valid"] == 0] = math.nan
    nan = np.full(len(t), math.nan)
    eph, epv = d.get("eph", nan), d.get("epv", nan)
    s_acc = d.get("s_variance_m_s", nan)
    sats = d.get("satellites_used", np.full(len(t), -1))
    for i in range(len(t)):
        gate.fix(out, name, GnssFix(
            float(t[i]), int(d["lat"][i]) * 1e-7, int(d["lon"][i]) * 1e-7,
            float(alt_mm[i]) * 1e-3, vel[i], float(eph[i]), float(epv[i]), float(s_acc[i]),
            int(d["fix_type"][i]), int(sats[i])))
