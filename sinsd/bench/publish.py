"""Zenoh latency micro-benchmark: epoch close -> subscriber receive, ms (``sinsd bench --io``).

One publishing session — the daemon's own :class:`~sinsd.publish.zenoh_pub.Publisher`, so
the figure includes its queue, the drain thread and the JSON serialisation — and one
subscribing session, both in this process, connected over TCP on 127.0.0.1 with scouting off.
The time of "epoch close" is taken just before ``publish()``; the receive time in the
subscriber's callback; both from the same monotonic clock. Both sessions share one
interpreter (and its GIL), so the figure is if anything pessimistic for a subscriber in
another process.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import numpy as np

from sinsd.config import ZenohConfig
from sinsd.publish.payloads import Pose
from sinsd.publish.zenoh_pub import Publisher, open_session


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pose(epoch: int) -> Pose:
    return Pose(t=float(epoch), epoch=epoch, filter="bench",
                position_ned_m=[12.345678, -3.210987, 0.456789],
                position_sigma_m=[3.1, 3.1, 5.2], lat_deg=56.470012345, lon_deg=84.950098765,
                alt_m=150.1234, velocity_ned_mps=[6.6667, 0.0123, -0.0011],
                velocity_sigma_mps=[0.1012, 0.1013, 0.1021],
                quaternion=[0.9990482, 0.0012, -0.0021, 0.0436194],
                euler_deg=[0.137, -0.241, 5.0], valid=True)


def measure_latency(n: int = 1000, *, rate_hz: float = 100.0, warmup: int = 20,
                    port: int | None = None, prefix: str = "sinsd/bench",
                    timeout_s: float = 10.0) -> dict[str, Any]:
    """Publish ``n`` pose payloads at ``rate_hz`` and time each to its reception.

    Args:
        n: payloads measured (after ``warmup`` unmeasured ones, sent once the link is up).
        rate_hz: publishing rate (the daemon publishes 4 payloads per epoch at 1 Hz; a higher
            rate gives more samples per second of benchmark).
        port: loopback TCP port of the publisher (default: a free one).
        timeout_s: how long to wait for the link and for the last payloads.

    Returns:
        ``n``, ``received``, ``lost``, ``dropped`` (by the publisher's queue), ``rate_hz``,
        and latency statistics in ms: ``p50_ms``, ``p99_ms``, ``max_ms``, ``mean_ms``
        (NaN if nothing arrived).
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    port = _free_port() if port is None else port
    endpoint = f"tcp/127.0.0.1:{port}"
    received: dict[int, int] = {}  # epoch -> receive time, ns
    lock = threading.Lock()
    pub = Publisher.open(ZenohConfig(listen=[endpoint], connect=[]), prefix=prefix,
                         version="bench")
    sub_session = open_session(ZenohConfig(listen=[], connect=[endpoint]))
    sent: dict[int, int] = {}
    try:
        sub_session.declare_subscriber(f"{prefix}/pose", lambda s: _on_pose(s, received, lock))
        deadline = time.monotonic() + timeout_s
        probe = 10_000_000  # epochs outside the measured range
        while True:  # wait until the link is up: a probe payload comes back
            pub.publish(_pose(probe))
            time.sleep(0.01)
            with lock:
                if probe in received:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"no link to the subscriber on {endpoint} in {timeout_s} s")
            probe += 1
        for w in range(warmup):
            pub.publish(_pose(20_000_000 + w))
            time.sleep(1.0 / rate_hz)
        period_ns = int(1e9 / rate_hz)
        next_ns = time.monotonic_ns()
        for epoch in range(n):
            payload = _pose(epoch)  # built before "epoch close": the filter's own work
            now = time.monotonic_ns()
            if now < next_ns:
                time.sleep((next_ns - now) / 1e9)
            sent[epoch] = time.monotonic_ns()
            pub.publish(payload)
            next_ns += period_ns
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with lock:
                if all(k in received for k in range(max(0, n - 5), n)):
                    break
            time.sleep(0.005)
        time.sleep(0.05)  # stragglers
    finally:
        stats = pub.close()
        sub_session.close()
    with lock:
        lat = np.array([(received[k] - sent[k]) / 1e6 for k in sent if k in received])
    nan = float("nan")
    return {
        "n": n, "received": int(lat.size), "lost": n - int(lat.size),
        "dropped": stats.dropped, "rate_hz": rate_hz,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else nan,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else nan,
        "max_ms": float(lat.max()) if lat.size else nan,
        "mean_ms": float(lat.mean()) if lat.size else nan,
    }


def _on_pose(sample: Any, received: dict[int, int], lock: threading.Lock) -> None:
    now = time.monotonic_ns()
    data = sample.payload.to_bytes()
    # '"epoch":123,' — find it without a full JSON parse on the Zenoh thread.
    i = data.find(b'"epoch":') + 8
    j = data.find(b",", i)
    try:
        epoch = int(data[i:j])
    except ValueError:
        return
    with lock:
        received.setdefault(epoch, now)


def format_latency(result: dict[str, Any]) -> str:
    """One line for a terminal: ``zenoh latency: p50 0.21 ms, p99 0.60 ms, ...``."""
    return (f"zenoh latency (epoch close -> subscriber, {result['n']} msgs at "
            f"{result['rate_hz']:g} Hz): p50 {result['p50_ms']:.3f} ms, p99 "
            f"{result['p99_ms']:.3f} ms, max {result['max_ms']:.3f} ms, "
            f"lost {result['lost']}, dropped {result['dropped']}")
