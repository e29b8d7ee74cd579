"""Run a control loop at real-time priority, so that a busy computer does not delay it.

A controller whose phases take a fraction of a millisecond of CPU still misses its deadline when
the scheduler gives its core to another process in the middle of a phase: with two busy
processes on two cores, ocrl's and acados' feedback wall time p95 was ~10x their CPU time
(``benchmarks/perf_vs_acados.py --load 2``). Under ``SCHED_FIFO`` the wall time equals the CPU
time again. Linux only; raising the priority needs the privilege (root, or ``CAP_SYS_NICE``,
or an ``rtprio`` limit).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["realtime_priority"]


@contextmanager
def realtime_priority(priority: int = 10) -> Iterator[int]:
    """Run the block under ``SCHED_FIFO`` at ``priority`` (1..99) and restore the previous policy.

    Yields the priority in effect. Everything the calling thread does inside runs at that
    priority (threads and processes it starts inherit it); a loop that never sleeps can starve
    other work of its core, which is the point on a robot computer.

    Raises
    ------
    PermissionError
        When the operating system refuses (no privilege), naming what is needed.
    ValueError
        For a priority outside 1..99.
    """
    if not 1 <= int(priority) <= 99:
        raise ValueError(f"priority must be in 1..99, got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        raise PermissionError("real-time scheduling (SCHED_FIFO) is not available on this platform")
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except PermissionError as exc:
        raise PermissionError(
            f"SCHED_FIFO priority {priority} refused ({exc}); it needs root, CAP_SYS_NICE or an rtprio limit "
            "(e.g. '@realtime - rtprio 99' in /etc/security/limits.conf)"
        ) from None
    try:
        yield int(priority)
    finally:
        os.sched_setscheduler(0, old_policy, old_param)
