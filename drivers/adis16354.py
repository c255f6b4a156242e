"""ADIS16354 register facts (docs/bridge.md): output words, scale factors, DIAG_STAT, SMPL_PRD.

An output word is bit 15 ND (new data), bit 14 EA (error/alarm, see DIAG_STAT), then a
14-bit (gyro, accelerometer) or 12-bit (temperature) two's-complement value, or a 12-bit
unsigned value (supply). Scale factors are configuration (``AdisScale``); the defaults are
the datasheet's for the ±300 °/s gyro range. Linux's IIO driver maps this part to an
ADIS16350 entry whose accelerometer scale is wrong for it: these numbers are the '354's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G0_MPS2 = 9.80665  # standard gravity, for mg -> m/s²

# Register addresses, for documentation and tools.
REGISTERS: dict[str, int] = {
    "SUPPLY_OUT": 0x02, "XGYRO_OUT": 0x04, "YGYRO_OUT": 0x06, "ZGYRO_OUT": 0x08,
    "XACCL_OUT": 0x0A, "YACCL_OUT": 0x0C, "ZACCL_OUT": 0x0E, "XTEMP_OUT": 0x10,
    "YTEMP_OUT": 0x12, "ZTEMP_OUT": 0x14, "AUX_ADC": 0x16, "DIAG_STAT": 0x3C,
}

ND_BIT = 0x8000
EA_BIT = 0x4000

# DIAG_STAT bits (ADIS1635x family datasheet), bit -> flag name.
DIAG_BITS: dict[int, str] = {
    15: "zaccl_selftest", 14: "yaccl_selftest", 13: "xaccl_selftest",
    12: "xgyro_selftest", 11: "ygyro_selftest", 10: "zgyro_selftest",
    9: "alarm2", 8: "alarm1", 6: "flash_check", 5: "selftest", 4: "overrange",
    3: "spi_fail", 2: "flash_update", 1: "supply_high", 0: "supply_low",
}

GYRO_RANGES_DPS = {300: 0.07326, 150: 0.07326 / 2, 75: 0.07326 / 4}


def decode_diag(word: int) -> frozenset[str]:
    """Names of the DIAG_STAT bits that are set."""
    return frozenset(name for bit, name in DIAG_BITS.items() if word >> bit & 1)


def sample_rate_sps(smpl_prd: int) -> float:
    """Internal sample rate from SMPL_PRD: bit 7 time base (0: 0.61035 ms, 1: 18.921 ms),
    bits 6..0 Ns; period = base × (Ns + 1). Default 0x01 -> 819.2 SPS."""
    base_s = 18.921e-3 if smpl_prd & 0x80 else 1.0 / 1638.4
    return 1.0 / (base_s * ((smpl_prd & 0x7F) + 1))


def s14(word: int) -> int:
    """Signed value of bits 13..0."""
    v = word & 0x3FFF
    return v - 0x4000 if v & 0x2000 else v


def s12(word: int) -> int:
    """Signed value of bits 11..0."""
    v = word & 0x0FFF
    return v - 0x1000 if v & 0x0800 else v


@dataclass(frozen=True, slots=True)
class AdisScale:
    """Scale factors and ranges (configuration; defaults: the ADIS16354 data sheet's).

    ``gyro_range_dps`` 300, 150 or 75 sets the gyro LSB unless ``gyro_lsb_dps`` is given.
    Values at or beyond the range are flagged ``saturated``.
    """

    gyro_range_dps: float = 300.0
    gyro_lsb_dps: float | None = None
    accel_lsb_mg: float = 0.4672
    accel_range_g: float = 1.7
    temp_lsb_c: float = 0.1453
    temp_offset_c: float = 25.0
    supply_lsb_v: float = 1.8315e-3

    def __post_init__(self) -> None:
        if self.gyro_lsb_dps is None and self.gyro_range_dps not in GYRO_RANGES_DPS:
            raise ValueError(f"gyro_range_dps must be one of {sorted(GYRO_RANGES_DPS)} "
                             f"(or give gyro_lsb_dps), not {self.gyro_range_dps}")

    @property
    def gyro_lsb_radps(self) -> float:
        lsb = self.gyro_lsb_dps if self.gyro_lsb_dps is not None else \
            GYRO_RANGES_DPS[int(self.gyro_range_dps)]
        return math.radians(lsb)

    @property
    def accel_lsb_mps2(self) -> float:
        return self.accel_lsb_mg * 1e-3 * G0_MPS2

    @property
    def gyro_limit_lsb(self) -> int:
        """|raw| at or above which a gyro reading is at full scale."""
        return math.floor(math.radians(self.gyro_range_dps) / self.gyro_lsb_radps)

    @property
    def accel_limit_lsb(self) -> int:
        return math.floor(self.accel_range_g * 1e3 / self.accel_lsb_mg)
