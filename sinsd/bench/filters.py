"""``sinsd bench``: time one filter step per model (``--model paper,nav``).

The workload is the circle scenario with Table-1 sensor errors: a filter is warmed up on the
first epochs of a run, then each of ``--steps`` steps is timed with ``time.perf_counter``
(a monotonic clock; ``--clock cpu``: ``time.thread_time``, the CPU time of the timing
thread, which leaves out the time the process waits for a core on a loaded machine).
Medians, p99 and IQR are reported, never single timings (2-core machine).

``paper``: the 28-state model, one step = predict + update with the epoch's mean IMU reading.
``nav``: the navigation model on 1-s epochs of 819.2-SPS readings; it has no observation, so
one step = predict, and the step time *includes* the epoch's pre-integration (each epoch
arrives fresh, as in the daemon): this full step is the one the nav/paper ratio compares.
Beside it are reported the pre-integration alone, timed on a copy of each epoch
(``preint``), and the same step repeated from the same belief once the epoch's increments
are cached (``given``, the step's cost net of the pre-integration). With both models the
two runs' steps are interleaved (one step of each in turn, so both see the same machine
load) and the nav/paper ratios of each filter's medians are printed (``nav/paper`` of the
full step, ``given/paper`` of the step given the increments). ``--nav`` adds the nav model's own
benchmark (:func:`sinsd.bench.nav.bench_nav`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable, Iterator

import numpy as np

DEFAULT_FILTERS = "ekf,ukf,ckf,sckf"
WARMUP = 20
MODELS = ("paper", "nav")
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.thread_time}
NAV_RATE_HZ = 819.2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--filters", default=DEFAULT_FILTERS,
                   help=f"comma-separated filter names (default {DEFAULT_FILTERS})")
    p.add_argument("--steps", type=int, default=300, help="timed steps per filter (>= 200)")
    p.add_argument("--particles", default="",
                   help="particle counts for particle filters, e.g. 100,1000 (keys name@N; "
                        "default: the filter's registry default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", default="paper",
                   help="comma-separated models to time each filter on: paper, nav "
                        "(default paper; with both, the nav/paper ratio is printed)")
    p.add_argument("--clock", default="wall", choices=sorted(CLOCKS),
                   help="step timer: wall (time.perf_counter, default) or cpu "
                        "(time.thread_time: the thread's CPU time, for a loaded machine)")
    p.add_argument("--nav", action="store_true",
                   help="also time the nav model itself: pre-integration of one 819.2-SPS "
                        "epoch, propagation, Jacobian and noise factor vs the paper model's")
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
    from sinsd.models import kernels

    info: dict[str, object] = {"python": platform.python_version(), "numpy": np.__version__,
                               "cpus": os.cpu_count(), "platform": platform.platform(),
                               "nav_kernels": kernels.BACKEND}
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = [(i.get("internal_api"), i.get("num_threads")) for i in threadpool_info()]
    except ImportError:
        pass
    return info


def _summary(times: list[float]) -> dict[str, float]:
    a = np.asarray(times)
    q25, q50, q75, q99 = np.percentile(a, [25, 50, 75, 99])
    return {"median_ms": float(q50), "p99_ms": float(q99), "iqr_ms": float(q75 - q25),
            "steps": int(a.size)}


def time_filter(name: str, *, steps: int, particles: int | None, seed: int,
                model: str = "paper", clock: str = "wall") -> dict[str, float]:
    """Median, p99 and spread (IQR) of the step time in ms for one filter on ``model``
    (module docstring); for ``nav`` also ``preint_*`` and ``given_*`` (median, IQR)."""
    return time_filters(name, steps=steps, particles=particles, seed=seed, models=(model,),
                        clock=clock)[model]


def time_filters(name: str, *, steps: int, particles: int | None, seed: int,
                 models: tuple[str, ...], clock: str = "wall"
                 ) -> dict[str, dict[str, float]]:
    """:func:`time_filter` for each of ``models``, their steps interleaved (one step of each
    model in turn), so the models see the same machine load and their ratio is fair;
    ``clock`` one of :data:`CLOCKS`."""
    for m in models:
        if m not in MODELS:
            raise SystemExit(f"sinsd bench: --model {m!r}; expected one of: "
                             + ", ".join(MODELS))
    if clock not in CLOCKS:
        raise SystemExit(f"sinsd bench: --clock {clock!r}; expected one of: "
                         + ", ".join(sorted(CLOCKS)))
    now = CLOCKS[clock]
    runners = {m: (_paper_steps if m == "paper" else _nav_steps)(
        name, steps=steps, particles=particles, seed=seed, now=now) for m in models}
    times: dict[str, list[tuple[float, float | None, float | None]]] = {m: [] for m in models}
    for k in range(steps + WARMUP):
        for m in models:
            t = next(runners[m])
            if k >= WARMUP:
                times[m].append(t)
    out: dict[str, dict[str, float]] = {}
    for m, ts in times.items():
        out[m] = _summary([t for t, _, _ in ts])
        for key, i in (("preint", 1), ("given", 2)):
            got = [r[i] for r in ts if r[i] is not None]
            if got:
                s = _summary(got)
                out[m][f"{key}_median_ms"], out[m][f"{key}_iqr_ms"] = s["median_ms"], s["iqr_ms"]
    return out


def _make(name: str, model: object, particles: int | None) -> object:
    from sinsd.filters import make_filter

    try:
        return make_filter(name, model, particles=particles)  # type: ignore[arg-type]
    except ValueError as exc:
        raise SystemExit(f"sinsd bench: {exc}") from None


def _paper_steps(name: str, *, steps: int, particles: int | None, seed: int,
                 now: Callable[[], float] = time.perf_counter
                 ) -> Iterator[tuple[float, None, None]]:
    """Yields (step ms, None, None) for each step of ``name`` on the paper model."""
    from sinsd.models.paper import SinsModel
    from sinsd.sim.scenario import make_run

    model = SinsModel()
    rng = np.random.default_rng(seed)
    run = make_run(model, "circle", rng, duration_s=float(steps + WARMUP + 1))
    f = _make(name, model, particles)
    b = f.initialize(run.x0, run.P0, rng=rng)  # type: ignore[attr-defined]
    b, _ = f.update(b, run.y[0], run.R, rng=rng)  # type: ignore[attr-defined]
    for k in range(1, run.t.size):
        t0 = now()
        b, _ = f.step(b, 1.0, run.y[k], run.R, rng=rng)  # type: ignore[attr-defined]
        yield (now() - t0) * 1e3, None, None


def nav_workload(seconds: int, seed: int, rate_hz: float = NAV_RATE_HZ):
    """(model, x0, P0, epochs): the circle scenario's readings at ``rate_hz`` with Table-1
    errors and noise, cut into 1-s epochs, and the nav model's initial belief at the truth."""
    from sinsd.models.nav import NavModel, NavParams, split_epochs
    from sinsd.sim.imu import draw_errors, simulate_readings
    from sinsd.sim.truth import trajectory

    model = NavModel(NavParams(sample_rate_hz=rate_hz))
    rng = np.random.default_rng(seed)
    truth = trajectory("circle", np.arange(round(seconds * rate_hz) + 1) / rate_hz)
    sensor = model.params.sensor
    imu = simulate_readings(truth, draw_errors(sensor, rng), sensor, rng, drift=False)
    epochs = split_epochs(truth.t, imu.gyro, imu.accel, t0=0.0)
    x0, P0 = model.initial_belief(r_ned=truth.r_ned[0], v_ned=truth.v_ned[0], q=truth.q[0],
                                  pos_sd=3.0, vel_sd=0.1, att_sd_rad=0.02)
    return model, x0, P0, epochs


