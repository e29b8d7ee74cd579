"""Helpers shared by test modules of different folders (``pythonpath = ["tests"]`` in pyproject)."""

from __future__ import annotations

import json

#: Small networks and early updates: a curriculum run of a few hundred steps in seconds.
SMALL_CURRICULUM = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


class RunKilled(Exception):
    """Raised by :func:`kill_after`'s log function, as a kill of the process would end the run."""


def kill_after(step: int):
    """A log function that kills the run right after the checkpoint at ``step`` was written."""

    def log(msg: str) -> None:
        if msg == f"checkpoint at step {step}":
            raise RunKilled(msg)

    return log


def run_records(res) -> str:
    """A curriculum run's records as JSON text (so NaN distances compare equal)."""
    return json.dumps({k: res[k] for k in ("episodes", "tests", "switches", "falls", "steps")})


def double_pendulum(actuated=("joint1", "joint2"), u_max: float = 2.0, damping: float = 0.05):
    """example-robot-data's double pendulum as a System, built by hand: torques at the ``actuated``
    joints (the others passive) and the URDF's joint damping 0.05 as the parameter ``damping``
    (``q = 0``: upright, ``q = (pi, 0)``: hanging)."""
    import numpy as np

    from ocrl.models import System, load_example_robot

    pm = load_example_robot("double_pendulum")
    names = list(pm.names)[1:]
    idx = [names.index(a) for a in actuated]

    def actuation(q, v, u, p, cat):
        return cat([-p[0] * v[j] + (u[idx.index(j)] if j in idx else 0) for j in range(pm.nv)])

    n = len(idx)
    return System(
        name="double_pendulum", pin_model=pm, actuation=actuation,
        state_names=("q1", "q2", "v1", "v2"), control_names=tuple(f"tau_{a}" for a in actuated),
        param_names=("damping",), p0=np.array([damping]), p_min=np.array([0.0]), u_min=-u_max * np.ones(n), u_max=u_max * np.ones(n),
        x_min=np.full(4, -np.inf), x_max=np.full(4, np.inf),
    )
