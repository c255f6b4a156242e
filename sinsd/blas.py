"""One BLAS thread: the environment variables that size the BLAS/OpenMP thread pools.

The filters work on 28 × 28 matrices and batched small products: on a 2-core flight computer
a second BLAS thread only contends with the daemon's input and Zenoh threads and makes step
times jittery (``docs/daemon.md``). The pools are sized when numpy is first imported, so the
variables are set at the command-line entry point (:func:`default_single_thread`) and, for
the study's worker processes, around their spawn (:func:`single_threaded`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, MutableMapping

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def default_single_thread(environ: MutableMapping[str, str] = os.environ) -> None:
    """One thread per pool unless the environment already says otherwise."""
    for var in BLAS_THREAD_VARS:
        environ.setdefault(var, "1")


@contextlib.contextmanager
def single_threaded(environ: MutableMapping[str, str] = os.environ) -> Iterator[None]:
    """One thread per pool, whatever the environment says, until the block ends (processes
    spawned inside inherit it); the previous values are restored."""
    old = {k: environ.get(k) for k in BLAS_THREAD_VARS}
    environ.update({k: "1" for k in BLAS_THREAD_VARS})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                environ.pop(k, None)
            else:
                environ[k] = v
