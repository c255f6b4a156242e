"""ArduPilot DataFlash binary logs (``.bin``) through pymavlink's ``DFReader``: IMU samples and
GNSS fixes in boot-time order.

Time: ``TimeUS`` µs since boot × 1e-6 s (ArduPilot ≥ 3.4), else ``TimeMS`` ms since boot × 1e-3
(older logs). Old ``GPS`` records carry GPS time of week in ``TimeMS`` and boot time in ``T``
(ms): ``T`` is used.

IMU: ``IMU``, ``IMU2``, ``IMU3`` (instances 0, 1, 2; newer logs: one ``IMU`` with instance field
``I``). Body axes FRD: ``AccX/Y/Z`` specific force m/s², ``GyrX/Y/Z`` rad/s, ``T`` °C when
logged; ``GH``/``AH`` = 0 (gyro/accelerometer unhealthy) flags the sample ``alarm``.

GNSS: ``GPS``/``GPS2`` (or ``I``): ``Lat``/``Lng`` deg, ``Alt`` m above MSL, ``Status``
(MAVLink ``GPS_FIX_TYPE`` values), ``NSats``; velocity NED = (``Spd`` cos ``GCrs``, ``Spd``
sin ``GCrs``, ``VZ``) m/s with ``GCrs`` in degrees and ``VZ`` positive down. 1-σ accuracies
``HAcc``/``VAcc`` m and ``SAcc`` m/s from the ``GPA`` record of the same instance and time when
the log has one; a log without ``GPA`` records (ArduPilot before 3.4) gets the horizontal
accuracy from the dilution of precision, ``h_acc = HDop × UERE_M`` (``UERE_M`` = 2 m, an
assumed 1-σ user range error of a single-frequency receiver; the choice is logged), and NaN
for the vertical and speed accuracies.

Attitude (when asked for): ``ATT`` ``Roll``/``Pitch``/``Yaw`` deg (body FRD → NED, ZYX; the
solution the vehicle flew on) as ``AttitudePrior``s with a 1-σ of
``drivers.logformat.ATTITUDE_PRIOR_SD_RAD``.

Every record counts once (``drivers.logformat.Gate``): the selected IMU and GNSS instances'
records are accepted or rejected, every other record (``FMT``, ``PARM``, other instances, …)
is ``ignored``; bytes between records count one ``rejected.bad_record`` per skipped run, and
their number goes to ``bad_bytes``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from drivers.logformat import Gate, in_time_order, pick_instance, quaternion_from_euler
from drivers.samples import Counters, GnssFix, Item

UERE_M = 2.0  # assumed 1-σ user range error (m) turning HDop into h_acc when GPA is absent
_log = logging.getLogger(__name__)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """``sys.stdout`` and ``sys.stderr`` discarded (what ``DFReader``'s Python code prints)."""
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        yield


def open_dataflash(path: str | Path):
    """pymavlink's ``DFReader_binary`` on the file; a file it cannot index raises ValueError."""
    import drivers.mavlink  # noqa: F401  (first: it fixes pymavlink to MAVLink 2 for the process)

    # isort: split
    from pymavlink.DFReader import DFReader_binary

    Path(path).stat()  # a missing file is an OSError, not a format error
    try:
        with _quiet():  # its indexing prints a line per bad byte
            return DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:  # DFReader raises whatever its parsing hits
        raise ValueError(f"{path}: not a readable DataFlash log ({exc})") from None


def records(path: str | Path, counters: Counters):
    """The log's records in file order. Skipped bytes between records count as one
    ``received`` + ``rejected.bad_record`` per run and add to ``bad_bytes``. What ``DFReader``
    prints about them on ``sys.stdout``/``sys.stderr`` is discarded (the counters say it, and
    the daemon's stdout carries its status lines); its compiled indexer's lines on file
    descriptor 2 are not."""
    f = open_dataflash(path)
    try:
        while True:
            start = f.offset
            with _quiet():
                m = f.recv_msg()
            end = f.offset if m is not None else f.data_len
            skipped = end - start - (m.fmt.len if m is not None else 0)
            if skipped > 0:
                counters.inc("received")
                counters.reject("bad_record")
                counters.inc("bad_bytes", skipped)
            if m is None:
                return
            yield m
    finally:
        f.data_map.close()
        f.filehandle.close()


def instance(m, base: str) -> int | None:
    """The instance of a record of type ``base`` (``base``/``base2``/… or field ``I``), or None
    when the record is of another type."""
    name = m.get_type()
    if name == base:
        return int(getattr(m, "I", 0))
    if name.startswith(base) and name[len(base):].isdigit():
        return int(name[len(base):]) - 1
    return None


def boot_time_s(m) -> float:
    """The record's time in s since boot (``TimeUS``, else ``T`` for GPS, else ``TimeMS``)."""
    cols = m.fmt.colhash
    if "TimeUS" in cols:
        return m.TimeUS * 1e-6
    if "T" in cols and m.get_type().startswith("GPS"):
        return m.T * 1e-3
    return m.TimeMS * 1e-3


def read_dataflash(path: str | Path, *, counters: Counters, imu_instance: int | None = None,
                   gnss_instance: int | None = None, attitude: bool = False,
                   info: dict[str, str] | None = None) -> list[Item]:
    """``ImuSample``s and ``GnssFix``es of a DataFlash log, in boot-time order, counted into
    ``counters``. ``imu_instance``/``gnss_instance`` choose an instance (default the lowest);
    ``attitude`` adds ``ATT`` as ``AttitudePrior``s. ``info`` receives the choices as text
    (``imu``, ``gnss``, ``attitude``, ``time``, ``gnss_accuracy``)."""
    imu: dict[int, list] = {}
    gps: dict[int, list] = {}
    gpa: dict[tuple[int, float], tuple[float, float, float]] = {}
    att: list = []
    other = 0
    for m in records(path, counters):
        if (i := instance(m, "IMU")) is not None:
            imu.setdefault(i, []).append(m)
        elif (i := instance(m, "GPS")) is not None:
            gps.setdefault(i, []).append(m)
        elif attitude and m.get_type() == "ATT":
            att.append(m)
        else:
            if (i := instance(m, "GPA")) is not None:
                gpa[(i, boot_time_s(m))] = (m.HAcc, m.VAcc, m.SAcc)
            other += 1
    gate = Gate(counters)
    gate.ignore(other)
    out: list[Item] = []
    ii = pick_instance("IMU", path, list(imu), imu_instance)
    gi = (pick_instance("GPS", path, list(gps), gnss_instance)
          if gps or gnss_instance is not None else None)
    ms = {"TimeUS": "TimeUS µs", "TimeMS": "TimeMS ms"}
    t_imu = next(v for k, v in ms.items() if k in imu[ii][0].fmt.colhash)
    _log.info("%s: DataFlash, IMU instance %d, GPS instance %s, time = %s since boot", path, ii,
              gi, t_imu)
    for i, rows in imu.items():
        if i == ii:
            for m in rows:
                _imu(gate, out, m)
        else:
            gate.ignore(len(rows))
    hdop = not gpa
    if gi is not None and hdop:
        _log.info("%s: no GPA records: h_acc = HDop × %g m, vertical and speed accuracy "
                  "unknown", path, UERE_M)
    for i, rows in gps.items():
        if i == gi:
            for m in rows:
                _gnss(gate, out, m, gpa.get((i, boot_time_s(m))), hdop=hdop)
        else:
            gate.ignore(len(rows))
    if att:
        e = np.radians([[m.Roll, m.Pitch, m.Yaw] for m in att])
        for m, q in zip(att, quaternion_from_euler(e[:, 0], e[:, 1], e[:, 2]), strict=True):
            gate.attitude(out, "ATT", boot_time_s(m), q)
    if info is not None:
        info.update(imu=f"{imu[ii][0].get_type()} instance {ii}",
                    gnss="none" if gi is None else f"{gps[gi][0].get_type()} instance {gi}",
                    attitude="ATT" if att else "none", time=f"{t_imu} since boot"
                    + (" (GPS: T ms)" if gi is not None and "T" in gps[gi][0].fmt.colhash
                       and "TimeUS" not in gps[gi][0].fmt.colhash else ""),
                    gnss_accuracy=(f"HDop × {UERE_M:g} m (no GPA records)" if hdop
                                   else "GPA HAcc/VAcc/SAcc"))
    return in_time_order(out)


def _imu(gate: Gate, out: list[Item], m) -> None:
    cols = m.fmt.colhash
    alarm = ("GH" in cols and m.GH == 0) or ("AH" in cols and m.AH == 0)
    gate.imu(out, m.get_type(), boot_time_s(m),
             np.array([m.AccX, m.AccY, m.AccZ], dtype=float),
             np.array([m.GyrX, m.GyrY, m.GyrZ], dtype=float),
             temperature_c=float(m.T) if "T" in cols else math.nan,
             flags=frozenset({"alarm"}) if alarm else frozenset())


def _gnss(gate: Gate, out: list[Item], m, acc: tuple[float, float, float] | None, *,
          hdop: bool = False) -> None:
    c = math.radians(m.GCrs)
    vel = np.array([m.Spd * math.cos(c), m.Spd * math.sin(c), m.VZ], dtype=float)
    h, v, s = acc if acc is not None else (math.nan, math.nan, math.nan)
    if hdop and "HDop" in m.fmt.colhash:
        h = float(m.HDop) * UERE_M
    gate.fix(out, m.get_type(), GnssFix(
        boot_time_s(m), float(m.Lat), float(m.Lng), float(m.Alt), vel, float(h), float(v),
        float(s), int(m.Status), int(m.NSats)))
