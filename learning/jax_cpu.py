"""JAX settings for CPU training: one compute thread per process when asked for.

JAX's CPU backend runs a compiled computation on a pool of threads sized by the CPUs the
process may run on *when the backend starts*, and splits even the tiny operations of a small
network's update across them. With two trainings side by side on two cores, the threads of
each wait for and wake each other, and the work of both is spread over four busy threads.
XLA's flags (``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``) no longer
shrink that pool; the JAX maintainers' recommendation is the process's CPU affinity
(jax-ml/jax#1539). :func:`configure_jax_cpu` therefore starts the backend with one CPU allowed,
then allows every CPU again, the backend's threads included, so that the operating system still
moves them freely. ``benchmarks/perf_jax_threads.py`` measures what it changes.
"""

from __future__ import annotations

import os
import sys

__all__ = ["configure_jax_cpu"]

#: XLA flags of one compute thread (they still matter for XLA's own Eigen matrix products).
ONE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def configure_jax_cpu(threads: int = 1) -> bool:
    """Start JAX's CPU backend with one compute thread (``threads == 1``), if it has not started.

    Before JAX is first imported, also sets ``XLA_FLAGS`` to :data:`ONE_THREAD_XLA_FLAGS`
    unless the user set them. With ``threads > 1``, or once the backend runs, nothing changes
    (JAX sizes its pool once per process).

    Parameters
    ----------
    threads : int
        Compute threads wanted (>= 1). Only 1 changes anything.

    Returns
    -------
    bool
        Whether this call started the backend with one thread.

    Raises
    ------
    ValueError
        For ``threads < 1``.
    """
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    if int(threads) != 1:
        return False
    if "jax" not in sys.modules and "XLA_FLAGS" not in os.environ:
        os.environ["XLA_FLAGS"] = ONE_THREAD_XLA_FLAGS
    import jax

    try:  # JAX has no public test for a started backend
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:
        return False
    if backends_are_initialized():
        return False
    if not hasattr(os, "sched_setaffinity"):  # not Linux: JAX sizes its pool by the core count
        jax.devices("cpu")
        return False
    allowed = os.sched_getaffinity(0)
    before = _threads()
    os.sched_setaffinity(0, {min(allowed)})
    try:
        jax.devices("cpu")  # starts the backend: its thread pool sized for one CPU
    finally:
        os.sched_setaffinity(0, allowed)
        # the threads started meanwhile inherited the one CPU: give them the caller's CPUs back
        for tid in _threads() - before:
            try:
                os.sched_setaffinity(tid, allowed)
            except OSError:  # the thread has ended
                pass
    return True


def _threads() -> set[int]:
    """Thread ids of this process (Linux)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()
