"""Real-time priority for a control loop: on where permitted (and restored), a clear error otherwise."""

import os
import sys

import pytest

from ocrl.ocp.realtime import realtime_priority


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_FIFO is Linux's")
def test_realtime_priority_is_set_inside_and_restored_after_or_refused_with_a_reason():
    before = os.sched_getscheduler(0)
    try:
        with realtime_priority(5) as prio:
            assert prio == 5 and os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 5
    except PermissionError as exc:
        assert "CAP_SYS_NICE" in str(exc)
    assert os.sched_getscheduler(0) == before
    with pytest.raises(ValueError, match="priority must be in 1..99"):
        with realtime_priority(0):
            pass
