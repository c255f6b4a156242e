"""Benchmarks of the running daemon, as functions that print nothing and return
figures; ``sinsd bench --daemon`` prints them. Real processes on loopback, as in flight:

- :func:`daemon_cpu`: CPU of a ``sinsd run`` process (utime + stime from /proc/<pid>/stat)
  while ``sinsd sim --pty`` feeds it 819.2 SPS over slcan from another process; the share of
  one core over consecutive windows after a warm-up.
- :func:`pose_latency`: epoch close -> a Zenoh subscriber (this process) holding the pose.
  This process is the bridge: it writes slcan frames on a pty in real time and notes when it
  wrote the first frame of each new epoch, the moment the daemon can close the previous one.
  The figure therefore includes the pty, decoding, the filter step and Zenoh.
- :func:`replay_speed`: wall time of ``sinsd replay LOG --speed max`` (Zenoh publishing as
  live) over a one-hour 819.2 SPS bridge log of the static scenario, cached at
  ``log_path`` and written by ``sinsd sim --out``'s own writer
  (:func:`sinsd.cli.sim.write_log`).

Each returns medians and spreads (min–max, IQR), not single timings. Recorded figures:
docs/daemon.md, "Measurements".
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC"):
        e.pop(k, None)
    return e


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(*, imu: str, kind: str, rate_hz: float, port: int, extra: str = "",
            model: str | None = None) -> str:
    """The benchmark daemon's config: ``model`` (default: nav, or paper for a filter that does
    not take the nav model's input)."""
    from sinsd.runtime.pipeline import takes_inputs

    if model is None:
        model = "nav" if takes_inputs(kind) else "paper"
    return f"""
[vehicle]
id = "bench"
{imu}
[gnss]
source = "config"
[filter]
model = "{model}"
kind = "{kind}"
rate_hz = {rate_hz}
on_overrun = "warn"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{port}"]
connect = []
[runtime]
status_line = false
{extra}
"""


