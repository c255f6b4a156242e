"""The filter bench times both models in one interleaved run and reports the nav model's
pre-integration and its step given the increments beside its full step; the nav model's own
bench is reachable from it."""

from __future__ import annotations

import pytest

from sinsd.bench.filters import format_nav, time_filters
from sinsd.bench.nav import bench_nav


def test_paper_and_nav_are_timed_in_one_run():
    got = time_filters("ekf", steps=3, particles=None, seed=0, models=("paper", "nav"))
    assert set(got) == {"paper", "nav"}
    for r in got.values():
        assert r["steps"] == 3 and 0.0 < r["median_ms"] <= r["p99_ms"]
    assert "preint_median_ms" not in got["paper"] and "given_median_ms" not in got["paper"]
    assert 0.0 < got["nav"]["preint_median_ms"]
    assert 0.0 < got["nav"]["given_median_ms"]


def test_an_unknown_model_is_a_clear_error():
    with pytest.raises(SystemExit, match="expected one of: paper, nav"):
        time_filters("ekf", steps=1, particles=None, seed=0, models=("navv",))


def test_nav_bench_reports_every_timing():
    r = bench_nav(rate_hz=200.0, repeats=3)
    assert {"preintegrate", "nav_propagate", "nav_jacobian", "paper_propagate"} <= set(r)
    assert all(0.0 < v["p10_ms"] <= v["median_ms"] <= v["p90_ms"] for v in r.values())
    assert "preintegrate" in format_nav(r)


def test_the_cpu_clock_times_the_same_steps_and_a_bad_clock_is_refused():
    got = time_filters("ekf", steps=2, particles=None, seed=0, models=("nav",), clock="cpu")
    assert got["nav"]["steps"] == 2 and 0.0 < got["nav"]["given_median_ms"]
    with pytest.raises(SystemExit, match="expected one of: cpu, wall"):
        time_filters("ekf", steps=1, particles=None, seed=0, models=("nav",), clock="gpu")
