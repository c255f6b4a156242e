"""``sinsd echo`` in a subprocess against a publisher in the test (loopback, scouting off)."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sinsd import cli
from sinsd.cli import echo as cmd_echo
from sinsd.publish import payloads as P
from sinsd.publish.zenoh_pub import Publisher
from tests.conftest import wait_for
from tests.publish import samples

ROOT = Path(__file__).resolve().parents[2]
PREFIX = "sinsd/echo1"


def _echo(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "sinsd.cli.echo", *args], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _publish_until_exit(proc: subprocess.Popen[str], pub: Publisher) -> tuple[str, str]:
    epoch = iter(range(100_000))

    def one_epoch() -> None:
        e = next(epoch)
        for make in samples.ALL.values():
            pub.publish(make(e))

    assert wait_for(lambda: proc.poll() is not None, timeout_s=30.0, step_s=0.02,
                    action=one_epoch), "echo did not finish"
    return proc.communicate(timeout=5)


def test_registered_in_cli() -> None:
    assert cli.COMMANDS["echo"][0] == "sinsd.cli.echo"
    mod = importlib.import_module(cli.COMMANDS["echo"][0])
    parser = argparse.ArgumentParser()
    mod.add_arguments(parser)
    args = parser.parse_args([])
    assert (args.key, args.connect, args.json, args.count) == ("sinsd/**", None, False, None)
    args = parser.parse_args(["sinsd/uav1/pose", "--connect", "tcp/127.0.0.1:1", "--json",
                              "--count", "3", "--timeout", "2"])
    assert (args.key, args.connect, args.json, args.count, args.timeout) == (
        "sinsd/uav1/pose", ["tcp/127.0.0.1:1"], True, 3, 2.0)


def test_json_lines_from_every_key(listen_cfg, port: int) -> None:
    with Publisher.open(listen_cfg, prefix=PREFIX) as pub:
        proc = _echo(f"{PREFIX}/**", "--connect", f"tcp/127.0.0.1:{port}", "--json",
                     "--count", "12", "--timeout", "25")
        out, err = _publish_until_exit(proc, pub)
    assert proc.returncode == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == 12
    keys = {line["key"] for line in lines}
    assert keys == {f"{PREFIX}/{t}" for t in P.TOPICS}  # 3 epochs x 4 keys, at least
    for line in lines:
        payload = P.parse_payload(json.dumps(line["payload"]))
        assert line["key"].endswith("/" + P.topic_of(payload))


def test_pretty_single_key(listen_cfg, port: int) -> None:
    with Publisher.open(listen_cfg, prefix=PREFIX) as pub:
        proc = _echo(f"{PREFIX}/pose", "--connect", f"tcp/127.0.0.1:{port}", "--count", "2",
                     "--timeout", "25")
        out, err = _publish_until_exit(proc, pub)
    assert proc.returncode == 0, err
    headers = [ln for ln in out.splitlines() if not ln.startswith("  ")]
    assert len(headers) == 2
    assert all(h.startswith(f"{PREFIX}/pose  [sinsd.pose/1 t=") and h.endswith("sckf]")
               for h in headers)
    assert "  position_ned_m: [" in out and "  valid: true" in out


def test_timeout_before_count_exits_1(port: int) -> None:
    proc = _echo("--connect", f"tcp/127.0.0.1:{port}", "--count", "1", "--timeout", "0.3")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1 and out == ""
    assert "timeout after 0 of 1" in err


def test_bad_endpoint_exits_2() -> None:
    proc = _echo("--connect", "127.0.0.1:7447", "--timeout", "0.1")
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "tcp/127.0.0.1:7447" in err


@pytest.mark.parametrize(("data", "expected"), [
    (b'{"schema":"sinsd.timing/1","t":2.0,"epoch":2,"filter":"ekf","step_ms":1.25}',
     "k  [sinsd.timing/1 t=2 epoch=2 ekf]\n  step_ms: 1.25\n"),
    (b"\xff not json", "k\n  \ufffd not json\n"),
])
def test_format_pretty(data: bytes, expected: str) -> None:
    assert cmd_echo.format_pretty("k", data) == expected


def test_format_json_line_keeps_non_json_as_text() -> None:
    assert json.loads(cmd_echo.format_json_line("k", b"hello")) == {"key": "k",
                                                                     "payload": "hello"}
