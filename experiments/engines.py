"""How cells are executed: in this process, in local worker processes, or on Dask.

An engine has ``map(fn, items)``, which yields ``fn(item)`` for every item as each
finishes (in any order), and ``close()``.  The jobs are the plain functions of
:mod:`experiments.cell`, so any process can run them; each worker process keeps one
GL context and Mitsuba's compiled kernels for all the jobs it gets.

* ``--workers 1``: :class:`InProcess`, in order, in this process;
* ``--workers N``: :class:`LocalPool`, ``N`` processes started with spawn, each ending
  with the sweep's main process (:func:`die_with_parent`);
* ``--backend dask``: :class:`experiments.dask_backend.DaskEngine`.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

from caustics.errors import InputError


def check_run_options(workers, backend: str, scheduler: str | None) -> None:
    """The engine's options, before anything is written."""
    if backend not in ("local", "dask"):
        raise InputError(f"--backend: expected 'local' or 'dask', got '{backend}'")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers: must be an integer >= 1, got {workers!r}")
    if scheduler is not None and backend != "dask":
        raise InputError("--scheduler: only with --backend dask (the local backend starts its own processes)")
    if scheduler is not None and not str(scheduler).strip():
        raise InputError("--scheduler: empty address")


class InProcess:
    """Every job in order, in this process (``--workers 1``)."""

    def map(self, fn, items):
        for it in items:
            yield fn(it)

    def close(self):
        pass


class LocalPool:
    """``--workers N``: worker processes started with spawn, each with its own GL context (created on first use)."""

    def __init__(self, workers: int):
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                      initializer=die_with_parent, initargs=(os.getpid(),))

    def map(self, fn, items):
        futs = [self.ex.submit(fn, it) for it in items]
        for f in as_completed(futs):
            yield f.result()

    def close(self):
        self.ex.shutdown(wait=True, cancel_futures=True)


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker start-up: end this process when the sweep's main process ends, however it ends.

    On Linux the kernel sends SIGKILL when the parent dies (``PR_SET_PDEATHSIG``); a
    thread watching the parent's pid covers other systems and the moment before the
    prctl.  Otherwise a worker of a killed sweep would go on writing rows and then idle.
    """
    import threading
    try:
        import ctypes
        import signal
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def make_engine(backend: str, workers: int, scheduler: str | None, scheduler_timeout: float = 60.0):
    """The engine of ``--backend`` with ``--workers`` processes (or the ``--scheduler``'s)."""
    check_run_options(workers, backend, scheduler)
    if backend == "dask":
        from .dask_backend import DaskEngine
        return DaskEngine(workers=workers, scheduler=scheduler, timeout_s=scheduler_timeout)
    return InProcess() if workers == 1 else LocalPool(workers)
