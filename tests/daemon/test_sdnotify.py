"""sd_notify against real AF_UNIX datagram sockets (path and abstract namespace)."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
import uuid
from collections.abc import Iterator

import pytest

from sinsd.daemon import sdnotify
from sinsd.daemon.sdnotify import Notifier, watchdog_interval


@pytest.fixture(params=["path", "abstract"])
def listener(request) -> Iterator[tuple[str, socket.socket]]:
    """A bound SOCK_DGRAM socket and the NOTIFY_SOCKET value that names it."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    if request.param == "path":
        d = tempfile.mkdtemp(prefix="sdn", dir="/tmp")  # short: sun_path has 108 bytes
        path = os.path.join(d, "notify")
        sock.bind(path)
        yield path, sock
        sock.close()
        shutil.rmtree(d)
    else:
        name = f"sinsd-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        yield "@" + name, sock
        sock.close()


def _recv(sock: socket.socket) -> list[str]:
    return sock.recv(4096).decode().split("\n")


def test_ready_status_watchdog_stopping(listener) -> None:
    address, sock = listener
    with Notifier(address) as n:
        assert n.enabled
        assert n.ready(status="sources open")
        assert _recv(sock) == ["READY=1", "STATUS=sources open"]
        assert n.watchdog()
        assert _recv(sock) == ["WATCHDOG=1"]
        assert n.status("epoch 3\nRUNNING")
        assert _recv(sock) == ["STATUS=epoch 3 RUNNING"]
        assert n.stopping()
        assert _recv(sock) == ["STOPPING=1"]


def test_reloading_carries_monotonic_usec(listener) -> None:
    address, sock = listener
    with Notifier(address) as n:
        assert n.reloading(monotonic_usec=123456789)
        assert _recv(sock) == ["RELOADING=1", "MONOTONIC_USEC=123456789"]
        before = _monotonic_usec()
        n.reloading()
        lines = _recv(sock)
        after = _monotonic_usec()
    assert lines[0] == "RELOADING=1"
    usec = int(lines[1].removeprefix("MONOTONIC_USEC="))
    assert before <= usec <= after


def _monotonic_usec() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000


def test_from_env_and_module_notify(listener, monkeypatch) -> None:
    address, sock = listener
    assert Notifier.from_env({"NOTIFY_SOCKET": address}).address == address
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    assert sdnotify.notify("READY=1")
    assert _recv(sock) == ["READY=1"]


def test_noop_without_socket(monkeypatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert sdnotify.notify("READY=1") is False
    n = Notifier.from_env({"NOTIFY_SOCKET": ""})
    assert not n.enabled and n.ready() is False and n.watchdog() is False


def test_missing_socket_fails_softly() -> None:
    n = Notifier("/tmp/sinsd-no-such-socket-" + uuid.uuid4().hex)
    assert n.ready() is False
    assert n.watchdog() is False  # still no exception on a second failure
    n.close()


def test_rejects_malformed_assignments(listener) -> None:
    address, _ = listener
    with Notifier(address) as n:
        with pytest.raises(ValueError):
            n.notify("READY")
        with pytest.raises(ValueError):
            n.notify("STATUS=a\nREADY=1")


@pytest.mark.parametrize(("env", "expected"), [
    ({}, None),
    ({"WATCHDOG_USEC": "5000000"}, 2.5),
    ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "4242"}, 2.5),
    ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "4243"}, None),
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
    ({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "x"}, None),
])
def test_watchdog_interval(env: dict, expected: float | None) -> None:
    assert watchdog_interval(env, pid=4242) == expected


def test_watchdog_interval_defaults_to_own_pid() -> None:
    env = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert watchdog_interval(env) == 1.0
