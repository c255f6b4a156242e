"""The Monte Carlo study of the paper: ``sinsd study`` (method and outputs: docs/study.md).

Layout, from the inside out:

* ``config``   – :class:`StudyConfig`, read from the packaged ``sinsd/data/study/paper.toml``
  (paper/ours per value)
* ``runner``   – seeds, filter rows (``"<name>@<N>"`` for particle filters), one filter over
  one run with failure detection, the spawn-safe worker task
* ``bounds``   – batched over runs: direct-integration baseline, posterior CRB, observability
* ``study``    – runs in the parent, filters in worker processes (bit-identical for any count)
* ``summary``  – RMSE with bootstrap intervals, NEES (total and per block), failures, pairs
* ``report``   – rmse.csv, plots, summary.md with interpretation computed from the numbers
* ``pipeline`` – configuration → all files; ``cli`` – the subcommand

Usage::

    sinsd study --out DIR [--config FILE.toml] [--scenarios accel,circle]
                [--filters ekf,ukf,ckf,sckf] [--particles 100,1000] [--runs 100]
                [--duration 60] [--sensor table1|table2] [--seed S] [--workers 2]
"""
