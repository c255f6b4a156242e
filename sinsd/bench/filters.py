"""``sinsd bench``: time one filter step (predict + update) on the 28-state model.

The workload is the circle scenario with Table-1 sensor errors: a filter is warmed up on the
first epochs of a run, then each of ``--steps`` steps is timed with ``time.perf_counter``
(a monotonic clock). Medians and p99 are reported, never single timings (2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

DEFAULT_FILTERS = "ekf,ukf,ckf,sckf"
WARMUP = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--filters", default=DEFAULT_FILTERS,
                   help=f"comma-separated filter names (default {DEFAULT_FILTERS})")
    p.add_argument("--steps", type=int, default=300, help="timed steps per filter (>= 200)")
    p.add_argument("--particles", default="",
                   help="particle counts for particle filters, e.g. 100,1000 (keys name@N; "
                        "default: the filter's registry default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--io", action="store_true",
                   help="also time the inputs and outputs: bridge frame decoding and MAVLink "
                        "parsing on one core, and Zenoh pose latency over loopback")
    p.add_argument("--no-filters", action="store_true", help="with --io: skip the filters")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--daemon", default="", metavar="WHAT",
                   help="benchmark the running daemon instead: comma-separated cpu, latency, "
                        "replay (see sinsd.bench.daemon); --filters' first name is used")
    p.add_argument("--replay-log", default="/tmp/sinsd-bench/hour.blf", metavar="FILE",
                   help="CAN log for --daemon replay (made by `sinsd sim --out` if missing)")
    p.add_argument("--replay-duration", type=float, default=3600.0, metavar="S",
                   help="length of the log to make for --daemon replay")


def machine_info() -> dict[str, object]:
    info: dict[str, object] = {"python": platform.python_version(), "numpy": np.__version__,
                               "cpus": os.cpu_count(), "platform": platform.platform()}
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = [(i.get("internal_api"), i.get("num_threads")) for i in threadpool_info()]
    except ImportError:
        pass
    return info


def time_filter(name: str, *, steps: int, particles: int | None, seed: int
                ) -> dict[str, float]:
    """Median, p99 and spread (IQR) of the step time in ms for one filter."""
    from sinsd.filters import make_filter
    from sinsd.models.paper import SinsModel
    from sinsd.sim.scenario import make_run

    model = SinsModel()
    rng = np.random.default_rng(seed)
    run = make_run(model, "circle", rng, duration_s=float(steps + WARMUP))
    try:
        f = make_filter(name, model, particles=particles)
    except ValueError as exc:
        raise SystemExit(f"sinsd bench: {exc}") from None
    b = f.initialize(run.x0, run.P0, rng=rng)
    b, _ = f.update(b, run.y[0], run.R, rng=rng)
    times = []
    for k in range(1, run.t.size):
        t0 = time.perf_counter()
        b, _ = f.step(b, 1.0, run.y[k], run.R, rng=rng)
        dt = time.perf_counter() - t0
        if k > WARMUP:
            times.append(dt * 1e3)
    a = np.asarray(times)
    q25, q50, q75, q99 = np.percentile(a, [25, 50, 75, 99])
    return {"median_ms": float(q50), "p99_ms": float(q99), "iqr_ms": float(q75 - q25),
            "steps": int(a.size)}


def run_daemon_benchmarks(args: argparse.Namespace) -> int:
    from sinsd.bench import daemon as bd

    kind = args.filters.split(",")[0].strip() if args.filters != DEFAULT_FILTERS else "sckf"
    out: dict[str, object] = {}
    for what in (w.strip() for w in args.daemon.split(",") if w.strip()):
        if what == "cpu":
            out["cpu"] = bd.daemon_cpu(kind=kind)
        elif what == "latency":
            out["latency"] = bd.pose_latency(kind=kind)
        elif what == "replay":
            out["replay"] = bd.replay_speed(log_path=args.replay_log,
                                            duration_s=args.replay_duration, kind=kind)
        else:
            raise SystemExit(f"sinsd bench: --daemon {what!r}; expected cpu, latency, replay")
    if args.json:
        print(json.dumps({"daemon": out, "machine": machine_info()}))
        return 0
    for what, r in out.items():
        key = {"cpu": "cpu_percent", "latency": "latency_ms", "replay": "wall_s"}[what]
        s = r[key]
        extra = f"  p99 {r['p99_ms']:.2f}" if what == "latency" else ""
        print(f"{what:<8} {key:<12} median {s['median']:8.2f}  IQR {s['iqr']:7.2f}  "
              f"min {s['min']:8.2f}  max {s['max']:8.2f}  n {s['n']}{extra}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.daemon:
        return run_daemon_benchmarks(args)
    if args.steps < 200:
        raise SystemExit("sinsd bench: --steps must be >= 200")
    io = run_io() if args.io else None
    if args.no_filters:
        if io is None:
            raise SystemExit("sinsd bench: --no-filters goes with --io")
        print(json.dumps({"io": io, "machine": machine_info()}) if args.json else format_io(io))
        return 0
    from sinsd.filters import filter_entry

    names = [n.strip() for n in args.filters.split(",") if n.strip()]
    counts = [int(c) for c in args.particles.split(",") if c.strip()] if args.particles else []
    results: dict[str, dict[str, float]] = {}
    for name in names:
        try:
            entry = filter_entry(name)
        except ValueError as exc:
            raise SystemExit(f"sinsd bench: {exc}") from None
        if entry.takes("particles"):
            for n in counts or [entry.default_particles]:
                results[f"{name}@{n}"] = time_filter(name, steps=args.steps, particles=n,
                                                     seed=args.seed)
        else:
            results[name] = time_filter(name, steps=args.steps, particles=None, seed=args.seed)
    if args.json:
        contract = {k: {"median_ms": r["median_ms"], "p99_ms": r["p99_ms"]}
                    for k, r in results.items()}
        out: dict[str, object] = {"filters": contract, "machine": machine_info()}
        if io is not None:
            out["io"] = io
        print(json.dumps(out))
    else:
        if io is not None:
            print(format_io(io))
        print(f"{'filter':<14}{'median ms':>11}{'p99 ms':>10}{'IQR ms':>10}")
        for key, r in results.items():
            print(f"{key:<14}{r['median_ms']:>11.3f}{r['p99_ms']:>10.3f}{r['iqr_ms']:>10.3f}")
    return 0


def run_io(*, frames: int = 200_000, messages: int = 50_000, latency_n: int = 1000,
           repeats: int = 5) -> dict[str, object]:
    """Input/output benchmarks: bridge decode and MAVLink parse rates (one core, medians over
    repeats), and epoch-close → subscriber latency of the pose over loopback Zenoh."""
    from sinsd.bench.io import bench_bridge_decode, bench_mavlink_parse
    from sinsd.bench.publish import measure_latency

    return {"bridge_decode": bench_bridge_decode(frames, repeats=repeats, with_cantools=False),
            "mavlink_parse": bench_mavlink_parse(messages, repeats=repeats),
            "zenoh_pose_latency": measure_latency(latency_n, rate_hz=100.0)}


def format_io(io: dict) -> str:
    b, m, z = io["bridge_decode"], io["mavlink_parse"], io["zenoh_pose_latency"]
    fb = b["frames_per_s"]
    lines = [f"bridge decode   {fb['median']:>10.0f} frames/s median "
             f"(min {fb['min']:.0f}, max {fb['max']:.0f}; target 100000)"]
    for key, val in m["messages_per_s"].items():
        lines.append(f"mavlink {key:<8}{val['median']:>10.0f} msg/s median "
                     f"(min {val['min']:.0f}, max {val['max']:.0f})")
    lines.append(f"zenoh latency   p50 {z['p50_ms']:.3f} ms, p99 {z['p99_ms']:.3f} ms, "
                 f"max {z['max_ms']:.3f} ms over {z['received']}/{z['n']} messages")
    return "\n".join(lines)
