"""The compute engine of ``sinsd study`` and ``sinsd sweep``: Dask distributed.

:class:`Engine` is a context manager around one ``distributed.Client``:

* ``scheduler=None`` (default): a ``LocalCluster`` of worker *processes* on this machine,
  ``workers`` of them (default: the number of cores), one thread each, bound to 127.0.0.1,
  started on entry and closed on exit; the dashboard is off unless ``dashboard=True`` (then on
  127.0.0.1 at a free port, if Bokeh is installed);
* ``scheduler="tcp://host:port"``: an existing cluster started with ``dask scheduler`` and
  ``dask worker`` (the workers must import ``sinsd``); nothing is started or stopped.

A local cluster's worker processes are forked from a forkserver that has imported Dask,
numpy, scipy and the ``preload`` modules. They run with one BLAS/OpenMP thread (the
environment is set around the forkserver's and the workers' start,
:func:`sinsd.blas.single_threaded`, and Dask's nanny sets the same variables), so a task's
numbers do not depend on where it runs. :meth:`Engine.start_in_background` starts the
cluster in a thread while the caller prepares its work. :meth:`Engine.run` submits tasks and yields
``(task, result)`` pairs as they complete, with a tqdm progress bar on the terminal.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.util
import logging
import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from sinsd.blas import single_threaded

# What a study's workers import while they start (the filters, models and run loops).
STUDY_PRELOAD = ("sinsd.study.runner",)

# Loggers that print tracebacks while a cluster shuts down (heartbeats to a closing scheduler).
_NOISY = ("distributed", "distributed.worker", "distributed.nanny", "distributed.core",
          "distributed.comm", "distributed.scheduler", "tornado")


@dataclass(frozen=True)
class EngineInfo:
    """Where the work ran: ``scheduler`` is ``"local"`` or the scheduler's address."""

    scheduler: str
    workers: int
    threads: int
    dashboard: str | None


def _forkserver_preload(modules: tuple[str, ...]) -> None:
    """Make the forkserver that starts the local workers import ``modules`` (and numpy,
    scipy, distributed) once, so each worker is a fork of an interpreter that has them
    instead of a fresh interpreter importing them again. Takes effect only before this
    process's forkserver starts (the first local cluster); later clusters reuse it."""
    import multiprocessing

    from distributed.utils import get_mp_context

    get_mp_context()  # Dask sets its own preload list on first use; ours replaces it
    multiprocessing.get_context("forkserver").set_forkserver_preload(
        ["distributed", "numpy", "scipy", "matplotlib.pyplot", *modules])


def default_workers() -> int:
    """Worker processes of the local cluster: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def validate_scheduler(address: str) -> str:
    """``tcp://host:port`` (or ``tls://``, ``inproc://``); raises ValueError naming the forms."""
    if not isinstance(address, str) or "://" not in address:
        raise ValueError(f"--scheduler: {address!r} is not a scheduler address; expected "
                         f"tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786), tls://HOST:PORT")
    proto = address.split("://", 1)[0]
    if proto not in ("tcp", "tls", "inproc", "ucx"):
        raise ValueError(f"--scheduler: protocol {proto!r} of {address!r}; allowed: tcp, "
                         f"tls, inproc, ucx")
    return address


