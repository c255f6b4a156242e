"""Shared helpers for the drivers tests: frame builders, the record accounting; the real-logs
folder and its fixture are in ``tests/conftest.py``."""

from __future__ import annotations

from drivers.bridge import (
    ID_ACCEL,
    ID_GYRO,
    encode_status,
    encode_sync,
    encode_words,
    word14,
)
from tests.conftest import REPO, real_log, real_logs_dir  # noqa: F401 (shared with tests here)


def imu_pair(ctr: int, gyro=(1, 2, 3), accel=(10, 20, -2000), *, nd=True, ea=False):
    """The two halves of one sample as (id, bytes) pairs."""
    return [(ID_GYRO, encode_words(ID_GYRO, [word14(v, nd=nd, ea=ea) for v in gyro], ctr)),
            (ID_ACCEL, encode_words(ID_ACCEL, [word14(v, nd=nd, ea=ea) for v in accel], ctr))]


def sync(ctr32: int, t_us: int):
    from drivers.bridge import ID_SYNC

    return [(ID_SYNC, encode_sync(ctr32, t_us))]


def status(flags: int = 0, diag: int = 0, smpl_prd: int = 1, ctr: int = 0):
    from drivers.bridge import ID_STATUS

    return [(ID_STATUS, encode_status(diag, 0x8000 | 2730, flags, smpl_prd, ctr))]


def feed_all(dec, frames):
    out = []
    for cid, data in frames:
        out += dec.feed(cid, data)
    return out


def frame_arithmetic_holds(c) -> bool:
    return c.received == c.accepted + c["ignored"] + sum(c.rejected.values())


def accounted(c) -> bool:
    """Every record in exactly one counter: received = accepted + ignored + sum(rejected)."""
    return c.received == c.accepted + c["ignored"] + sum(c.rejected.values())
