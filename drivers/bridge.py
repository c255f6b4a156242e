"""The SPI-to-CAN bridge's wire format (docs/bridge.md): CRC-8, frame encoders, and the decoder.

``BridgeDecoder`` is pure: frames in, ``ImuSample``s and counters out; no I/O and no clock,
so a live bus and a replayed log go through the same code and a replay is bit-for-bit
deterministic. Bad input never raises; every frame lands in exactly one counter.

Sample time (bridge clock, never the host's)::

    t = t_sync + (ctr − ctr_sync) / rate,   rate = 1 / (T_b (Ns + 1))  from SMPL_PRD

where ``ctr_sync``/``t_sync`` come from the latest IMU_SYNC (32-bit counter extended to 64
bits, 24-bit µs clock unwrapped using the counter to resolve whole wraps), and the frame's
8-bit SAMPLE_CTR is unwrapped against the latest reference (the last SYNC or the newest
sample seen, whichever is later), accepting up to ``BACK_WINDOW`` samples of reordering.

Before the first IMU_SYNC there is no sensor time: IMU halves are dropped and counted as
``no_sync`` (at most 0.1 s at start, since SYNC runs at 10 Hz). Holding them would make the
first epoch depend on where a log happens to start; dropping keeps replays simple.

Pairing: a sample is IMU_GYRO + IMU_ACCEL with the same SAMPLE_CTR. A half waits until its
partner arrives or until a half ``pair_window`` samples newer arrives (or ``flush()``); then it
is ``unpaired``, or ``partner_rejected`` if its partner arrived but was rejected (the sample's
fault is counted under that half's reason only; for a CRC failure the partner is found by the
frame's own, unverified, SAMPLE_CTR byte, and a frame too short to carry one is matched by
arrival order: it must come within one sample of the orphan).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from drivers.adis16354 import EA_BIT, ND_BIT, AdisScale, decode_diag, s12, sample_rate_sps
from drivers.samples import Counters, ImuSample

ID_GYRO = 0x0A0
ID_ACCEL = 0x0A1
ID_TEMP = 0x0B0
ID_STATUS = 0x0B1
ID_SYNC = 0x0B2
FRAME_IDS = {ID_GYRO: "IMU_GYRO", ID_ACCEL: "IMU_ACCEL", ID_TEMP: "IMU_TEMP",
             ID_STATUS: "IMU_STATUS", ID_SYNC: "IMU_SYNC"}

# BRIDGE_FLAGS bits -> names.
BRIDGE_FLAG_BITS: dict[int, str] = {0: "spi_timeout", 1: "dr_overrun", 2: "tx_overflow",
                                    3: "sensor_reset", 4: "config_mismatch"}

BACK_WINDOW = 32  # samples a frame may arrive late relative to the newest seen
_WORDS = struct.Struct("<HHHB")
_STATUS = struct.Struct("<HHBBB")
_SYNC = struct.Struct("<IHB")  # counter, low 16 bits of time, byte 6 (time high byte)
_WRAP24 = 1 << 24
_NO_FLAGS: frozenset[str] = frozenset()


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc8(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF (check("123456789") = 0x4B)."""
    c = 0xFF
    t = CRC_TABLE
    for b in data:
        c = t[c ^ b]
    return c ^ 0xFF


def frame_crc(can_id: int, payload7: bytes | bytearray) -> int:
    """The bridge CRC over [CAN-ID & 0xFF, data[0..6]]."""
    return crc8(bytes([can_id & 0xFF]) + bytes(payload7[:7]))


# ---- encoders (the simulated bridge and the tests use these) ----------------------------------

def word14(value: int, *, nd: bool = True, ea: bool = False) -> int:
    """An output word from a 14-bit two's-complement value (clipped to the 14-bit range)."""
    v = max(-0x2000, min(0x1FFF, int(value))) & 0x3FFF
    return v | (ND_BIT if nd else 0) | (EA_BIT if ea else 0)


