"""systemd/sinsd.service: the directives the daemon requires, its exposure score, and that the
Python stack runs under MemoryDenyWriteExecute."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "sinsd.service"
MAX_EXPOSURE = 2.5


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> key -> every value (systemd allows repeated keys), comments dropped."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"directive outside a section: {line}"
        key, sep, value = line.partition("=")
        assert sep, f"not a directive: {line}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


@pytest.fixture(scope="module")
def service() -> dict[str, list[str]]:
    return parse_unit(UNIT.read_text())["Service"]


def _one(service: dict[str, list[str]], key: str) -> str:
    assert key in service, f"{key}= missing"
    return service[key][-1]


@pytest.mark.parametrize(("key", "value"), [
    ("Type", "notify"),
    ("WatchdogSec", "5"),
    ("Restart", "on-failure"),
    ("ExecReload", "/bin/kill -HUP $MAINPID"),
    ("DynamicUser", "yes"),
    ("NoNewPrivileges", "yes"),
    ("ProtectSystem", "strict"),
    ("CapabilityBoundingSet", ""),
    ("PrivateTmp", "yes"),
    ("ProtectHome", "yes"),
    ("ProtectKernelTunables", "yes"),
    ("ProtectKernelModules", "yes"),
    ("ProtectKernelLogs", "yes"),
    ("ProtectControlGroups", "yes"),
    ("LockPersonality", "yes"),
    ("MemoryDenyWriteExecute", "yes"),
    ("RestrictNamespaces", "yes"),
    ("RestrictRealtime", "yes"),
    ("SystemCallArchitectures", "native"),
    ("PrivateDevices", "yes"),
    ("StateDirectory", "sinsd"),
    ("LogsDirectory", "sinsd"),
])
def test_required_directive(service: dict[str, list[str]], key: str, value: str) -> None:
    assert _one(service, key) == value


def test_exec_start_runs_the_daemon_with_a_config(service: dict[str, list[str]]) -> None:
    argv = _one(service, "ExecStart").split()
    assert argv[argv.index("sinsd") + 1] == "run"
    assert argv[argv.index("--config") + 1].endswith(".toml")


def test_address_families_exactly_what_the_daemon_uses(service: dict[str, list[str]]) -> None:
    assert set(_one(service, "RestrictAddressFamilies").split()) == {
        "AF_CAN", "AF_NETLINK", "AF_UNIX", "AF_INET", "AF_INET6"}


def test_syscall_filter_starts_from_system_service(service: dict[str, list[str]]) -> None:
    filters = service["SystemCallFilter"]
    assert filters[0] == "@system-service"
    assert all(f.startswith("~") or not f.startswith("@") for f in filters[1:])
    assert "@privileged" in " ".join(filters[1:])


def test_umask_is_restrictive(service: dict[str, list[str]]) -> None:
    assert int(_one(service, "UMask"), 8) & 0o007 == 0o007


# .ci/run installs systemd-analyze; under CI its absence is a failure, not a skip.
needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None
                                   and not os.environ.get("CI"),
                                   reason="systemd-analyze not installed (apt: systemd)")


@needs_analyze
def test_exposure_score_within_target() -> None:
    out = subprocess.run(["systemd-analyze", "security", "--offline=true", "--no-pager",
                          str(UNIT)], capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for sinsd\.service: (\d+\.\d+)", out.stdout)
    assert m, out.stdout[-2000:] + out.stderr
    assert float(m.group(1)) <= MAX_EXPOSURE, out.stdout


@needs_analyze
def test_unit_verifies() -> None:
    out = subprocess.run(["systemd-analyze", "verify", str(UNIT)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr


MDWE_PROBE = r"""
import ctypes, mmap, os, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:   # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux >= 6.3)
    print("unsupported"); sys.exit(0)
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    print("not enforced"); sys.exit(3)
except OSError:
    pass
import numpy as np, scipy.linalg, pydantic, can, cantools, zenoh
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
import sinsd.config, sinsd.publish.zenoh_pub
from sinsd.models import kernels
from sinsd.bench.nav import bench_nav
bench_nav(repeats=2)  # the nav model's compiled kernels (pre-integration, propagation, ...)
assert kernels.FAST or not os.environ.get("CI"), kernels.BACKEND
a = np.random.default_rng(0).normal(size=(84, 28))
scipy.linalg.qr(a, mode="economic"); np.linalg.eigh(a.T @ a)
can.Bus(interface="virtual", channel="mdwe").shutdown()
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/enabled", "false")
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
s = zenoh.open(c); s.declare_publisher("mdwe/x").put(b"{}"); s.close()
print("ok")
"""


def test_python_stack_runs_without_writable_executable_memory() -> None:
    """MemoryDenyWriteExecute=yes forbids W+X mappings; the kernel's PR_SET_MDWE enforces
    the same rule, so run every library the daemon loads under it."""
    out = subprocess.run([sys.executable, "-c", MDWE_PROBE], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    if out.stdout.strip() == "unsupported":
        pytest.skip("kernel without PR_SET_MDWE")
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stdout + out.stderr