def _nav_steps(name: str, *, steps: int, particles: int | None, seed: int,
               now: Callable[[], float] = time.perf_counter
               ) -> Iterator[tuple[float, float, float]]:
    """Yields (step ms including the epoch's pre-integration, pre-integration ms alone on a
    copy of the epoch, step ms given the increments: the same step again from the same
    belief, the epoch's increments cached) for each step of ``name`` on the nav model."""
    from sinsd.models.nav import ImuEpoch

    model, x0, P0, epochs = nav_workload(steps + WARMUP + 1, seed)
    rng = np.random.default_rng(seed)
    f = _make(name, model, particles)
    b = f.initialize(x0, P0, rng=rng)  # type: ignore[attr-defined]
    y0, R0 = np.zeros(0), np.zeros((0, 0))
    for u in epochs:
        copy = ImuEpoch(u.t, u.gyro, u.accel, u.t0, u.gyro0, u.accel0)
        x_lin = model._lin_point(f.mean_cov(b)[0])  # type: ignore[attr-defined]
        t0 = now()
        model.increments(copy, x_lin)
        t1 = now()
        nb, _ = f.step(b, u.duration, y0, R0, u=u, rng=rng)  # type: ignore[attr-defined]
        t2 = now()
        f.step(b, u.duration, y0, R0, u=u, rng=rng)  # type: ignore[attr-defined]
        t3 = now()
        b = nb
        yield (t2 - t1) * 1e3, (t1 - t0) * 1e3, (t3 - t2) * 1e3


