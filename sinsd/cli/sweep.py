"""``sinsd sweep``: the study's filters over a grid of parameters on the Dask engine, with
a Parquet table of every run, resumable (docs/sweep.md). Heavy imports happen in :func:`run`."""

from __future__ import annotations

import argparse


def _csv(conv):
    def parse(text: str):
        items = [s.strip() for s in text.split(",") if s.strip()]
        if not items:
            raise argparse.ArgumentTypeError("empty list")
        return [conv(s) for s in items]
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (resumes a sweep "
                        "interrupted there)")
    parser.add_argument("--config", default=None, metavar="SWEEP.toml",
                        help="sweep TOML ([sweep], [[grid]], [[bound_grid]]; e.g. "
                             "config/study/paper_regime.toml)")
    parser.add_argument("--grid", action="append", default=None, metavar="KEY=V1,V2,...",
                        help="a swept key and its values (repeat for a product grid; "
                             "replaces the file's grids). Filter sets: ekf+sckf")
    parser.add_argument("--bound-grid", action="append", default=None,
                        metavar="KEY=V1,V2,...", help="as --grid, for cells that get only "
                        "the CRB")
    parser.add_argument("--study-config", default=None,
                        help="base study TOML (default: the packaged paper.toml)")
    parser.add_argument("--scenarios", type=_csv(str), default=None)
    parser.add_argument("--filters", type=_csv(str), default=None)
    parser.add_argument("--particles", type=_csv(int), default=None)
    parser.add_argument("--model", type=_csv(str), default=None, help="paper, nav")
    parser.add_argument("--runs", type=int, default=None, help="Monte Carlo runs per cell")
    parser.add_argument("--duration", type=float, default=None, help="seconds per run")
    parser.add_argument("--sensor", choices=("table1", "table2"), default=None)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--chunk", type=int, default=None, help="runs per task (default 50)")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes of the local Dask cluster (default: the cores)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="an existing Dask cluster (tcp://HOST:PORT, started with "
                             "`dask scheduler` / `dask worker`)")
    parser.add_argument("--dashboard", action="store_true",
                        help="local cluster: serve the Dask dashboard on 127.0.0.1")
    parser.add_argument("--fresh", action="store_true",
                        help="discard results stored in --out instead of resuming")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="no PNG plots")


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    t_start = time.perf_counter()
    from sinsd.study.sweep import make_plan, run_sweep
    from sinsd.study.sweep_config import build_spec
    from sinsd.study.sweep_grid import cli_grid

    try:
        if args.config is None and not args.grid:
            raise ValueError("give --grid KEY=V1,V2,... or --config SWEEP.toml")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if args.scheduler is not None:
            from sinsd.study.engine import validate_scheduler

            if args.workers is not None or args.dashboard:
                raise ValueError("--workers and --dashboard apply to the local cluster; an "
                                 "existing cluster (--scheduler) has its own workers and "
                                 "dashboard")

            validate_scheduler(args.scheduler)
        grids = [cli_grid(args.grid)] if args.grid else None
        bounds = [cli_grid(args.bound_grid)] if args.bound_grid else None
        opts = {"study_config": args.study_config, "scenarios": args.scenarios,
                "filters": args.filters, "particles": args.particles,
                "models": args.model, "runs": args.runs, "duration_s": args.duration,
                "sensor": args.sensor, "seed": args.seed, "chunk": args.chunk}
        spec = build_spec(args.config, grids=grids, bound_grids=bounds, options=opts)
        plan = make_plan(spec)
    except (ValueError, OSError) as e:
        print(f"sinsd sweep: {e}", file=sys.stderr)
        return 2
    n_runs = sum(len(r) for r in plan.rows) * spec.base.runs
    print(f"sinsd sweep: {len(plan.cells)} cells ({sum(c.bound_only for c in plan.cells)} "
          f"CRB only), {n_runs} filter runs; swept: {', '.join(plan.swept) or '-'}",
          file=sys.stderr)
    from sinsd.study.engine import Engine

    try:
        with Engine(args.scheduler, args.workers, dashboard=args.dashboard,
                    progress=None if not args.no_progress else False) as engine:
            info = engine.info()
            print(f"sinsd sweep: engine {info.scheduler}, {info.workers} workers"
                  + (f", dashboard {info.dashboard}" if info.dashboard else ""),
                  file=sys.stderr)
            doc = run_sweep(spec, args.out, engine=engine, fresh=args.fresh, plan=plan,
                            t_start=t_start, plots=not args.no_plots)
    except ValueError as e:
        print(f"sinsd sweep: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sinsd sweep: interrupted; finished tasks are in {args.out}/parts (run the "
              f"same command again to resume)", file=sys.stderr)
        return 130
    print(f"sinsd sweep: wrote {args.out} in {doc['wall_s']:.1f} s")
    return 0
