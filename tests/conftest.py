"""Shared test helpers: free loopback TCP ports, Zenoh sessions with scouting off, the
environment of a subprocess that imports this checkout, and the real autopilot logs
(``SINSD_REAL_LOGS``; tests reading them are skipped, saying why, when they are absent).

The tests run with one BLAS thread per process, as the daemon (its command-line entry point)
and the study's workers do: the pools are sized when numpy is first imported, so the
variables are set here, before anything imports numpy. On a shared 2-core host two BLAS
threads per pytest worker only spin against each other (the filters' matrices are 28 × 28).
"""

from __future__ import annotations

from sinsd.blas import default_single_thread

default_single_thread()

import os  # noqa: E402
import socket  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from sinsd.config import ZenohConfig  # noqa: E402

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


# --------------------------------------------------------------- ordering and grouping
# ``--dist loadgroup`` (pyproject addopts) sends the tests of one ``xdist_group`` to one
# worker, in collection order; ``--no-loadscope-reorder`` keeps the work units in the order
# built here.

def _module_fixture_group(item: pytest.Item) -> str | None:
    """The module's node id when ``item`` uses a module-scoped fixture of this test tree:
    all users of that fixture then run in one process, which computes it once (split over
    two workers, or interleaved with other modules, it would be set up again)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for defs in info.name2fixturedefs.values():
        for fd in defs:
            if fd.scope in ("module", "package") and fd.baseid.startswith("tests"):
                return item.nodeid.split("::")[0]
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group each module's module-fixture users (``xdist_group`` = module), then order the
    work units: those holding a ``slow`` test first, so the long tests start at once and
    the short ones fill in around them instead of a long test starting last. Within a unit
    the collection order is kept (a grouped module stays contiguous)."""
    unit: dict[str, str] = {}
    for item in items:
        group = _module_fixture_group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        unit[item.nodeid] = group or item.nodeid
    slow_units = {unit[i.nodeid] for i in items if i.get_closest_marker("slow") is not None}
    items.sort(key=lambda i: unit[i.nodeid] not in slow_units)
