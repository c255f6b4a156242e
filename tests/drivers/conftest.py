"""Shared helpers for the drivers tests: frame builders, the real-logs folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.bridge import (
    ID_ACCEL,
    ID_GYRO,
    encode_status,
    encode_sync,
    encode_words,
    word14,
)

REPO = Path(__file__).resolve().parents[2]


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


def real_logs_dir() -> Path:
    """``SINSD_REAL_LOGS``, default ``../shared/data/real`` from the repository root."""
    import os

    return Path(os.environ.get("SINSD_REAL_LOGS", REPO.parent / "shared" / "data" / "real"))


@pytest.fixture(scope="session")
def real_logs() -> Path:
    """The folder of real autopilot logs; the test is skipped, saying why, when it is absent."""
    d = real_logs_dir()
    if not d.is_dir():
        pytest.skip(f"real logs absent: {d} is not a folder (set SINSD_REAL_LOGS)")
    return d


def real_log(folder: Path, name: str) -> Path:
    """One log of the real-logs folder, or a skip naming it."""
    p = folder / name
    if not p.is_file():
        pytest.skip(f"real log absent: {p}")
    return p


def accounted(c) -> bool:
    """Every record in exactly one counter: received = accepted + ignored + sum(rejected)."""
    return c.received == c.accepted + c["ignored"] + sum(c.rejected.values())
