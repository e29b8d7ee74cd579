"""Task families of Ch. 6: the tasks a curriculum is made of, per system.

Every system offers ``"balance"`` (whole-body balancing) and ``"walk"`` (locomotion); Leo also
``"upper"`` (upper-body balancing, knees and ankles locked). All tasks of one system share the
observation and action spaces, so a policy, its value function and the replay buffer carry over
from one task to the next (Algorithm 3's options PV and RB). The walking reward is the balancing
reward plus ``Delta r`` (Table 6.2); :func:`reward_difference` gives ``Delta r`` from stored
transitions (option RR, re-evaluating the buffer).

* Leo (:class:`ocrl.learning.envs.leo_walk.LeoWalkEnv`, ``state="ch6"``: torso pitch, the six leg
  joints and their rates, and the hip's forward velocity; six leg voltages; the shoulder P-held):
  ``r_b = -0.014 ||u||^2 - 75 [fall]``, ``r_l = r_b + 10 sdot - 1.5`` with ``sdot`` the hip's
  forward velocity at the end of the step, 20 s episodes at 0.03 s. Balancing tasks start standing
  on both feet, walking with one leg forward (the authors' code). Falls: Table 6.3.
* Hopper, HalfCheetah, Walker2d (gymnasium's MuJoCo v5 models, :mod:`.mujoco_tasks`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "CURRICULA",
    "SYSTEMS",
    "SYSTEM_TASKS",
    "TOTAL_STEPS",
    "make_task",
    "reward_difference",
    "control_dt",
]

#: Systems with Ch. 6 task families.
SYSTEMS = ("leo", "hopper", "halfcheetah", "walker2d")
#: The tasks each system offers.
SYSTEM_TASKS = {
    "leo": ("upper", "balance", "walk"),
    "hopper": ("balance", "walk"),
    "halfcheetah": ("balance", "walk"),
    "walker2d": ("balance", "walk"),
}
#: Fig. 6.1's curricula: the task sequences.
CURRICULA = {"direct": ("walk",), "2task": ("balance", "walk"), "3task": ("upper", "balance", "walk")}
#: Ch. 6.4.2: learning steps per run.
TOTAL_STEPS = {"leo": 300_000, "hopper": 600_000, "halfcheetah": 600_000, "walker2d": 700_000}

_LEO_REWARD = {"upper": "ch6_balance", "balance": "ch6_balance", "walk": "ch6_walk"}
_LEO_START = {"upper": "stand", "balance": "stand", "walk": "step"}
_LEO_VELOCITY_OBS = 14  # the hip's forward velocity in the ch6 observation


def _check(system: str, task: str) -> None:
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; known: {SYSTEMS}")
    if task not in SYSTEM_TASKS[system]:
        raise ValueError(f"system {system!r} has no task {task!r}; its tasks: {SYSTEM_TASKS[system]}")


def make_task(system: str, task: str, seed: int | None = None, **kwargs: Any) -> gym.Env:
    """The environment of ``task`` on ``system``.

    Parameters
    ----------
    system : {"leo", "hopper", "halfcheetah", "walker2d"}
    task : {"upper", "balance", "walk"}
        ``"upper"`` exists for Leo only.
    seed : int, optional
    **kwargs
        Passed to the environment (Leo: e.g. ``torso_mass_scale`` for the perturbed models,
        ``simulator`` to share a compiled one).
    """
    _check(system, task)
    if system == "leo":
        from ocrl.learning.envs.leo_walk import LOWER_BODY, LeoWalkEnv

        locked = LOWER_BODY if task == "upper" else ()
        if task == "upper" and "simulator" in kwargs:
            raise ValueError("the upper-body task builds its own (locked) simulator; do not pass one")
        return LeoWalkEnv(
            state="ch6",
            episode_seconds=20.0,
            dt=0.03,
            reward=_LEO_REWARD[task],
            start=_LEO_START[task],
            locked=locked,
            seed=seed,
            **kwargs,
        )
    from ocrl.learning.curriculum.mujoco_tasks import make_mujoco_task

    return make_mujoco_task(system, task, seed=seed, **kwargs)


def reward_difference(system: str, obs, action, next_obs) -> np.ndarray:
    """``Delta r = r_walk - r_balance`` of stored transitions (batched, (N, ...)), for option RR."""
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; known: {SYSTEMS}")
    if system == "leo":
        nxt = np.asarray(next_obs, float)
        return 10.0 * nxt[..., _LEO_VELOCITY_OBS] - 1.5
    from ocrl.learning.curriculum.mujoco_tasks import reward_difference as mujoco_difference

    return mujoco_difference(system, obs, action, next_obs)


def control_dt(env: gym.Env) -> float:
    """Seconds per environment step (for learning time in hours)."""
    u = env.unwrapped
    return float(u.dt)
