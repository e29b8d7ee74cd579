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
        param_names=("damping",), p0=np.array([damping]), p_min=np.array([0.0]),
        u_min=-u_max * np.ones(n), u_max=u_max * np.ones(n),
        x_min=np.full(4, -np.inf), x_max=np.full(4, np.inf),
    )


_OC_CONTROLS: dict = {}


def swingup_data(cart, mu: float, steps: int = 30, seed: int = 0, noise: float = 1e-3, measure: str = "state",
                 mu_after: float | None = None, k_jump: int | None = None):
    """The cart-pendulum plant driven by the OC swing-up controls of friction ``mu`` (rich
    excitation), measured with Gaussian noise. With ``mu_after`` the plant's friction jumps to it
    from interval ``k_jump`` on. Returns the measurements ``(steps+1, ny)``, the controls
    ``(steps, 1)`` and the true states ``(steps+1, 4)``."""
    import numpy as np

    from ocrl.ocp.problems.swingup import solve_swingup

    if mu not in _OC_CONTROLS:
        oc = solve_swingup(mu)
        _OC_CONTROLS[mu] = (oc.x[0].copy(), np.asarray(oc.u))
    x0, u = _OC_CONTROLS[mu]
    rng = np.random.default_rng(seed)
    ny = 4 if measure == "state" else 2
    xs = [x0.copy()]
    for k in range(steps):
        m = mu if mu_after is None or k < k_jump else mu_after
        xs.append(cart.simulate(xs[-1], u[k], 0.05, p=[m]))
    xs = np.array(xs)
    return xs[:, :ny] + rng.normal(0, noise, (steps + 1, ny)), u[:steps].copy(), xs


class InlineBackend:
    """A study engine backend that runs each task at submission, in this process (fakes can be
    monkeypatched): ``execute`` is the runner's task function."""

    def __init__(self, execute) -> None:
        self.execute = execute

    def describe(self):
        return "inline"

    def submit(self, task):
        from concurrent.futures import Future

        f = Future()
        f.set_result(self.execute(task))
        return f

    def wait(self, pending, timeout=None):
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)

    def result(self, f):
        return f.result()

    def shutdown(self, cancel=False, wait=True):
        pass