def word12(value: int, *, signed: bool = True, nd: bool = True, ea: bool = False) -> int:
    if signed:
        v = max(-0x800, min(0x7FF, int(value))) & 0x0FFF
    else:
        v = max(0, min(0xFFF, int(value)))
    return v | (ND_BIT if nd else 0) | (EA_BIT if ea else 0)


def _seal(can_id: int, body7: bytes) -> bytes:
    return body7 + bytes([frame_crc(can_id, body7)])


def encode_words(can_id: int, words: Iterable[int], ctr8: int) -> bytes:
    """IMU_GYRO / IMU_ACCEL / IMU_TEMP: three raw words, SAMPLE_CTR, CRC8."""
    w = tuple(words)
    return _seal(can_id, _WORDS.pack(w[0], w[1], w[2], ctr8 & 0xFF))


def encode_status(diag_stat: int, supply_word: int, bridge_flags: int, smpl_prd: int,
                  ctr8: int) -> bytes:
    return _seal(ID_STATUS, _STATUS.pack(diag_stat & 0xFFFF, supply_word & 0xFFFF,
                                         bridge_flags & 0xFF, smpl_prd & 0xFF, ctr8 & 0xFF))


def encode_sync(ctr32: int, time_us: int) -> bytes:
    """IMU_SYNC: the 32-bit counter and the low 24 bits of the bridge's µs clock."""
    t = time_us % _WRAP24
    return _seal(ID_SYNC, struct.pack("<I", ctr32 & 0xFFFFFFFF) + t.to_bytes(3, "little"))


# ---- decoder ----------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class BridgeStatus:
    """The latest IMU_STATUS and IMU_TEMP contents, decoded."""

    diag: frozenset[str] = frozenset()
    supply_v: float = math.nan
    bridge_flags: frozenset[str] = frozenset()
    smpl_prd: int = 0x01
    temperature_c: tuple[float, float, float] = (math.nan, math.nan, math.nan)


