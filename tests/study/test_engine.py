"""The Dask engine: a sweep gives the same numbers, bit for bit, on a local cluster of one
worker process and on a scheduler and two workers started as separate processes on TCP
loopback (the study's own 1-vs-2-worker check is in test_pipeline.py)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sinsd.cli import main
from sinsd.study.engine import Engine, validate_scheduler
from sinsd.study.sweep import TIMING_COLUMNS, run_sweep

SMALL = ["--grid", "gyro_bias_sd=1e-4,1e-3", "--grid", "scenario=accel", "--filters", "ekf",
         "--runs", "4", "--duration", "4", "--seed", "11", "--chunk", "1", "--no-progress"]


def _numbers(path: Path) -> dict:
    import pyarrow.parquet as pq

    t = pq.read_table(path / "runs.parquet")
    return {k: t.column(k).to_pylist() for k in t.column_names if k not in TIMING_COLUMNS}


def _spawn(args: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen:
    env = dict(env, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM the process group (a worker's nanny and its worker), SIGKILL if it lingers."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)


@pytest.fixture
def cluster(tmp_path, subprocess_env):
    """A ``dask scheduler`` on 127.0.0.1 (free port) and a function starting workers on it;
    every process is stopped at the end, whatever happens."""
    procs: list[subprocess.Popen] = []
    sched_file = tmp_path / "scheduler.json"
    try:
        procs.append(_spawn(["distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                             "--port", "0", "--no-dashboard", "--dashboard-address",
                             "127.0.0.1:0", "--scheduler-file",
                             str(sched_file)], tmp_path / "scheduler.log", subprocess_env))
        deadline = time.monotonic() + 30
        address = None
        while address is None:  # the file appears before its content does
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "scheduler did not start"
            time.sleep(0.05)
            with contextlib.suppress(OSError, ValueError, KeyError):
                address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")

        def add_worker(name: str) -> None:
            # No nanny: the worker is the process itself (one interpreter less to start).
            procs.append(_spawn(["distributed.cli.dask_worker", address, "--nthreads", "1",
                                 "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                                 "--name", name], tmp_path / f"{name}.log", subprocess_env))

        yield address, add_worker
    finally:
        for p in reversed(procs):
            _stop(p)


@pytest.mark.slow
def test_local_and_scheduler_processes_give_identical_tables(cluster, tmp_path):
    """The same sweep through ``--scheduler`` on a separate scheduler with two worker
    processes, and on a local cluster of one worker (both started at once)."""
    address, add_worker = cluster
    add_worker("w1")
    add_worker("w2")
    with Engine(workers=1, progress=False) as local:
        from sinsd.study.sweep import make_plan
        from sinsd.study.sweep_config import build_spec

        spec = build_spec(None, grids=[{"gyro_bias_sd": [1e-4, 1e-3], "scenario": ["accel"]}],
                          options={"filters": ["ekf"], "runs": 4, "duration_s": 4.0,
                                   "seed": 11, "chunk": 1})
        one = run_sweep(spec, tmp_path / "one", engine=local, plan=make_plan(spec),
                        plots=False)
    assert one["engine"]["scheduler"] == "local" and one["engine"]["workers"] == 1
    with Engine(address, progress=False) as remote:  # wait until both workers joined
        remote.client.wait_for_workers(2, timeout=60)
    assert main(["sweep", "--out", str(tmp_path / "two"), "--scheduler", address,
                 "--no-plots", *SMALL]) == 0
    two = json.loads((tmp_path / "two" / "sweep.json").read_text())
    assert two["engine"]["scheduler"] == address and two["engine"]["workers"] == 2
    ref = _numbers(tmp_path / "one")
    assert len(ref["run"]) == 8
    assert _numbers(tmp_path / "two") == ref
    assert [c["crb_m"] for c in one["cells"]] == [c["crb_m"] for c in two["cells"]]


def test_scheduler_address_is_checked():
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        validate_scheduler("10.0.0.5:8786")
    with pytest.raises(ValueError, match="allowed: tcp"):
        validate_scheduler("http://10.0.0.5:8786")


def _square(x: int) -> int:
    return x * x


def test_results_arrive_on_the_engine_that_ran_them_whatever_client_came_after():
    """Two engines in one process: results submitted on the first are collected while the
    second, started after it (the process's default client), has its event loop busy. The
    first engine's results do not wait for the other's loop."""
    import threading

    with Engine(workers=1, progress=False) as first, \
            Engine(workers=1, progress=False) as second:
        release = threading.Event()
        second.client.loop.add_callback(release.wait, 30.0)  # blocks the second's loop
        try:
            done = first.run(_square, [(i,) for i in range(6)], total=6,
                             units=lambda t, r: 1, args=lambda t: t)
            got: dict[int, int] = {}
            consumer = threading.Thread(target=lambda: got.update(
                {t[0]: r for t, r in done}), daemon=True)
            consumer.start()
            consumer.join(15)
            assert not consumer.is_alive(), "the results waited for another engine's loop"
        finally:
            release.set()
    assert got == {i: i * i for i in range(6)}


def _blas_env(_: int) -> dict[str, str]:
    return {k: os.environ.get(k, "") for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


def test_background_start_then_work_then_close():
    """An engine started in the background answers once it is up (scatter and run wait for
    the start; entering it after that waits too and does not start a second cluster), its
    forked workers have one BLAS thread, and close() leaves it stopped. A start that fails
    (nothing listens at the address) hands its error to the first call that needs the
    cluster, and close() after it does not raise."""
    eng = Engine(workers=1, progress=False)
    fut = eng.start_in_background()
    try:
        assert eng.start_in_background() is fut
        got = dict(eng.run(_blas_env, [0], total=1, units=lambda t, r: 1))
        assert got[0] == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        assert fut.done() and fut.result() is eng and eng.pending_start is None
        client = eng.client
        with eng as same:
            assert same is eng and eng.client is client
            assert eng.info().workers == 1
    finally:
        eng.close()
    assert eng.client is None

    dead = Engine("tcp://127.0.0.1:9", progress=False, timeout_s=1.0)
    dead.start_in_background()
    with pytest.raises(OSError):
        dead.scatter([1, 2])
    dead.close()
    assert dead.client is None
