"""Where a study's cells run: a local process pool or an existing Dask cluster.

Both backends have the same small interface, ``submit(task) -> future``, ``wait(pending) ->
(done, pending)`` (first completed), ``result(future) -> dict``, ``describe()`` and
``shutdown()``, so a study's scheduler is written once for both. The task function must be
importable by the workers (a module-level function) and should never raise: it returns a dict
with ``status`` ``"ok"`` or ``"failed"`` (and ``error``).

Keep the top-level imports light: this module is imported by every worker before its
thread-count environment is set.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

__all__ = ["LocalBackend", "DaskBackend", "open_backend"]


def _worker_init(parent: int | None = None) -> None:
    """One thread per worker process (the machine's cores are shared by the pool); with ``parent``
    (the pid of the process that owns the pool) the worker ends when that process is gone."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if parent is not None:
        _exit_with_parent(int(parent))


def _exit_with_parent(parent: int, period_s: float = 1.0) -> None:
    """End this worker process when ``parent`` dies.

    ``kill <pid>`` of a study (or its parent being killed) would otherwise leave the pool's worker
    training on as an orphan, holding a core, until its cell ends. A daemon thread checks the parent
    pid once per ``period_s`` (not the kernel's ``PR_SET_PDEATHSIG``: that fires when the *thread*
    that started the worker ends, which need not be the process). Nothing is lost that a resumed
    study would need: the cells and their mid-run checkpoints are written atomically.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(1)

    if os.getppid() != parent:  # the parent died before this worker got here
        os._exit(1)
    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()



class LocalBackend:
    """A ``ProcessPoolExecutor`` with ``workers`` processes (``spawn`` start method).

    Each worker runs one thread of BLAS/OpenMP (the machine's cores are shared by the pool) and
    ends when the process that owns the pool dies (no orphan keeps a core busy).

    Parameters
    ----------
    workers : int
        Worker processes (>= 1).
    fn : callable
        The picklable (module-level) task function the workers run: ``fn(task) -> dict``.
    """

    def __init__(self, workers: int, fn: Callable[[Any], dict[str, Any]]) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self.fn = fn
        self._pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                         initargs=(os.getpid(),))

    def describe(self) -> str:
        return f"local process pool ({self.workers} workers)"

    def submit(self, task):
        return self._pool.submit(self.fn, task)

    def wait(self, pending, timeout: float | None = None):
        """``(done, not_done)`` once one task finished (or ``timeout`` seconds passed: ``done`` empty)."""
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)

    def result(self, future) -> dict[str, Any]:
        return future.result()

    def shutdown(self, cancel: bool = False, wait: bool = True) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=cancel)


class DaskBackend:
    """Tasks on an existing Dask ``distributed`` cluster.

    Connecting is the check: an unreachable address or a scheduler without workers raises
    ``ValueError`` naming the address, before any work starts.
    """

    def __init__(self, address: str, fn: Callable[[Any], dict[str, Any]], timeout: float = 10.0) -> None:
        self.fn = fn
        try:
            from distributed import Client
        except ImportError as exc:
            raise ValueError(f"--dask needs the 'distributed' package (pip install 'ocrl[dask]'): {exc}") from None
        try:
            self.client = Client(address, timeout=timeout)
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ...
            raise ValueError(f"cannot reach the Dask scheduler at {address!r} within {timeout:g} s: {exc}") from None
        self.address = address
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except Exception:  # noqa: BLE001
            self.client.close()
            raise ValueError(f"the Dask scheduler at {address!r} has no workers (waited {timeout:g} s)") from None

    def describe(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"Dask cluster at {self.address} ({n} workers)"

    def submit(self, task):
        return self.client.submit(self.fn, task, pure=False)

    def wait(self, pending, timeout: float | None = None):
        """``(done, not_done)`` once one task finished (or ``timeout`` seconds passed: ``done`` empty)."""
        from distributed import wait

        try:
            return wait(list(pending), timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set(), set(pending)

    def result(self, future) -> dict[str, Any]:
        return future.result()

    def shutdown(self, cancel: bool = False, wait: bool = True) -> None:
        self.client.close()


def open_backend(fn: Callable[[Any], dict[str, Any]], workers: int | None = None, dask: str | None = None,
                 timeout: float = 10.0) -> LocalBackend | DaskBackend:
    """A :class:`LocalBackend` (``workers``, default the CPU count) or, with ``dask``, a
    :class:`DaskBackend` connected to that scheduler address (``ValueError`` if unreachable)."""
    if dask:
        return DaskBackend(dask, fn=fn, timeout=timeout)
    return LocalBackend(workers if workers is not None else (os.cpu_count() or 1), fn=fn)