def run_daemon_benchmarks(args: argparse.Namespace) -> int:
    from sinsd.bench import daemon as bd

    kind = args.filters.split(",")[0].strip() if args.filters != DEFAULT_FILTERS else "sckf"
    out: dict[str, object] = {}
    for what in (w.strip() for w in args.daemon.split(",") if w.strip()):
        if what == "cpu":
            models = [m.strip() for m in args.model.split(",") if m.strip()]
            if len(models) == 1:
                out["cpu"] = bd.daemon_cpu(kind=kind, model=models[0])
            else:  # one after the other, so the ratio is of the same machine and load
                for m in models:
                    out[f"cpu/{m}"] = bd.daemon_cpu(kind=kind, model=m)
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
        key = {"cpu": "cpu_percent", "latency": "latency_ms",
               "replay": "wall_s"}[what.split("/")[0]]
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
    models = [m.strip() for m in args.model.split(",") if m.strip()]
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        raise SystemExit(f"sinsd bench: --model {args.model!r}; expected a comma-separated "
                         "list of: " + ", ".join(MODELS))
    counts = [int(c) for c in args.particles.split(",") if c.strip()] if args.particles else []
    results: dict[str, dict[str, dict[str, float]]] = {m: {} for m in models}
    for name in names:
        try:
            entry = filter_entry(name)
        except ValueError as exc:
            raise SystemExit(f"sinsd bench: {exc}") from None
        runs = ([(f"{name}@{n}", n) for n in counts or [entry.default_particles]]
                if entry.takes("particles") else [(name, None)])
        for key, n in runs:
            got = time_filters(name, steps=args.steps, particles=n, seed=args.seed,
                               models=tuple(models), clock=args.clock)
            for m in models:
                results[m][key] = got[m]
    both = {"paper", "nav"} <= set(models)
    ratios = ({k: results["nav"][k]["median_ms"] / results["paper"][k]["median_ms"]
               for k in results["paper"]} if both else {})
    given = ({k: results["nav"][k]["given_median_ms"] / results["paper"][k]["median_ms"]
              for k in results["paper"]} if both else {})
    nav = None
    if args.nav:
        from sinsd.bench.nav import bench_nav

        nav = bench_nav(clock=CLOCKS[args.clock])
    if args.json:
        out: dict[str, object] = {}
        if "paper" in results:
            out["filters"] = {k: {"median_ms": r["median_ms"], "p99_ms": r["p99_ms"]}
                              for k, r in results["paper"].items()}
        if models != ["paper"]:  # the paper-only output keeps its contract
            out["models"] = results
        if ratios:
            out["ratio_nav_paper"] = ratios
            out["ratio_nav_given_paper"] = given
        if nav is not None:
            out["nav"] = nav
        out["clock"] = args.clock
        out["machine"] = machine_info()
        if io is not None:
            out["io"] = io
        print(json.dumps(out))
    else:
        if io is not None:
            print(format_io(io))
        print(f"{'filter':<14}{'model':<7}{'median ms':>11}{'p99 ms':>10}{'IQR ms':>10}"
              f"{'preint ms':>11}{'given ms':>10}{'nav/paper':>11}{'given/paper':>13}")
        for key in results[models[0]]:
            for m in models:
                r = results[m][key]
                pre = f"{r['preint_median_ms']:>11.3f}" if "preint_median_ms" in r else " " * 11
                giv = f"{r['given_median_ms']:>10.3f}" if "given_median_ms" in r else " " * 10
                ratio = (f"{ratios[key]:>11.2f}{given[key]:>13.2f}"
                         if m == "nav" and key in ratios else "")
                print(f"{key:<14}{m:<7}{r['median_ms']:>11.3f}{r['p99_ms']:>10.3f}"
                      f"{r['iqr_ms']:>10.3f}{pre}{giv}{ratio}")
        if nav is not None:
            print(format_nav(nav))
        if "nav" in models or nav is not None:
            from sinsd.models import kernels

            print(f"nav model kernels: {kernels.BACKEND} (SINSD_KERNELS)")
    return 0


def format_nav(nav: dict[str, dict[str, float]]) -> str:
    """The nav model's benchmark as lines: median and 10–90 % spread (ms)."""
    lines = [f"{'nav model':<18}{'median ms':>11}{'p10 ms':>10}{'p90 ms':>10}"]
    for key, r in nav.items():
        lines.append(f"{key:<18}{r['median_ms']:>11.3f}{r['p10_ms']:>10.3f}{r['p90_ms']:>10.3f}")
    return "\n".join(lines)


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
