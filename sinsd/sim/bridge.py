"""The simulated bridge (and autopilot): a study scenario's truth through the ADIS16354 error
model (``sinsd.sim``), quantised at the LSB and saturating at full scale.

``SimBridge`` produces bridge frames at the sensor's rate, in sensor-time order, with IMU_SYNC,
IMU_TEMP and IMU_STATUS at 10 Hz, optionally with injected faults. ``SimMavlink`` produces
SCALED_IMU or HIGHRES_IMU plus GPS_RAW_INT/GPS_INPUT and ATTITUDE_QUATERNION messages.
``SimSource`` is a source (see ``drivers.SOURCES``) that runs a ``SimBridge`` through a
``virtual`` python-can bus (or, ``via="direct"``, straight) into the real bridge decoder,
paced by an injected clock, with no thread of its own.

Determinism: everything is drawn from ``numpy.random.SeedSequence(seed)`` children (sensor
errors and noise; faults; GNSS noise) in fixed-size chunks, so the same seed gives the same
frames however the caller slices time, and injecting faults never changes the values of the
frames that survive them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from drivers.adis16354 import AdisScale, sample_rate_sps
from drivers.bridge import (
    ID_ACCEL,
    ID_GYRO,
    ID_STATUS,
    ID_SYNC,
    ID_TEMP,
    BridgeDecoder,
    encode_status,
    encode_sync,
    encode_words,
    word12,
    word14,
)
from drivers.samples import Counters, GnssFix, Item
from sinsd.earth import DEFAULT_ORIGIN

_LAT0, _LON0, _H0 = DEFAULT_ORIGIN

CHUNK_SAMPLES = 256  # fixed generation chunk: results do not depend on how time is sliced
FRAME_DTYPE = tuple[float, int, bytes]  # (sim time s, CAN id, data)


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """Faults injected into the bridge stream. Probabilities are per IMU half-frame except
    ``unknown_id`` (a stray frame per sample) and ``drop_sample`` (both halves).
    ``dropouts`` are sim-time windows [t0, t1) s in which nothing at all is sent."""

    crc: float = 0.0
    dlc: float = 0.0
    stale: float = 0.0
    alarm: float = 0.0
    drop_half: float = 0.0
    drop_sample: float = 0.0
    unknown_id: float = 0.0
    dropouts: tuple[tuple[float, float], ...] = ()

    @classmethod
    def parse(cls, text: str) -> FaultPlan:
        """``"crc=0.01,dlc=0.001,dropout=20:25"`` (dropout may repeat)."""
        kw: dict = {}
        drops = []
        for part in filter(None, (p.strip() for p in text.split(","))):
            key, _, val = part.partition("=")
            if key == "dropout":
                a, _, b = val.partition(":")
                drops.append((float(a), float(b)))
            elif key in cls.__dataclass_fields__ and key != "dropouts":
                kw[key] = float(val)
            else:
                names = [*(f for f in cls.__dataclass_fields__ if f != "dropouts"), "dropout"]
                raise ValueError(f"unknown fault {key!r}; expected one of: {', '.join(names)}")
        return cls(**kw, dropouts=tuple(drops))


class SimBridge:
    """Bridge frames from a truth trajectory (sim time 0 = first sample).

    The bridge's counter starts at ``ctr0`` and its µs clock at ``time0_us`` (set them near a
    wrap to exercise unwrapping). A decoder that sees the first IMU_SYNC (sent with sample 0)
    reports ``t = (time0_us mod 2^24)·1e-6 + k / rate`` for sample k; ``sim_time`` inverts it.
    """

    def __init__(self, *, scenario: str = "circle", seed: int = 0, sensor=None,
                 scale: AdisScale | None = None, smpl_prd: int = 0x01,
                 lat0_deg: float = _LAT0, h0_m: float = _H0, ctr0: int = 0,
                 time0_us: int = 0, temperature_c: float = 30.0, supply_v: float = 5.0,
                 bridge_flags: int = 0, diag_stat: int = 0, noise: bool = True,
                 faults: FaultPlan | None = None, keep_readings: bool = False) -> None:
        from sinsd.sensors import TABLE1
        from sinsd.sim.imu import draw_errors

        self.scenario = scenario
        self.sensor = sensor or TABLE1
        self.scale = scale or AdisScale()
        self.smpl_prd = smpl_prd
        self.rate_sps = sample_rate_sps(smpl_prd)
        self.lat0_rad, self.h0_m = math.radians(lat0_deg), h0_m
        self.ctr0, self.time0_us = ctr0, time0_us
        self.temperature_c, self.supply_v = temperature_c, supply_v
        self.bridge_flags, self.diag_stat = bridge_flags, diag_stat
        self.noise = noise
        self.faults = faults or FaultPlan()
        ss_sensor, ss_fault = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(ss_sensor)
        self._frng = np.random.default_rng(ss_fault)
        self.errors0 = draw_errors(self.sensor, self._rng)
        self._e_last = self.errors0
        self._k = 0  # next sample to generate
        self._queue: list[FRAME_DTYPE] = []
        self.keep_readings = keep_readings
        self.readings: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (t, acc, gyro)
        self._sync_every = 10.0  # Hz

    @property
    def decoded_time_offset_s(self) -> float:
        return (self.time0_us % (1 << 24)) * 1e-6

    def sim_time(self, decoded_t_s: float | np.ndarray) -> float | np.ndarray:
        """Decoded sensor time -> sim (truth) time."""
        return decoded_t_s - self.decoded_time_offset_s

    def truth(self, t_s):
        from sinsd.sim.truth import trajectory

        return trajectory(self.scenario, t_s, lat0_rad=self.lat0_rad, h0_m=self.h0_m)

    def _generate_chunk(self) -> None:
        from sinsd.sim.imu import simulate_readings

        k0 = self._k
        ks = np.arange(k0, k0 + CHUNK_SAMPLES)
        t = ks / self.rate_sps
        # one extra leading row continues the Gauss–Markov path from the previous chunk
        tt = np.concatenate([[t[0] - 1.0 / self.rate_sps], t]) if k0 else t
        tr = self.truth(tt)
        noise = {} if self.noise else {"accel_noise_sd": 0.0, "gyro_noise_sd": 0.0}
        r = simulate_readings(tr, self._e_last, self.sensor, self._rng, **noise)
        acc, gyr = (r.accel[1:], r.gyro[1:]) if k0 else (r.accel, r.gyro)
        self._e_last = r.errors[-1]
        if self.keep_readings:
            self.readings.append((t, acc, gyr))
        sc = self.scale
        graw = np.clip(np.rint(gyr / sc.gyro_lsb_radps), -sc.gyro_limit_lsb, sc.gyro_limit_lsb)
        araw = np.clip(np.rint(acc / sc.accel_lsb_mps2), -sc.accel_limit_lsb, sc.accel_limit_lsb)
        graw, araw = graw.astype(int).tolist(), araw.astype(int).tolist()
        f = self.faults
        fr = self._frng.random((CHUNK_SAMPLES, 8))
        q = self._queue
        per_sync = self.rate_sps / self._sync_every
        temp_word = word12(round((self.temperature_c - sc.temp_offset_c) / sc.temp_lsb_c))
        supply_word = word12(round(self.supply_v / sc.supply_lsb_v), signed=False)
        for j in range(CHUNK_SAMPLES):
            k = k0 + j
            tk = float(t[j])
            if any(a <= tk < b for a, b in f.dropouts):
                continue
            ctr = (self.ctr0 + k) & 0xFFFFFFFF
            u = fr[j]
            # 10 Hz housekeeping; SYNC goes before its sample's halves (latched at that edge)
            tick = k == 0 or math.floor(k / per_sync) != math.floor((k - 1) / per_sync)
            if tick:
                q.append((tk, ID_SYNC, encode_sync(ctr, self.time0_us + round(tk * 1e6))))
            if u[0] >= f.drop_sample:
                for slot, (cid, raw) in enumerate(((ID_GYRO, graw[j]), (ID_ACCEL, araw[j]))):
                    if u[1 + slot] < f.drop_half:
                        continue
                    nd = not (u[3 + slot] < f.stale)
                    ea = u[5] < f.alarm
                    data = encode_words(cid, [word14(v, nd=nd, ea=ea) for v in raw], ctr)
                    v = u[6 + slot] if slot < 2 else 1.0
                    if v < f.crc:
                        data = data[:7] + bytes([data[7] ^ 0x5A])
                    elif v < f.crc + f.dlc:
                        data = data[:6]
                    q.append((tk, cid, data))
            if u[7] < f.unknown_id:
                q.append((tk, 0x123, bytes(8)))
            if tick:
                q.append((tk, ID_TEMP, encode_words(ID_TEMP, [temp_word] * 3, ctr)))
                q.append((tk, ID_STATUS, encode_status(self.diag_stat, supply_word,
                                                       self.bridge_flags, self.smpl_prd, ctr)))
        self._k = k0 + CHUNK_SAMPLES

    def frames_until(self, t_end_s: float) -> list[FRAME_DTYPE]:
        """All frames with sim time < t_end_s not yet returned."""
        while self._k / self.rate_sps < t_end_s + 1.0 / self.rate_sps:
            self._generate_chunk()
        q = self._queue
        n = 0
        while n < len(q) and q[n][0] < t_end_s:
            n += 1
        out, self._queue = q[:n], q[n:]
        return out

    def messages_until(self, t_end_s: float) -> list:
        """As ``frames_until``, as python-can ``Message``s (timestamp = sim time)."""
        import can

        return [can.Message(timestamp=t, arbitration_id=cid, data=d, is_extended_id=False,
                            dlc=len(d)) for t, cid, d in self.frames_until(t_end_s)]


def sim_gnss_fix(truth_at: Callable, t_s: float, *, lat0_deg: float, lon0_deg: float,
                 h0_m: float, rng: np.random.Generator | None, h_sigma_m: float = 1.5,
                 v_sigma_m: float = 2.5, vel_sigma_mps: float = 0.05,
                 t_offset_s: float = 0.0) -> GnssFix:
    """A GNSS fix of the truth at sim time ``t_s`` with Gaussian errors of the stated σ."""
    from sinsd.earth import ned_to_geodetic

    tr = truth_at(np.array([t_s]))
    r = tr.r_ned[0].copy()
    v = tr.v_ned[0].copy()
    if rng is not None:
        r += rng.standard_normal(3) * [h_sigma_m, h_sigma_m, v_sigma_m]
        v += rng.standard_normal(3) * vel_sigma_mps
    lat, lon, h = ned_to_geodetic(r, math.radians(lat0_deg), math.radians(lon0_deg), h0_m)
    return GnssFix(t_s + t_offset_s, math.degrees(float(np.squeeze(lat))),
                   math.degrees(float(np.squeeze(lon))), float(np.squeeze(h)), v,
                   h_sigma_m, v_sigma_m, vel_sigma_mps, 3)


class SimMavlink:
    """Autopilot-like MAVLink messages of the same simulated truth: an IMU message at
    ``imu_rate_hz`` (SCALED_IMU in mg/mrad/s, or HIGHRES_IMU in SI floats), GNSS at
    ``gnss_rate_hz`` (GPS_RAW_INT and/or GPS_INPUT), ATTITUDE_QUATERNION at ``att_rate_hz``.
    Times since "boot" = sim time + ``boot_offset_s``."""

    def __init__(self, *, scenario: str = "circle", seed: int = 0, sensor=None,
                 imu_message: str = "SCALED_IMU", imu_rate_hz: float = 100.0,
                 gnss_rate_hz: float = 5.0,
                 gnss_messages: tuple[str, ...] = ("GPS_RAW_INT", "GPS_INPUT"),
                 att_rate_hz: float = 10.0, lat0_deg: float = _LAT0, lon0_deg: float = _LON0,
                 h0_m: float = _H0, boot_offset_s: float = 10.0) -> None:
        from sinsd.sensors import TABLE1
        from sinsd.sim.imu import draw_errors

        if imu_message not in ("SCALED_IMU", "HIGHRES_IMU"):
            raise ValueError("imu_message must be SCALED_IMU or HIGHRES_IMU")
        self.scenario, self.sensor = scenario, sensor or TABLE1
        self.imu_message, self.imu_rate_hz = imu_message, imu_rate_hz
        self.gnss_rate_hz, self.gnss_messages, self.att_rate_hz = (gnss_rate_hz, gnss_messages,
                                                                  att_rate_hz)
        self.lat0_deg, self.lon0_deg, self.h0_m = lat0_deg, lon0_deg, h0_m
        self.boot_offset_s = boot_offset_s
        ss = np.random.SeedSequence(seed).spawn(3)
        self._rng = np.random.default_rng(ss[0])
        self._grng = np.random.default_rng(ss[2])
        self.errors0 = draw_errors(self.sensor, self._rng)
        self._e_last = self.errors0
        self._t_next = {"imu": 0.0, "gnss": 0.0, "att": 0.0}
        self._n = {"imu": 0, "gnss": 0, "att": 0}

    def truth(self, t_s):
        from sinsd.sim.truth import trajectory

        return trajectory(self.scenario, t_s, lat0_rad=math.radians(self.lat0_deg),
                          h0_m=self.h0_m)

    def messages_until(self, t_end_s: float) -> list[tuple[float, object]]:
        """(sim time, pymavlink message) for everything due before ``t_end_s``, time-ordered."""
        from drivers.mavlink import mavlink
        from sinsd.sim.imu import simulate_readings

        out: list[tuple[float, object]] = []
        n0 = self._n["imu"]
        n1 = math.ceil(t_end_s * self.imu_rate_hz - 1e-9)
        if n1 > n0:
            t = np.arange(n0, n1) / self.imu_rate_hz
            tt = np.concatenate([[t[0] - 1.0 / self.imu_rate_hz], t]) if n0 else t
            r = simulate_readings(self.truth(tt), self._e_last, self.sensor, self._rng)
            acc, gyr = (r.accel[1:], r.gyro[1:]) if n0 else (r.accel, r.gyro)
            self._e_last = r.errors[-1]
            for j, tj in enumerate(t):
                boot = tj + self.boot_offset_s
                if self.imu_message == "SCALED_IMU":
                    a = np.clip(np.rint(acc[j] / 9.80665e-3), -32768, 32767).astype(int)
                    g = np.clip(np.rint(gyr[j] * 1e3), -32768, 32767).astype(int)
                    m = mavlink.MAVLink_scaled_imu_message(
                        round(boot * 1e3), *a.tolist(), *g.tolist(), 0, 0, 0, 3000)
                else:
                    m = mavlink.MAVLink_highres_imu_message(
                        round(boot * 1e6), *acc[j].tolist(), *gyr[j].tolist(), 0, 0, 0,
                        0.0, 0.0, 0.0, 30.0, 0x103F, 0)
                out.append((float(tj), m))
            self._n["imu"] = n1
        for key, rate in (("gnss", self.gnss_rate_hz), ("att", self.att_rate_hz)):
            if rate <= 0:
                continue
            while self._n[key] / rate < t_end_s:
                tj = self._n[key] / rate
                self._n[key] += 1
                boot = tj + self.boot_offset_s
                if key == "att":
                    q = self.truth(np.array([tj])).q[0]
                    out.append((tj, mavlink.MAVLink_attitude_quaternion_message(
                        round(boot * 1e3), *q.tolist(), 0.0, 0.0, 0.0, [1, 0, 0, 0])))
                    continue
                fix = sim_gnss_fix(self.truth, tj, lat0_deg=self.lat0_deg,
                                   lon0_deg=self.lon0_deg, h0_m=self.h0_m, rng=self._grng)
                tu = round(boot * 1e6)
                v = fix.velocity_ned_mps
                if "GPS_RAW_INT" in self.gnss_messages:
                    vel = round(math.hypot(v[0], v[1]) * 100)
                    cog = round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)
                    out.append((tj, mavlink.MAVLink_gps_raw_int_message(
                        tu, 3, round(fix.lat_deg * 1e7), round(fix.lon_deg * 1e7),
                        round((fix.alt_m) * 1e3), 120, 180, vel, cog, 12,
                        round(fix.alt_m * 1e3), int(fix.h_acc_m * 1e3),
                        int(fix.v_acc_m * 1e3), int(fix.vel_acc_mps * 1e3), 0, 0)))
                if "GPS_INPUT" in self.gnss_messages:
                    out.append((tj, mavlink.MAVLink_gps_input_message(
                        tu, 0, 0, 0, 0, 3, round(fix.lat_deg * 1e7),
                        round(fix.lon_deg * 1e7), float(fix.alt_m), 1.2, 1.8,
                        float(v[0]), float(v[1]), float(v[2]), fix.vel_acc_mps, fix.h_acc_m,
                        fix.v_acc_m, 12, 0)))
        out.sort(key=lambda x: x[0])
        return out


class SimSource:
    """A source (``SOURCES["sim"]``): a ``SimBridge``'s frames into the bridge decoder.

    ``via="can"`` sends them through a private ``virtual`` python-can bus (``channel``) into a
    ``CanBridgeSource``, so the daemon's in-process simulation runs the real bus and decoder
    code; ``via="direct"`` hands them to a ``BridgeDecoder`` without a bus (the same samples,
    without the bus's copying). Paced at ``speed`` × real time by the injected ``clock``
    (None = as fast as possible, one chunk per poll). With ``gnss=True`` it also yields the
    ``GnssFix`` es of a simulated receiver of the truth (:class:`sinsd.sim.gnss.GnssSim`,
    ``gnss_settings``: rate, noise, delay, outages, glitches) on the decoder's time base, each
    in the poll that reaches its arrival time.
    ``duration_s`` ends the stream (``eof``). ``record_path`` logs every frame the decoder
    receives (python-can's Logger, by suffix), replayable with ``sinsd replay``; the
    simulated GNSS fixes are not CAN frames and are not in it."""

    kind = "sim"

    def __init__(self, *, scenario: str = "circle", seed: int = 0, speed: float | None = 1.0,
                 duration_s: float | None = None, sensor=None, scale: AdisScale | None = None,
                 faults: FaultPlan | None = None, lat0_deg: float = _LAT0,
                 lon0_deg: float = _LON0, h0_m: float = _H0, gnss: bool = True,
                 gnss_settings=None, via: Literal["can", "direct"] = "can",
                 channel: str | None = None, record_path: str | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if via not in ("can", "direct"):
            raise ValueError(f"via must be \"can\" or \"direct\", not {via!r}")
        self.bridge = SimBridge(scenario=scenario, seed=seed, sensor=sensor, scale=scale,
                                lat0_deg=lat0_deg, h0_m=h0_m, faults=faults)
        self.speed, self.duration_s = speed, duration_s
        self.lat0_deg, self.lon0_deg, self.h0_m = lat0_deg, lon0_deg, h0_m
        from sinsd.sim.gnss import GnssSim, GnssSimSettings

        self.gnss = gnss
        self._gnss_sim = GnssSim(self.bridge.truth, (lat0_deg, lon0_deg, h0_m),
                                 np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2]),
                                 gnss_settings or GnssSimSettings())
        self.via = via
        self._channel = channel or f"sinsd-sim-{id(self):x}"
        self._scale = scale
        self.record_path = record_path
        self._clock, self._sleep = clock, sleep
        self._t0: float | None = None
        self._sim_t = 0.0
        self._tx = None  # via "can": the bridge's end of the virtual bus
        self._rx = None  # via "can": the CanBridgeSource reading it
        self._logger = None  # via "direct": the recorder
        self.decoder: BridgeDecoder | None = None
        self._open = False
        self.eof = False

    @property
    def counters(self) -> Counters:
        return self.decoder.counters if self.decoder is not None else Counters()

    def open(self) -> None:
        import can

        if self.via == "can":
            from drivers.can_source import CanBridgeSource

            self._tx = can.Bus(interface="virtual", channel=self._channel,
                               receive_own_messages=False)
            rx_bus = can.Bus(interface="virtual", channel=self._channel)
            self._rx = CanBridgeSource(bus=rx_bus, scale=self._scale, clock=self._clock,
                                       sleep=self._sleep, record_path=self.record_path)
            self._rx._owns_bus = True  # our private bus: close it with the source
            self._rx.open()
            self.decoder = self._rx.decoder
        else:
            self.decoder = BridgeDecoder(scale=self._scale)
            if self.record_path:
                self._logger = can.Logger(self.record_path)
        self._open = True
        self._t0 = self._clock()

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        if not self._open or self.eof:
            return []
        if self.speed is None:
            target = self._sim_t + CHUNK_SAMPLES / self.bridge.rate_sps
        else:
            target = (self._clock() - self._t0) * self.speed
            if target <= self._sim_t:
                self._sleep(timeout_s)
                target = (self._clock() - self._t0) * self.speed
        if self.duration_s is not None and target >= self.duration_s:
            target = self.duration_s
            self.eof = True
        msgs = self.bridge.messages_until(target)
        self._sim_t = target
        out: list[Item]
        if self._rx is not None:
            for m in msgs:
                self._tx.send(m)
            out = self._rx.poll(0.0)
        else:
            if self._logger is not None:
                for m in msgs:
                    self._logger(m)
            out = self.decoder.feed_messages(msgs)
        if self.gnss:
            off = self.bridge.decoded_time_offset_s
            out.extend(replace(f, t_s=f.t_s + off) for f in self._gnss_sim.fixes_until(target))
        if self.eof:
            self.decoder.flush()
        return out

    def close(self) -> None:
        self._open = False
        if self._rx is not None:
            self._rx.close()
        if self._tx is not None:
            self._tx.shutdown()
            self._tx = None
        if self._logger is not None:
            self._logger.stop()
            self._logger = None


def iter_pace(t_of: Iterator, *, speed: float | None, clock: Callable[[], float],
              sleep: Callable[[float], None]) -> Iterator:
    """Yield (t, item) pairs no earlier than (t − t_first)/speed after the first (None: at once)."""
    t0_wall = t0_item = None
    for t, item in t_of:
        if speed is not None and t is not None:
            if t0_wall is None:
                t0_wall, t0_item = clock(), t
            due = t0_wall + (t - t0_item) / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
        yield t, item
