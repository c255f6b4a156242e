"""The Monte Carlo study of the paper: ``sinsd study`` (method and outputs: docs/study.md).

Layout, from the inside out:

* ``config``   – :class:`StudyConfig`, read from the packaged ``sinsd/data/study/paper.toml``
  (paper/ours per value)
* ``runner``   – seeds, filter rows (``"<name>@<N>"`` for particle filters, ``"<row>/nav"`` on
  the nav model), one filter over one run with failure detection, the spawn-safe worker
  tasks (nav: every filter over a chunk of runs, sharing the runs' IMU epochs)
* ``bounds``   – batched over runs: direct-integration baseline, posterior CRB, observability;
  the nav model's CRB (covariance of the linearisation at the truth) and its aided CRB with
  GNSS fixes, with the bound's own linear estimator on a run
* ``aided``    – the GNSS-aided cases (aided, outage, align): runs with fixes through the
  runtime's fusion, worker tasks, the driver; ``aided_report`` – their statistics, plots and
  summary.md section
* ``engine``   – the Dask distributed engine: a local process cluster or ``--scheduler``
* ``study``    – runs in the parent, filters on the engine (bit-identical for any count)
* ``summary``  – RMSE with bootstrap intervals, NEES (total and per block), failures, pairs
* ``report``   – rmse.csv, plots, summary.md with interpretation computed from the numbers
* ``pipeline`` – configuration → all files; ``cli`` – the subcommand
* ``sweep_grid``, ``sweep_config``, ``sweep``, ``sweep_report``, ``sweep_gnss`` –
  ``sinsd sweep``: grid keys and cells, TOML, tasks with Parquet storage and resume, outputs,
  the GNSS keys' interface; ``sweep_bench`` – the engine's benchmarks (docs/sweep.md)

Usage::

    sinsd study --out DIR [--config FILE.toml] [--scenarios accel,circle]
                [--filters ekf,ukf,ckf,sckf] [--particles 100,1000] [--runs 100]
                [--duration 60] [--sensor table1|table2] [--seed S] [--workers 2]
                [--scheduler tcp://HOST:PORT] [--model paper,nav] [--nav-rate 100]
                [--nav-sample-kind mean|point]
                [--gnss aided,outage,align] [--gnss-runs N] [--gnss-trajectories ...]

The nav model's runs (IMU samples from the truth) are built by ``sinsd.sim.navrun``.
"""