class Engine:
    """A Dask client over a local process cluster or an existing scheduler.

    ``progress``: draw a tqdm bar (default: when stderr is a terminal). ``timeout_s``: how
    long to wait for the scheduler and, on a remote cluster, for its first worker.
    ``preload``: modules a local cluster's workers import while they start (so the import
    is done when the first task arrives).
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None, *,
                 dashboard: bool = False, progress: bool | None = None,
                 timeout_s: float = 60.0, preload: tuple[str, ...] = ()) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.scheduler = None if scheduler is None else validate_scheduler(scheduler)
        self.n_workers = workers
        self.dashboard = dashboard
        self.progress = sys.stderr.isatty() if progress is None else progress
        self.timeout_s = timeout_s
        self.preload = tuple(preload)
        self.client: Any = None
        self._cluster: Any = None
        self._stack = contextlib.ExitStack()
        self._starting: Future | None = None
        self._start_thread: threading.Thread | None = None

    def start_in_background(self) -> Future:
        """Start the engine (as entering it does) in a thread and return at once: a future
        whose result is the engine, or the start's exception. A command calls this first, so
        the cluster starts while it imports and draws its runs; :meth:`scatter`,
        :meth:`run` and :meth:`info` wait for the start, :meth:`close` waits and closes."""
        if self._starting is None:
            fut: Future = Future()

            def start() -> None:
                try:
                    fut.set_result(self.__enter__())
                except BaseException as e:  # handed to whoever waits for the engine
                    fut.set_exception(e)

            self._starting = fut
            self._start_thread = threading.Thread(target=start, name="sinsd-engine-start",
                                                  daemon=True)
            self._start_thread.start()
        return self._starting

    @property
    def pending_start(self) -> Future | None:
        """The background start while it is still running, else None."""
        f = self._starting
        return f if f is not None and not f.done() else None

    def _started(self) -> bool:
        """Wait for a background start (re-raising its error); False when there is none or
        this is its own thread."""
        if self._starting is None or threading.current_thread() is self._start_thread:
            return False
        self._starting.result()
        return True

    # -------------------------------------------------------------- lifecycle
    def __enter__(self) -> Engine:
        from distributed import Client, LocalCluster

        if self._started():  # started in the background: entering waits for it
            return self
        try:
            if self.scheduler is None:
                import dask

                n = self.n_workers or default_workers()
                # The workers' statistical profiler (a stack sample every 10 ms, for the
                # dashboard) costs a few per cent of every task: off. Worker saturation
                # inf: every task is assigned to a worker's queue at once, so a worker does
                # not wait for the scheduler (a thread of this process, which also computes
                # the study's references) between two tasks.
                # The nanny's default MALLOC_TRIM_THRESHOLD_ (64 kB) makes glibc return
                # freed memory to the system at once, so the filters' many small numpy
                # arrays cost page faults on every allocation (tasks measured up to 40 %
                # slower than in a plain process): dropped, the one-BLAS-thread variables kept.
                environ = {k: v for k, v in dask.config.get(
                    "distributed.nanny.pre-spawn-environ", {}).items()
                    if k != "MALLOC_TRIM_THRESHOLD_"}
                # Dask's own periodic work (the event-loop tick every 20 ms, the nannies'
                # memory check every 100 ms, the system monitor every 500 ms) wakes threads
                # that take the GIL from a running filter and cores from the other worker:
                # slowed down, they cost a few per cent less on a small host.
                with single_threaded(), dask.config.set(
                        {"distributed.worker.multiprocessing-method": "forkserver",
                         "distributed.worker.profile.enabled": False,
                         "distributed.scheduler.worker-saturation": float("inf"),
                         "distributed.nanny.pre-spawn-environ": environ,
                         "distributed.admin.tick.interval": "500ms",
                         "distributed.worker.memory.monitor-interval": "1s",
                         "distributed.admin.system-monitor.interval": "5s"}):
                    _forkserver_preload(self.preload)
                    self._cluster = LocalCluster(
                        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, silence_logs=logging.ERROR,
                        # The scheduler's HTTP server (health, and the dashboard when on)
                        # on a free loopback port, never the shared default 8787.
                        scheduler_kwargs={"dashboard": self.dashboard,
                                          "dashboard_address": "127.0.0.1:0"},
                        **({"preload": list(self.preload)} if self.preload else {}))
                self.client = Client(self._cluster, timeout=self.timeout_s)
            else:
                self.client = Client(self.scheduler, timeout=self.timeout_s)
                self.client.wait_for_workers(1, timeout=self.timeout_s)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and, for a local cluster, the cluster (quietly); a background
        start is waited for first."""
        with contextlib.suppress(Exception):  # the start's error was the caller's to see
            self._started()
        levels = {n: logging.getLogger(n).level for n in _NOISY}
        for n in _NOISY:
            logging.getLogger(n).setLevel(logging.CRITICAL)
        try:
            if self.client is not None:
                with contextlib.suppress(Exception):
                    self.client.close()
            if self._cluster is not None:
                with contextlib.suppress(Exception):
                    self._cluster.close()
        finally:
            self.client = self._cluster = None
            if threading.current_thread() is not self._start_thread:
                self._starting = self._start_thread = None
            for n, lv in levels.items():
                logging.getLogger(n).setLevel(lv)

    # -------------------------------------------------------------- introspection
    def info(self) -> EngineInfo:
        """The scheduler (``"local"`` or its address), worker and thread counts, dashboard."""
        self._started()
        if self.client is None:
            raise RuntimeError("engine not started")
        workers = self.client.scheduler_info(n_workers=-1)["workers"] \
            if _takes_n_workers(self.client) else self.client.scheduler_info()["workers"]
        threads = sum(int(w.get("nthreads", 1)) for w in workers.values())
        dash = None
        # The dashboard needs Bokeh (in this process for a local cluster; a remote
        # scheduler reports its own link).
        local_ok = importlib.util.find_spec("bokeh") is not None
        if (self.dashboard and local_ok) or self.scheduler is not None:
            with contextlib.suppress(Exception):
                link = self.client.dashboard_link
                dash = link if link and "/status" in link else None
        return EngineInfo("local" if self.scheduler is None else self.scheduler,
                          len(workers), threads, dash)

    # -------------------------------------------------------------- work
    def scatter(self, data: Any) -> Any:
        """Send ``data`` to the cluster once; the returned future can be a task argument."""
        self._started()
        return self.client.scatter(data, hash=False)

    def run(self, fn: Callable[..., Any], tasks: Iterable[tuple], *, total: int,
            units: Callable[[Any, Any], int], desc: str = "runs",
            args: Callable[[Any], tuple] | None = None,
            progress: bool | None = None) -> Iterator[tuple[Any, Any]]:
        """Submit ``fn(*args(task))`` for every task (``args`` default: the task itself as
        the only argument) now, and return an iterator of ``(task, result)`` in completion
        order (the work proceeds while the caller does something else). ``progress``
        overrides the engine's bar setting for this call. The bar counts
        ``units(task, result)`` per result up to ``total``. A task that raises re-raises here;
        closing the generator early cancels what is still queued."""
        from distributed import as_completed
        from tqdm import tqdm

        self._started()
        tasks = list(tasks)
        futures = {}
        for i, t in enumerate(tasks):
            a = args(t) if args is not None else (t,)
            futures[self.client.submit(fn, *a, pure=False, priority=len(tasks) - i)] = t
        show = self.progress if progress is None else progress
        bar = tqdm(total=total, unit="run", desc=desc, disable=not show,
                   file=sys.stderr, dynamic_ncols=True)
        def results() -> Iterator[tuple[Any, Any]]:
            try:
                # On this client's event loop: as_completed defaults to the process's
                # default client, the most recently started one, and tracking futures on
                # another client's loop can miss their completion for good (a hang).
                for fut, res in as_completed(list(futures), with_results=True,
                                             loop=self.client.loop):
                    t = futures.pop(fut)
                    bar.update(units(t, res))
                    yield t, res
            finally:
                bar.close()
                if futures:
                    with contextlib.suppress(Exception):
                        self.client.cancel(list(futures))

        return results()


