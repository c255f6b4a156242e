"""The Zenoh latency benchmark runs and accounts for every message (no timing asserted)."""

from __future__ import annotations

import math

import pytest

from sinsd.bench.publish import format_latency, measure_latency


def test_measure_latency_small_run() -> None:
    r = measure_latency(40, rate_hz=50.0, warmup=5)
    assert set(r) >= {"n", "received", "lost", "dropped", "p50_ms", "p99_ms", "max_ms",
                      "mean_ms", "rate_hz"}
    assert r["n"] == 40 and r["received"] + r["lost"] == 40
    # Loopback at 50 Hz: the publisher drops rather than blocks, so on a loaded 2-core
    # machine a message can go; most must arrive, and every loss is accounted for above.
    assert r["received"] >= 36
    assert 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert math.isfinite(r["mean_ms"])
    assert "p99" in format_latency(r)


def test_measure_latency_rejects_n0() -> None:
    with pytest.raises(ValueError):
        measure_latency(0)
