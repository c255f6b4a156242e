"""Real-process helpers for the end-to-end tests: configs, the daemon, the simulator, a Zenoh
subscriber and an sd_notify listener. Loopback only; Zenoh scouting off, explicit endpoints."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        e.pop(k, None)
    return e


def wait_for(pred: Callable[[], bool], timeout_s: float = 20.0, step_s: float = 0.02) -> bool:
    """A readiness wait; the deadline only turns a hang into a failure."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


def toml_config(*, zenoh_connect: str, imu: str, gnss: str = "", filter_: str = "",
                runtime: str = "", record: str = "", vehicle: str = "e2e") -> str:
    """A config: the listed TOML fragments plus a Zenoh peer that connects to the test."""
    return f"""
[vehicle]
id = "{vehicle}"
{imu}
{gnss}
[filter]
kind = "sckf"
rate_hz = 5.0
budget_ms = 200.0
{filter_}
[zenoh]
mode = "peer"
listen = []
connect = ["{zenoh_connect}"]
[record]
{record}
[runtime]
status_line = true
{runtime}
"""


class Notify:
    """An AF_UNIX datagram socket standing in for systemd's NOTIFY_SOCKET."""

    def __init__(self) -> None:
        self.dir = tempfile.mkdtemp(prefix="sdn", dir="/tmp")
        self.path = os.path.join(self.dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages: list[str] = []
        self.times: list[float] = []  # monotonic receive time of each message
        self._stop = False
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        while not self._stop:
            try:
                m = self.sock.recv(4096).decode()
                self.times.append(time.monotonic())
                self.messages.append(m)
            except (TimeoutError, OSError):
                continue

    def has(self, line: str, after: int = 0) -> bool:
        return any(line in m.split("\n") for m in self.messages[after:])

    def index(self, line: str, after: int = 0) -> int:
        for i, m in enumerate(self.messages[after:], after):
            if line in m.split("\n"):
                return i
        return -1

    def times_of(self, line: str) -> list[float]:
        return [t for t, m in zip(self.times, self.messages, strict=False)
                if line in m.split("\n")]

    def close(self) -> None:
        self._stop = True
        self._t.join(1)
        self.sock.close()
        shutil.rmtree(self.dir, ignore_errors=True)


class Subscriber:
    """A Zenoh peer listening on a free loopback port, collecting ``prefix/**`` payloads as
    (receive monotonic time, key suffix, decoded JSON)."""

    def __init__(self, prefix: str) -> None:
        import zenoh

        from sinsd.config import ZenohConfig
        from sinsd.publish.zenoh_pub import session_config

        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session = zenoh.open(session_config(ZenohConfig(
            mode="peer", listen=[self.endpoint], connect=[])))
        self.prefix = prefix
        self.received: list[tuple[float, str, dict]] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(f"{prefix}/**", self._on)

    def _on(self, sample) -> None:
        try:
            key = str(sample.key_expr)[len(self.prefix) + 1:]
            data = json.loads(bytes(sample.payload.to_bytes()))
            with self._lock:
                self.received.append((time.monotonic(), key, data))
        except Exception as exc:  # Zenoh swallows callback errors: keep them visible
            print("subscriber callback failed:", exc, file=sys.stderr)

    def of(self, key: str) -> list[dict]:
        with self._lock:
            return [d for _, k, d in self.received if k == key]

    def query_status(self) -> dict | None:
        for reply in self.session.get(f"{self.prefix}/status", timeout=2.0):
            try:
                return json.loads(bytes(reply.ok.payload.to_bytes()))
            except Exception:
                return None
        return None

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class Proc:
    """A child process with its stdout/stderr captured to files."""

    def __init__(self, args: list[str], *, tmp: Path, name: str,
                 extra_env: dict[str, str] | None = None) -> None:
        self.out_path = tmp / f"{name}.out"
        self.err_path = tmp / f"{name}.err"
        e = env()
        e.update(extra_env or {})
        self._out = open(self.out_path, "w")
        self._err = open(self.err_path, "w")
        self.p = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=e, stdout=self._out,
                                  stderr=self._err, stdin=subprocess.DEVNULL)

    @property
    def stdout(self) -> str:
        return self.out_path.read_text()

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def alive(self) -> bool:
        return self.p.poll() is None

    def signal(self, sig: int) -> None:
        self.p.send_signal(sig)

    def stop(self, timeout_s: float = 5.0) -> tuple[int, float]:
        """SIGTERM, then wait: (exit code, seconds it took)."""
        t0 = time.monotonic()
        if self.alive():
            self.p.send_signal(signal.SIGTERM)
        try:
            rc = self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            rc = self.p.wait()
        return rc, time.monotonic() - t0

    def close(self) -> None:
        if self.alive():
            self.p.kill()
            self.p.wait()
        self._out.close()
        self._err.close()


def start_pty_sim(tmp: Path, *args: str, name: str = "sim") -> tuple[Proc, str]:
    """``sinsd sim --pty ...``; returns the process and the pty path it printed."""
    sim = Proc(["-m", "sinsd.cli.sim", "--pty", *args], tmp=tmp, name=name)
    assert wait_for(lambda: sim.stdout.strip() != "" or not sim.alive(), 30), sim.stderr
    path = sim.stdout.splitlines()[0].strip()
    assert path.startswith("/dev/"), (path, sim.stderr)
    return sim, path


def start_daemon(tmp: Path, config: str, *extra: str, notify: Notify | None = None,
                 name: str = "daemon", command: str = "run",
                 extra_env: dict[str, str] | None = None) -> Proc:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(config)
    e = dict(extra_env or {})
    if notify is not None:
        e["NOTIFY_SOCKET"] = notify.path
    return Proc(["-m", "sinsd.cli", command, *extra, "--config", str(cfg)], tmp=tmp,
                name=name, extra_env=e)
