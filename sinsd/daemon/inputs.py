"""The daemon's inputs: the ``[imu]``/``[gnss]``/``[record]`` tables turned into sources of
``drivers.SOURCES`` (an adapter: the drivers take keyword options, the config has tables).

:class:`Inputs` polls the IMU source (waiting up to the timeout) and the GNSS source (not
waiting) and reports every source's counters in one :class:`drivers.samples.Counters`, flat,
prefixed by its role and kind (``imu.can.rejected.crc``, ``gnss.mavlink.rejected.bad_data``),
with the slcan bus's malformed lines as ``imu.slcan.malformed``. When IMU and GNSS come over
the same MAVLink URL, one source serves both. A replay reads recorded logs only: GNSS comes
from a separate GNSS .tlog (``imu.replay.gnss_path``, merged into the replay source), from
the log itself (a .tlog, a PX4 ULog, an ArduPilot DataFlash log) or the config, never from a
live link. A ULog or DataFlash log is read whole by ``drivers.logformat.AutopilotLogSource``
(IMU, GNSS and the autopilot's attitude as priors, on the autopilot's boot time); what the
file decided (format, streams, time base, IMU rate, accuracy) is logged at INFO, one line
each, when the inputs open. IMU samples from a source
whose role is not ``imu`` are dropped and counted (:meth:`Inputs.poll`).

A GNSS source on its own link (``gnss.source = "mavlink"`` with the IMU from CAN, the
simulator or another MAVLink URL) stamps its fixes with its own clock; :meth:`Inputs.poll`
puts them on the IMU's time base through the host's receive times
(:class:`sinsd.daemon.timebase.TimeBaseMap`). Fixes that arrive before both clocks are known
are dropped and counted ``<role>.<kind>.time_unmapped``; the shift between the two clocks is
logged at INFO when first known and whenever a clock is re-anchored. A replay and a source
that carries IMU and GNSS together are on one time base already and are not mapped.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.samples import Counters, without_imu
from sinsd.config import Config, ConfigError
from sinsd.daemon.timebase import TimeBaseMap

log = logging.getLogger(__name__)
# Boot time (s) an autopilot-log replay at full speed hands out per poll: the runtime's
# silence clock is read between polls, so one poll's work must stay well below
# runtime.stale_timeout_s.
MAX_BATCH_S = 0.5
MAX_BATCH_RECORDS = 512  # frames or packets a CAN-log or .tlog replay hands out per poll


def _scale(cfg: Config):
    from drivers.adis16354 import AdisScale

    s = cfg.sensor
    return AdisScale(gyro_lsb_dps=s.gyro_lsb_dps, accel_lsb_mg=s.accel_lsb_mg,
                     temp_lsb_c=s.temp_lsb_degc, supply_lsb_v=s.supply_lsb_mv * 1e-3)


def _record_path(cfg: Config, suffix: str, role: str) -> str | None:
    if not cfg.record.path:
        return None
    d = Path(cfg.record.path)
    d.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    return str(d / f"sinsd-{stamp}-{role}{suffix}")


def _mavlink_decoder(link, cfg: Config, *, imu: bool):
    """The decoder of a ``[imu.mavlink]`` (``imu=True``) or ``[gnss.mavlink]`` link: the same
    for the live link and for a replay of its .tlog."""
    from drivers.mavlink import MavlinkDecoder, read_key_file

    kw: dict[str, Any] = {}
    if imu:
        if link.message != "auto":
            kw["imu_message"] = link.message
        if link.raw_imu_units == "lsb":
            kw["raw_imu_accel_lsb_mps2"] = cfg.sensor.accel_lsb_mg * 1e-3 * 9.80665
            kw["raw_imu_gyro_lsb_radps"] = math.radians(cfg.sensor.gyro_lsb_dps)
        if link.imu_id is not None:
            kw["imu_instance"] = link.imu_id
    if cfg.gnss.mavlink.message != "auto":  # the GNSS message, on whichever link carries it
        kw["gnss_message"] = cfg.gnss.mavlink.message
    key = read_key_file(link.signing_key_file) if link.signing_key_file else None
    return MavlinkDecoder(signing_key=key, allow_unsigned=link.allow_unsigned,
                          source_system=link.source_system,
                          source_component=link.source_component or None,
                          mounting=cfg.sensor.mounting.rotation(), **kw)


def _mavlink(link, cfg: Config, role: str):
    from drivers import get_source

    return get_source("mavlink")(url=link.url,
                                 decoder=_mavlink_decoder(link, cfg, imu=role == "imu"),
                                 record_path=_record_path(cfg, ".tlog", role))


def make_sources(cfg: Config, *, bus_counters: Counters | None = None
                 ) -> list[tuple[str, Any]]:
    """(role, source) pairs for a configuration; the first is the IMU source.
    ``bus_counters`` receives the counts of the CAN bus itself (the slcan bus's malformed
    lines)."""
    from drivers import get_source

    imu, gnss = cfg.imu, cfg.gnss
    mount = cfg.sensor.mounting.rotation()
    if imu.source == "can":
        from drivers.slcan_bus import make_bus

        c = imu.can
        src = get_source("can")(interface=c.interface, channel=c.channel, bitrate=c.bitrate,
                                bus_options=dict(c.options), scale=_scale(cfg), mounting=mount,
                                record_path=_record_path(cfg, ".blf", "imu"),
                                bus_factory=functools.partial(make_bus, counters=bus_counters))
    elif imu.source == "mavlink":
        src = _mavlink(imu.mavlink, cfg, "imu")
    elif imu.source == "replay" and _autopilot_log(imu.replay.path):
        from drivers.logformat import AutopilotLogSource

        r = imu.replay
        if r.gnss_path:
            raise ConfigError([("imu.replay.gnss_path", "a PX4 ULog or ArduPilot DataFlash log "
                                "carries its own GNSS; give no separate GNSS log")])
        src = AutopilotLogSource(path=r.path, imu_instance=r.imu_instance,
                                 attitude=gnss.source == "log",
                                 speed=None if r.speed == "max" else r.speed,
                                 batch_s=MAX_BATCH_S)
    elif imu.source == "replay":
        from drivers.bridge import BridgeDecoder
        from drivers.replay import log_kind

        r = imu.replay
        decoder = (BridgeDecoder(scale=_scale(cfg), mounting=mount) if log_kind(r.path) == "can"
                   else _mavlink_decoder(imu.mavlink, cfg, imu=True))
        src = get_source("replay")(
            path=r.path, speed=None if r.speed == "max" else r.speed, decoder=decoder,
            gnss_path=r.gnss_path or None,
            gnss_decoder=_mavlink_decoder(gnss.mavlink, cfg, imu=False) if r.gnss_path else None,
            batch=MAX_BATCH_RECORDS)
        log.info("replay %s: format = %s", r.path, {"can": "python-can log of the bridge",
                                                      "tlog": "MAVLink .tlog"}[src.format])
        log.info("replay %s: time base = %s", r.path,
                 "the bridge's IMU_SYNC sensor time" if src.format == "can"
                 else "the messages' time_usec/time_boot_ms (autopilot boot time)")
    else:  # sim
        from sinsd.runtime.settings import sensor_errors

        s, g = imu.sim, gnss.config
        if cfg.record.path and gnss.source == "sim":
            log.warning("record.path: the simulated bridge's frames are recorded, its GNSS "
                        "fixes are not (a replay initialises from [gnss.config])")
        from sinsd.sim.bridge import SimSource

        src = SimSource(scenario=s.scenario, seed=s.seed,
                                speed=1.0 if s.realtime else None, sensor=sensor_errors(cfg),
                                scale=_scale(cfg), lat0_deg=g.lat_deg, lon0_deg=g.lon_deg,
                                h0_m=g.alt_m, gnss=gnss.source == "sim",
                                gnss_settings=_gnss_sim_settings(cfg), via=s.via,
                                channel=imu.can.channel,
                                record_path=_record_path(cfg, ".blf", "imu"))
    out = [("imu", src)]
    if gnss.source == "sim" and imu.source != "sim":
        raise ConfigError([("gnss.source", "\"sim\" needs imu.source = \"sim\"")])
    if gnss.source == "log" and imu.source != "replay":
        raise ConfigError([("gnss.source", "\"log\" needs imu.source = \"replay\"")])
    if gnss.source == "mavlink" and imu.source != "replay" and not (
            imu.source == "mavlink" and imu.mavlink.url == gnss.mavlink.url):
        out.append(("gnss", _mavlink(gnss.mavlink, cfg, "gnss")))
    return out


def _autopilot_log(path: str) -> bool:
    """``path`` is a PX4 ULog or an ArduPilot DataFlash log (by its magic bytes or name; an
    unreadable file is left to the source to report)."""
    from drivers.logformat import AUTOPILOT_FORMATS, log_format

    try:
        return log_format(path) in AUTOPILOT_FORMATS
    except (OSError, ValueError):
        return Path(path).name.lower().endswith((".ulg", ".bin"))


def describe_log_source(src: Any) -> None:
    """Log at INFO, one line per choice, what an opened autopilot-log source took from its
    file: format, IMU, GNSS, attitude, time base, GNSS accuracy, IMU rate, boot-time span."""
    info = getattr(src, "info", None)
    if not info:
        return
    p = src.path
    for key, what in (("format", "format"), ("imu", "IMU"), ("gnss", "GNSS"),
                      ("attitude", "attitude priors"), ("time", "time base"),
                      ("gnss_accuracy", "GNSS accuracy")):
        if key in info:
            log.info("replay %s: %s = %s", p, what, info[key])
    log.info("replay %s: IMU sample rate = %.1f Hz (median interval)", p, src.sample_rate_hz)
    log.info("replay %s: boot time %.3f .. %.3f s", p, src.first_t_s, src.last_t_s)


@dataclass
class Inputs:
    """The opened sources of one configuration. ``groups``: further counters by prefix
    (the CAN bus's, ``imu.slcan.``)."""

    sources: list[tuple[str, Any]]
    clock: Callable[[], float] = time.monotonic
    groups: list[tuple[str, Counters]] = field(default_factory=list)
    _counters: dict[str, int] = field(default_factory=dict)
    # one per source after the first: its times mapped onto the IMU's (module docstring)
    time_maps: dict[int, TimeBaseMap] = field(default_factory=dict)
    _anchors: dict[int, tuple[int, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for i in range(1, len(self.sources)):
            self.time_maps.setdefault(i, TimeBaseMap())

    @classmethod
    def open(cls, cfg: Config) -> Inputs:
        groups: list[tuple[str, Counters]] = []
        bus_counters = None
        if cfg.imu.source == "can" and cfg.imu.can.interface == "sinsd_slcan":
            bus_counters = Counters(("malformed",))
            groups.append(("imu.slcan.", bus_counters))
        srcs = make_sources(cfg, bus_counters=bus_counters)
        opened = []
        try:
            for role, s in srcs:
                s.open()
                opened.append((role, s))
                describe_log_source(s)
        except BaseException:
            for _, s in opened:
                s.close()
            raise
        return cls(opened, groups=groups)

    def poll(self, timeout_s: float) -> list:
        """What every source has, the IMU source first (it alone may wait ``timeout_s``).
        IMU samples from a source of another role (an autopilot's SCALED_IMU on the GNSS
        link) would interleave a second time base with the IMU's: they are dropped and
        counted as ``<role>.<kind>.imu_ignored``."""
        items: list = []
        for i, (role, s) in enumerate(self.sources):
            got = s.poll(timeout_s if i == 0 else 0.0)
            now = self.clock()
            if i == 0:
                for m in self.time_maps.values():
                    m.observe_imu(got, now)
            if role != "imu":
                got, dropped = without_imu(got)
                if dropped:
                    key = f"{role}.{getattr(s, 'kind', 'source')}.imu_ignored"
                    self._counters[key] = self._counters.get(key, 0) + dropped
            tm = self.time_maps.get(i)
            if tm is not None and got:
                got = tm.to_imu_time(got, now)
                self._counters[f"{role}.{getattr(s, 'kind', 'source')}.time_unmapped"] = \
                    tm.unmapped
                anchors = (tm.imu.resets, tm.link.resets)
                if tm.shift_s is not None and self._anchors.get(i) != anchors:
                    self._anchors[i] = anchors
                    log.info("%s link times onto the IMU's: %+.6f s (host receive times)",
                             role, tm.shift_s)
            items += got
        return items

    @property
    def sample_rate_hz(self) -> float | None:
        """The IMU's sample rate (Hz) when the IMU source knows it from its file (a ULog or
        DataFlash replay), else None."""
        r = getattr(self.sources[0][1], "sample_rate_hz", None)
        return None if r is None or not math.isfinite(r) else float(r)

    @property
    def eof(self) -> bool:
        """The IMU source is exhausted (replay, or a simulation of fixed duration)."""
        return bool(getattr(self.sources[0][1], "eof", False))

    def counters(self) -> Counters:
        """Every source's counters (and their rejections), prefixed ``<role>.<kind>.``."""
        out = Counters(())
        for role, s in self.sources:
            out.merge(s.counters, prefix=f"{role}.{getattr(s, 'kind', 'source')}.")
        for prefix, c in self.groups:
            out.merge(c, prefix=prefix)
        out.merge(self._counters)
        return out

    def close(self) -> None:
        """Close every source (their recorders are flushed by their ``close``)."""
        for _, s in self.sources:
            try:
                s.close()
            except Exception:
                log.exception("closing a source failed")


def _gnss_sim_settings(cfg: Config):
    """``[gnss.sim]`` as the simulated receiver's settings (its delay is ``gnss.delay_s``)."""
    from sinsd.sim.gnss import GnssSimSettings

    g = cfg.gnss
    s = g.sim
    return GnssSimSettings(rate_hz=s.rate_hz, h_sigma_m=s.h_sigma_m, v_sigma_m=s.v_sigma_m,
                           vel_sigma_mps=s.vel_sigma_mps, delay_s=g.delay_s,
                           lever_arm_m=tuple(float(v) for v in g.lever_arm_m),
                           outages=[tuple(o) for o in s.outages],
                           glitches=[(a, b, (n, e, d)) for a, b, n, e, d in s.glitches])