class BridgeDecoder:
    """Bridge frames -> ``ImuSample``s, with a counter for every frame (see module doc).

    Keyword-only configuration: ``scale`` (LSB sizes and ranges), ``mounting`` (3×3 rotation
    body←sensor, default identity), ``sample_rate_sps`` (None: from SMPL_PRD as reported in
    IMU_STATUS, 819.2 until one arrives), ``pair_window`` (samples a half may wait).
    """

    def __init__(self, *, scale: AdisScale | None = None, mounting: ArrayLike | None = None,
                 sample_rate_sps: float | None = None, pair_window: int = 4,
                 source: str = "BRIDGE") -> None:
        self.scale = scale or AdisScale()
        m = np.eye(3) if mounting is None else np.asarray(mounting, dtype=float).reshape(3, 3)
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
            raise ValueError("mounting must be a proper rotation matrix (3×3, orthonormal, det +1)")
        self._mount = None if np.array_equal(m, np.eye(3)) else m
        self._fixed_rate = sample_rate_sps
        self._rate = sample_rate_sps or sample_rate_sps_default()
        self.pair_window = int(pair_window)
        self.source = source
        self.counters = Counters()
        self.status = BridgeStatus()
        self._g = self.scale.gyro_lsb_radps
        self._a = self.scale.accel_lsb_mps2
        self._glim = self.scale.gyro_limit_lsb
        self._alim = self.scale.accel_limit_lsb
        self._temp_c = math.nan
        self._bflags = 0
        self._bflag_names: frozenset[str] = frozenset()
        self._diag = 0
        self._sync64: int | None = None  # counter at the latest SYNC, extended to 64 bits
        self._sync_raw = 0
        self._sync_t_us = 0  # bridge µs at the latest SYNC, unwrapped
        self._sync_t24 = 0
        self._sync_t_s = 0.0
        self._ref = 0  # unwrapping reference: max(latest SYNC counter, newest half seen)
        self._last_seen: int | None = None
        self._gap_at: set[int] = set()
        # ctr -> [gyro, accel]; each None (not yet), a 3-tuple of raw words, or a reason str
        self._pending: dict[int, list] = {}
        self._closed: dict[int, None] = {}
        self._anon: tuple[list[int], list[int]] = ([], [])  # per half: see _note_anonymous_half

    # -- public ---------------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Sound halves waiting for their partner (the ``pending`` of the frame arithmetic)."""
        return sum(isinstance(h, tuple) for p in self._pending.values() for h in p)

    @property
    def synced(self) -> bool:
        return self._sync64 is not None

    def feed(self, can_id: int, data: bytes | bytearray, *, extended: bool = False,
             remote: bool = False, error: bool = False) -> list[ImuSample]:
        """One frame; returns the samples it completes (usually 0 or 1)."""
        out: list[ImuSample] = []
        self._feed(can_id, data, extended, remote, error, out)
        return out

    def feed_messages(self, msgs: Iterable) -> list[ImuSample]:
        """python-can ``Message``s (or anything with their attribute names)."""
        out: list[ImuSample] = []
        f = self._feed
        for m in msgs:
            f(m.arbitration_id, m.data, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
              out)
        return out

    def flush(self) -> None:
        """End of stream (or a bridge restart): every waiting half is finalised and counted
        (``unpaired``/``partner_rejected``). A half alone never makes a sample, so this emits
        nothing."""
        for c in sorted(self._pending):
            self._finalise(c)

    # -- internals ------------------------------------------------------------------------------
    def _feed(self, can_id: int, data: bytes | bytearray, extended: bool, remote: bool,
              error: bool, out: list[ImuSample]) -> None:
        cnt = self.counters
        cnt._c["received"] += 1
        try:
            if error:
                cnt.reject("error_frame")
                return
            if extended or remote or can_id not in FRAME_IDS:
                cnt.reject("unknown_id")
                return
            n = len(data)
            if n != 8:
                cnt.reject("dlc")
                if can_id <= ID_ACCEL:
                    if n >= 7:
                        self._note_rejected_half(can_id, data[6], "dlc")
                    else:
                        self._note_anonymous_half(can_id)
                return
            t = CRC_TABLE
            c = t[0xFF ^ (can_id & 0xFF)]
            c = t[c ^ data[0]]
            c = t[c ^ data[1]]
            c = t[c ^ data[2]]
            c = t[c ^ data[3]]
            c = t[c ^ data[4]]
            c = t[c ^ data[5]]
            c = t[c ^ data[6]]
            if c ^ 0xFF != data[7]:
                cnt.reject("crc")
                if can_id <= ID_ACCEL:
                    self._note_rejected_half(can_id, data[6], "crc")
                return
            if can_id <= ID_ACCEL:
                self._half(can_id, data, out)
            elif can_id == ID_SYNC:
                self._on_sync(data)
            elif can_id == ID_STATUS:
                self._on_status(data)
            else:
                self._on_temp(data)
        except Exception:  # never raise out of the decoder; a bug here is counted, not fatal
            cnt.reject("bad_data")

    def _unwrap(self, ctr8: int) -> int:
        d = (ctr8 - self._ref) & 0xFF
        if d > 255 - BACK_WINDOW:
            d -= 256
        return self._ref + d

    def _half(self, can_id: int, data: bytes | bytearray, out: list[ImuSample]) -> None:
        cnt = self.counters
        if self._sync64 is None:
            cnt.reject("no_sync")
            return
        w0, w1, w2, ctr8 = _WORDS.unpack_from(data)
        c = self._unwrap(ctr8)
        last = self._last_seen
        if last is None or c > last:
            if last is not None and c > last + 1:
                cnt.inc("missing_samples", c - last - 1)
                self._gap_at.add(c)
            self._last_seen = c
            if c > self._ref:
                self._ref = c
        slot = 0 if can_id == ID_GYRO else 1
        p = self._pending.get(c)
        if p is None:
            if c in self._closed:
                cnt.reject("duplicate")
                return
            p = self._pending[c] = [None, None]
        elif p[slot] is not None:
            cnt.reject("duplicate")
            return
        if not (w0 & w1 & w2 & ND_BIT):
            cnt.reject("stale")
            p[slot] = "stale"
        else:
            p[slot] = (w0, w1, w2)
        if p[1 - slot] is not None:
            self._complete(c, p, out)
        if len(self._pending) > 1:
            horizon = c - self.pair_window
            for k in [k for k in self._pending if k < horizon]:
                self._finalise(k)

    def _note_rejected_half(self, can_id: int, ctr8: int, reason: str) -> None:
        """Remember a rejected half by its (unverified) SAMPLE_CTR so its sound partner is
        counted ``partner_rejected``, not ``unpaired``; it marks the sample as seen only when
        the counter is plausible."""
        if self._sync64 is None:
            return
        c = self._unwrap(ctr8)
        last = self._last_seen
        if last is not None and not (last - BACK_WINDOW <= c <= last + 4):
            return
        if last is None or c > last:
            if last is not None and c > last + 1:
                self.counters.inc("missing_samples", c - last - 1)
            self._last_seen = c
            self._ref = max(self._ref, c)
        if c in self._closed:
            return
        p = self._pending.setdefault(c, [None, None])
        slot = 0 if can_id == ID_GYRO else 1
        if p[slot] is None:
            p[slot] = reason
            if p[1 - slot] is not None:
                self._finalise(c)

    def _note_anonymous_half(self, can_id: int) -> None:
        """A rejected half too short to carry its SAMPLE_CTR: remember when it came (the newest
        sample seen then); an orphan partner at that sample or the next is attributed to it."""
        if self._last_seen is not None:
            anon = self._anon[0 if can_id == ID_GYRO else 1]
            anon.append(self._last_seen)
            if len(anon) > 8:
                del anon[0]

    def _close(self, c: int) -> None:
        del self._pending[c]
        self._closed[c] = None
        if len(self._closed) > 256:
            for k in list(self._closed)[:128]:
                del self._closed[k]

    def _finalise(self, c: int) -> None:
        p = self._pending.get(c)
        if p is None:
            return
        g, a = p
        gv, av = isinstance(g, tuple), isinstance(a, tuple)
        if gv != av:
            other = a if gv else g
            if other is None:
                anon = self._anon[1 if gv else 0]
                for ls in (c - 1, c):
                    if ls in anon:
                        anon.remove(ls)
                        other = "dlc"
                        break
            self.counters.reject("unpaired" if other is None else "partner_rejected")
        self._gap_at.discard(c)
        self._close(c)

    def _complete(self, c: int, p: list, out: list[ImuSample]) -> None:
        g, a = p
        if type(g) is not tuple or type(a) is not tuple:
            self._finalise(c)
            return
        self._close(c)
        g0, g1, g2 = g
        a0, a1, a2 = a
        # 14-bit two's complement, inline: this is the hot path
        gx = (g0 & 0x3FFF) - ((g0 & 0x2000) << 1)
        gy = (g1 & 0x3FFF) - ((g1 & 0x2000) << 1)
        gz = (g2 & 0x3FFF) - ((g2 & 0x2000) << 1)
        ax = (a0 & 0x3FFF) - ((a0 & 0x2000) << 1)
        ay = (a1 & 0x3FFF) - ((a1 & 0x2000) << 1)
        az = (a2 & 0x3FFF) - ((a2 & 0x2000) << 1)
        glim, alim = self._glim, self._alim
        alarm = (g0 | g1 | g2 | a0 | a1 | a2) & EA_BIT
        sat = not (-glim < gx < glim and -glim < gy < glim and -glim < gz < glim
                   and -alim < ax < alim and -alim < ay < alim and -alim < az < alim)
        gap = c in self._gap_at
        cc = self.counters._c
        if alarm or sat or gap or self._bflag_names:
            flags = set(self._bflag_names)
            if alarm:
                flags.add("alarm")
            if sat:
                flags.add("saturated")
            if gap:
                self._gap_at.discard(c)
                flags.add("gap")
            fl = frozenset(flags)
            for f in fl:
                k = "flagged." + f
                cc[k] = cc.get(k, 0) + 1
        else:
            fl = _NO_FLAGS
        kg, ka = self._g, self._a
        gyro = np.array((gx * kg, gy * kg, gz * kg))
        acc = np.array((ax * ka, ay * ka, az * ka))
        if self._mount is not None:
            gyro = self._mount @ gyro
            acc = self._mount @ acc
        cc["accepted"] += 2
        cc["samples"] += 1
        out.append(ImuSample(self._sync_t_s + (c - self._sync64) / self._rate, acc, gyro,
                             self._temp_c, fl, c, self.source))

    def _on_sync(self, data: bytes | bytearray) -> None:
        raw, lo, hi, _ = struct.unpack_from("<IHBB", data)
        t24 = lo | hi << 16
        cnt = self.counters
        if self._sync64 is None:
            s64, t_us = raw, t24
        else:
            d = (raw - self._sync_raw) & 0xFFFFFFFF
            dt24 = (t24 - self._sync_t24) % _WRAP24
            if d >= 1 << 31:  # the counter went backwards: a bridge/sensor restart
                # Re-anchor in the next 2^32 block so sample indices stay monotonic and
                # congruent with the bridge's low counter bits (the unwrapping relies on it).
                cnt.inc("resyncs")
                s64 = ((max(self._ref, self._sync64) >> 32) + 1 << 32) + raw
                self.flush()
                self._last_seen = None
                t_us = self._sync_t_us + dt24
            else:
                s64 = self._sync64 + d
                expected = d / self._rate * 1e6
                k = max(0, round((expected - dt24) / _WRAP24))
                t_us = self._sync_t_us + dt24 + k * _WRAP24
            if s64 > self._ref + 1 and self._last_seen is not None:
                # lost track over a long gap: the SYNC counter tells how many went missing
                cnt.inc("missing_samples", s64 - max(self._ref, self._last_seen) - 1)
                self._last_seen = s64 - 1
                self._gap_at.add(s64)
        self._sync64, self._sync_raw, self._sync_t24, self._sync_t_us = s64, raw, t24, t_us
        self._sync_t_s = t_us * 1e-6
        if s64 > self._ref or self._last_seen is None:
            self._ref = s64
        cnt.inc("accepted")

    def _on_status(self, data: bytes | bytearray) -> None:
        diag, supply, bflags, smpl_prd, _ = _STATUS.unpack_from(data)
        cnt = self.counters
        rising = bflags & ~self._bflags
        for bit, name in BRIDGE_FLAG_BITS.items():
            if rising >> bit & 1:
                cnt.inc("bridge." + name)
        drise = diag & ~self._diag
        for name in decode_diag(drise):
            cnt.inc("diag." + name)
        self._bflags, self._diag = bflags, diag
        self._bflag_names = frozenset(n for b, n in BRIDGE_FLAG_BITS.items() if bflags >> b & 1)
        if self._fixed_rate is None and smpl_prd != self.status.smpl_prd:
            self._rate = sample_rate_sps(smpl_prd)
        self.status = BridgeStatus(decode_diag(diag), (supply & 0x0FFF) * self.scale.supply_lsb_v,
                                   self._bflag_names, smpl_prd, self.status.temperature_c)
        cnt.inc("accepted")

    def _on_temp(self, data: bytes | bytearray) -> None:
        w0, w1, w2, _ = _WORDS.unpack_from(data)
        k, off = self.scale.temp_lsb_c, self.scale.temp_offset_c
        temps = (s12(w0) * k + off, s12(w1) * k + off, s12(w2) * k + off)
        self._temp_c = sum(temps) / 3.0
        st = self.status
        self.status = BridgeStatus(st.diag, st.supply_v, st.bridge_flags, st.smpl_prd, temps)
        self.counters.inc("accepted")


def sample_rate_sps_default() -> float:
    return sample_rate_sps(0x01)