_SHARED: dict[tuple, Engine] = {}
_SHARED_LOCK = threading.Lock()


def shared_engine(workers: int, preload: tuple[str, ...] = ()) -> Engine:
    """A started local engine of ``workers`` processes, shared by the library calls of this
    process that pass no engine (a test session runs many small studies; each would pay a
    cluster start): started on first use, closed when the interpreter exits. Commands
    start and close their own engine instead."""
    key = (workers, tuple(preload))
    with _SHARED_LOCK:
        eng = _SHARED.get(key)
        if eng is not None and eng.client is not None and eng.client.status == "running":
            return eng
        eng = Engine(None, workers, progress=False, preload=preload).__enter__()
        if not _SHARED:
            atexit.register(close_shared)
        _SHARED[key] = eng
        return eng


@contextlib.contextmanager
def engine_for(engine: Engine | None, *, scheduler: str | None, workers: int, shared: bool,
               progress: bool | None = None, preload: tuple[str, ...] = ()
               ) -> Iterator[Engine]:
    """The engine a library call runs on: ``engine`` if given (left open); else, with
    ``scheduler`` or ``shared=False``, one started here and closed on exit (the command
    line's); else this process's shared local one (:func:`shared_engine`)."""
    if engine is not None:
        yield engine
    elif scheduler is not None or not shared:
        with Engine(scheduler, workers, progress=progress, preload=preload) as own:
            yield own
    else:
        yield shared_engine(workers, preload)


def close_shared() -> None:
    """Close every shared engine (registered with atexit)."""
    with _SHARED_LOCK:
        for eng in _SHARED.values():
            eng.close()
        _SHARED.clear()


def _takes_n_workers(client: Any) -> bool:
    import inspect

    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False
