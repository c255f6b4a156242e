"""``sinsd study``: the paper's Monte Carlo comparison with intervals, NEES, the CRB and
plots (method and outputs: docs/study.md). Heavy imports happen inside :func:`run`."""

from __future__ import annotations

import argparse


def _csv(conv):
    def parse(text: str):
        items = [s.strip() for s in text.split(",") if s.strip()]
        if not items:
            raise argparse.ArgumentTypeError("empty list")
        return tuple(conv(s) for s in items)
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None,
                        help="study TOML (default: the packaged sinsd/data/study/paper.toml)")
    parser.add_argument("--scenarios", type=_csv(str), default=None,
                        help="comma list, e.g. accel,circle; 'none' runs only the GNSS cases")
    parser.add_argument("--filters", type=_csv(str), default=None,
                        help="comma list of registered filters (default: the config's)")
    parser.add_argument("--particles", type=_csv(int), default=None,
                        help="N[,N...] for filters that take particles: rows '<name>@<N>'")
    parser.add_argument("--model", type=_csv(str), default=None,
                        help="comma list of models: paper (the paper's 1-Hz data model, the "
                             "default: the reproduction), nav (the IMU as the input at the "
                             "sensor's rate; rows '<filter>/nav'); a filter that cannot "
                             "take its input is skipped with the reason")
    parser.add_argument("--nav-rate", type=float, default=None,
                        help="nav model: IMU sample rate, Hz (default: the config's, 100)")
    parser.add_argument("--nav-sample-kind", choices=("mean", "point"), default=None,
                        help="nav model: samples as interval means (default) or points")
    parser.add_argument("--gnss", type=_csv(str), default=None,
                        help="GNSS-aided cases, comma list of aided, outage, "
                             "align (default: the config's, none); 'none' for none")
    parser.add_argument("--gnss-trajectories", type=_csv(str), default=None,
                        help="trajectories of the GNSS cases (default: circle,copter,car)")
    parser.add_argument("--gnss-models", type=_csv(str), default=None,
                        help="models of the GNSS cases' rows, comma list of nav, paper "
                             "(default: the config's, both; paper rows '<filter>/paper')")
    parser.add_argument("--gnss-runs", type=int, default=None,
                        help="runs per GNSS case and trajectory (default: --runs)")
    parser.add_argument("--runs", type=int, default=None, help="Monte Carlo runs")
    parser.add_argument("--duration", type=float, default=None, help="seconds per run")
    parser.add_argument("--sensor", choices=("table1", "table2"), default=None,
                        help="sensor table of the paper (table1: simulation)")
    parser.add_argument("--seed", type=int, default=None, help="master seed")
    parser.add_argument("--workers", type=int, default=2,
                        help="worker processes of the local Dask cluster (>= 1)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on an existing Dask cluster (tcp://HOST:PORT, started with "
                             "`dask scheduler` and `dask worker`) instead of a local one")
    parser.add_argument("--out", required=True, help="output directory")


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    t_start = time.perf_counter()
    # numpy's BLAS pools are sized at its import: here, not while the engine's start below
    # has the workers' one-thread variables set in this process's environment.
    import numpy  # noqa: F401

    from sinsd.study.engine import STUDY_PRELOAD, Engine

    if args.runs is not None and args.runs < 2:  # before a cluster is started for nothing
        print("sinsd study: --runs must be >= 2", file=sys.stderr)
        return 2
    # The cluster starts first, in the background, while the config is read, the study's
    # modules are imported and the runs are drawn.
    try:
        engine = Engine(args.scheduler, args.workers, preload=STUDY_PRELOAD)
    except ValueError as e:
        print(f"sinsd study: {e}", file=sys.stderr)
        return 2
    engine.start_in_background()
    try:
        return _study(args, engine, t_start)
    finally:
        engine.close()


def _study(args: argparse.Namespace, engine, t_start: float) -> int:
    """The command's body once its engine is starting."""
    import dataclasses
    import sys

    from sinsd.study.config import load_config

    config = load_config(args.config)
    over = {"scenarios": args.scenarios, "runs": args.runs, "duration_s": args.duration,
            "sensor": args.sensor, "seed": args.seed, "models": args.model,
            "nav_rate_hz": args.nav_rate, "nav_sample_kind": args.nav_sample_kind}
    if args.filters is not None:
        over["filters"] = args.filters
    if args.scenarios == ("none",):
        over["scenarios"] = ()
    try:
        gover = {"cases": None if args.gnss is None else
                 (() if args.gnss == ("none",) else args.gnss),
                 "trajectories": args.gnss_trajectories, "runs": args.gnss_runs,
                 "models": args.gnss_models}
        gover = {k: v for k, v in gover.items() if v is not None}
        if gover:
            over["gnss"] = dataclasses.replace(config.gnss, **gover)
        config = dataclasses.replace(config, **{k: v for k, v in over.items()
                                                if v is not None})
    except ValueError as e:
        print(f"sinsd study: {e}", file=sys.stderr)
        return 2
    if config.runs < 2:
        print("sinsd study: --runs must be >= 2", file=sys.stderr)
        return 2
    try:
        from sinsd.study.pipeline import run_pipeline

        summary = run_pipeline(config, args.out, workers=args.workers,
                               particles=args.particles, t_start=t_start,
                               scheduler=args.scheduler, engine=engine)
    except ValueError as e:
        print(f"sinsd study: {e}", file=sys.stderr)
        return 2
    print(f"sinsd study: wrote {args.out} in {summary['wall_s']:.1f} s")
    for case, trajs in summary.get("gnss", {}).items():
        for traj, c in trajs.items():
            for label, row in c["rows"].items():
                keys = ("hrmse_second_half_m", "crb_ratio_second_half", "anees_second_half")
                vals = "  ".join(f"{k} {row[k]:.3f}" for k in keys if row.get(k) is not None)
                print(f"  gnss {case:6s} {traj:7s} {label:11s} {vals}")
    for name, s in summary["scenarios"].items():
        for label, row in s["filters"].items():
            ci = row["ci95_m"]
            if row["rmse_final_m"] is None:
                alls = row.get("rmse_60s_all_m")
                body = ("RMSE         — (every run failed"
                        + (f"; all runs {alls:.1f} m)" if alls is not None else ")"))
            else:
                body = f"RMSE {row['rmse_final_m']:9.1f} m [{ci[0]:.1f}, {ci[1]:.1f}]"
            print(f"  {name:7s} {label:10s} {body}  failures {row['failures']}")
        if "crb_60s_m" in s:
            print(f"  {name:7s} {'CRB':10s}      {s['crb_60s_m']:9.1f} m   observability "
                  f"rank {s['observability_rank']}")
        if "nav" in s:
            print(f"  {name:7s} {'CRB/nav':10s}      {s['nav']['crb_60s_m']:9.1f} m")
            for label, why in s["nav"]["skipped_rows"].items():
                print(f"  {name:7s} {label:10s} skipped: {why}")
    return 0
