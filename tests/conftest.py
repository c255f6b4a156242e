"""Shared test helpers: free loopback TCP ports, Zenoh sessions with scouting off, the
environment of a subprocess that imports this checkout, and the real autopilot logs
(``SINSD_REAL_LOGS``; tests reading them are skipped, saying why, when they are absent)."""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sinsd.config import ZenohConfig

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


@pytest.fixture
def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate: Callable[[], bool], *, timeout_s: float = 10.0,
             step_s: float = 0.01, action: Callable[[], None] | None = None) -> bool:
    """Poll until ``predicate()``; optionally run ``action`` each round. A readiness wait,
    not a timing assertion: the deadline is only there so a broken test fails, not hangs."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        if action is not None:
            action()
        time.sleep(step_s)
    return predicate()


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def listen_cfg(port: int) -> ZenohConfig:
    """``[zenoh]`` of the publishing side: a peer listening on a free loopback port."""
    return ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], connect=[])


@pytest.fixture
def client_session(port: int) -> Iterator[object]:
    """A second session (peer, no listener) connected to the publisher's port."""
    import zenoh

    from sinsd.publish.zenoh_pub import session_config

    s = zenoh.open(session_config(ZenohConfig(mode="peer", listen=[],
                                              connect=[f"tcp/127.0.0.1:{port}"])))
    yield s
    s.close()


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