def _slcan_imu(channel: str, interface: str = "sinsd_slcan") -> str:
    return (f'[imu]\nsource = "can"\n[imu.can]\ninterface = "{interface}"\n'
            f'channel = "{channel}"\n')


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process, s (fields 14 and 15 of /proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        stat = f.read()
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _summary(a: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(a, dtype=float)
    q25, q50, q75 = np.percentile(a, [25, 50, 75])
    return {"median": float(q50), "iqr": float(q75 - q25), "min": float(a.min()),
            "max": float(a.max()), "n": int(a.size)}


def _spawn(args: list[str], tmp: Path, name: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=_env(),
                            stdout=open(tmp / f"{name}.out", "w"),
                            stderr=open(tmp / f"{name}.err", "w"), stdin=subprocess.DEVNULL)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def daemon_cpu(*, kind: str = "sckf", warmup_s: float = 5.0, window_s: float = 5.0,
               windows: int = 6, rate_hz: float = 1.0, interface: str = "sinsd_slcan",
               model: str | None = None) -> dict[str, object]:
    """CPU share of one core (%) of the daemon ingesting 819.2 SPS over slcan
    (``interface``: ``sinsd_slcan``, the block-reading bus, or python-can's ``slcan``) with
    filter ``kind`` on ``model`` (None: the daemon's default for it)."""
    tmp = Path(tempfile.mkdtemp(prefix="sinsd-bench-cpu-"))
    total = warmup_s + window_s * windows + 10.0
    sim = _spawn(["-m", "sinsd.cli.sim", "--pty", "--scenario", "static", "--duration",
                  str(total)], tmp, "sim")
    d = None
    try:
        out = tmp / "sim.out"
        deadline = time.monotonic() + 30
        while not out.read_text().strip() and time.monotonic() < deadline:
            time.sleep(0.05)
        pty = out.read_text().split()[0]
        cfg = tmp / "daemon.toml"
        cfg.write_text(_config(imu=_slcan_imu(pty, interface), kind=kind, rate_hz=rate_hz,
                               port=_free_port(), model=model))
        d = _spawn(["-m", "sinsd.cli", "run", "--config", str(cfg)], tmp, "daemon")
        time.sleep(warmup_s + 3.0)  # imports, opening, the first epochs
        shares = []
        c0, t0 = _cpu_seconds(d.pid), time.monotonic()
        for _ in range(windows):
            time.sleep(window_s)
            c1, t1 = _cpu_seconds(d.pid), time.monotonic()
            shares.append(100.0 * (c1 - c0) / (t1 - t0))
            c0, t0 = c1, t1
        if d.poll() is not None:
            raise RuntimeError(f"daemon exited: {(tmp / 'daemon.err').read_text()[-2000:]}")
        return {"filter": kind, "model": model or "default", "interface": interface,
                "rate_hz": rate_hz, "sps": 819.2,
                "window_s": window_s,
                "cpu_percent": _summary(shares), "windows": shares}
    finally:
        if d is not None:
            _stop(d)
        _stop(sim)


def _slcan(cid: int, data: bytes) -> bytes:
    return b"t%03X%d%s\r" % (cid, len(data), data.hex().upper().encode())


def pose_latency(*, kind: str = "sckf", rate_hz: float = 5.0, duration_s: float = 40.0,
                 warmup_epochs: int = 5) -> dict[str, object]:
    """Epoch close (first frame of the next epoch written) -> pose received, ms."""
    import select
    import tty

    import zenoh

    from sinsd.config import ZenohConfig
    from sinsd.publish.zenoh_pub import session_config
    from sinsd.sim.bridge import SimBridge

    tmp = Path(tempfile.mkdtemp(prefix="sinsd-bench-lat-"))
    master, slave = os.openpty()
    tty.setraw(slave)
    pty = os.ttyname(slave)
    port = _free_port()
    cfg = tmp / "daemon.toml"
    cfg.write_text(_config(imu=_slcan_imu(pty), kind=kind, rate_hz=rate_hz, port=port))
    received: dict[int, float] = {}
    closed: dict[int, float] = {}

    def on_pose(sample) -> None:
        try:
            p = json.loads(bytes(sample.payload.to_bytes()))
            received[round(p["t"] * rate_hz)] = time.monotonic()
        except Exception as exc:
            print("pose callback:", exc, file=sys.stderr)

    session = zenoh.open(session_config(ZenohConfig(mode="peer", listen=[],
                                                    connect=[f"tcp/127.0.0.1:{port}"])))
    sub = session.declare_subscriber("sinsd/bench/pose", on_pose)
    d = _spawn(["-m", "sinsd.cli", "run", "--config", str(cfg)], tmp, "daemon")
    try:
        got = b""
        while b"O\r" not in got:  # the daemon's slcan opened the channel
            r, _, _ = select.select([master], [], [], 30)
            if not r:
                raise RuntimeError("daemon did not open the slcan channel")
            got += os.read(master, 1024)
        time.sleep(2.0)  # let the daemon open Zenoh; frames before that are not timed
        gen = SimBridge(scenario="static", seed=0)
        stop = threading.Event()

        def drain() -> None:
            while not stop.is_set():
                r, _, _ = select.select([master], [], [], 0.1)
                if r:
                    os.read(master, 4096)

        threading.Thread(target=drain, daemon=True).start()
        t0 = time.monotonic()
        next_close = 1
        while True:
            now = time.monotonic() - t0
            if now >= duration_s:
                break
            frames = gen.frames_until(now)
            chunks = []
            for t, cid, data in frames:
                if t * rate_hz >= next_close:  # first frame of epoch `next_close`
                    if chunks:
                        os.write(master, b"".join(chunks))
                        chunks = []
                    closed[next_close] = time.monotonic()
                    next_close += 1
                chunks.append(_slcan(cid, data))
            if chunks:
                os.write(master, b"".join(chunks))
            time.sleep(0.002)
        time.sleep(1.0)
        stop.set()
        lat = [1e3 * (received[k] - closed[k]) for k in sorted(closed)
               if k > warmup_epochs and k in received]
        if not lat:
            raise RuntimeError(f"no poses: {(tmp / 'daemon.err').read_text()[-2000:]}")
        a = np.asarray(lat)
        return {"filter": kind, "rate_hz": rate_hz, "latency_ms": _summary(a),
                "p99_ms": float(np.percentile(a, 99)), "epochs": len(closed),
                "missed": sum(1 for k in closed if k > warmup_epochs and k not in received)}
    finally:
        _stop(d)
        sub.undeclare()
        session.close()
        os.close(master)
        os.close(slave)


def replay_speed(*, log_path: str | Path = "/tmp/sinsd-bench/hour.blf",
                 duration_s: float = 3600.0, kind: str = "sckf", repeats: int = 3
                 ) -> dict[str, object]:
    """Wall time (s) of ``sinsd replay --speed max`` over a ``duration_s`` CAN log."""
    log = Path(log_path)
    tmp = Path(tempfile.mkdtemp(prefix="sinsd-bench-replay-"))
    if not log.exists():
        log.parent.mkdir(parents=True, exist_ok=True)
        from sinsd.cli.sim import write_log
        from sinsd.sensors import TABLE1
        from sinsd.sim.bridge import SimBridge

        t0 = time.monotonic()
        write_log(str(log), SimBridge(scenario="static", seed=0, sensor=TABLE1),
                  duration_s=duration_s)
        gen_s = time.monotonic() - t0
    else:
        gen_s = None
    walls, epochs = [], []
    for i in range(repeats):
        cfg = tmp / "daemon.toml"
        cfg.write_text(_config(imu=_slcan_imu("unused"), kind=kind, rate_hz=1.0,
                               port=_free_port()))
        est = tmp / f"est{i}.jsonl"
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "sinsd.cli", "replay", str(log), "--speed",
                        "max", "--config", str(cfg), "--estimates", str(est)], cwd=ROOT,
                       env=_env(), check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        walls.append(time.monotonic() - t0)
        epochs.append(sum(1 for _ in est.open()))
        est.unlink()
    return {"filter": kind, "log": str(log), "log_bytes": log.stat().st_size,
            "wall_s": _summary(walls), "epochs": epochs, "generate_s": gen_s,
            "speedup": float(np.median([e / w for e, w in zip(epochs, walls, strict=True)]))}
