"""``make_env``: a gymnasium environment for any :class:`~ocrl.models.System` and :class:`~ocrl.ocp.OCP`.

The environment is the OCP's task on the plant: the System's numeric ``simulate`` (Pinocchio, with
the plant's parameters and :class:`~ocrl.models.PlantOptions`), actions scaled to the OCP's control
bounds, the reward the negative stage cost of the OCP (times ``dt``, so that an episode's
discounted return is minus the OCP's objective without its terminal cost), termination with a
penalty when a state leaves the OCP's bounds, truncation at the OCP's horizon. With a time-varying
``reference`` the stage cost is the one at each step's time, and the default observation is the state
followed by the reference state at that time (a policy cannot track what it does not see).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl.models import PlantOptions, System
from ocrl.ocp import OCP
from ocrl.ocp.problem import reference_values

__all__ = ["OCPEnv", "make_env"]


class OCPEnv(gym.Env):
    """The task of an OCP on a System's plant (see the module docstring and :func:`make_env`)."""

    metadata = {"render_modes": []}

    def __init__(self, system: System, problem: OCP, plant: PlantOptions | None = None, p_plant=None,
                 observation: Callable[[np.ndarray], np.ndarray] | None = None, bound_penalty: float = 100.0,
                 init_noise: float = 0.0, horizon: float | None = None) -> None:
        super().__init__()
        if not isinstance(system, System) or not isinstance(problem, OCP):
            raise TypeError("make_env(system, problem): a ocrl.models.System and an ocrl.ocp.OCP")
        if (system.nx, system.nu) != (problem.nx, problem.nu):
            raise ValueError(f"the problem is for nx={problem.nx}, nu={problem.nu}; {system.name} has "
                             f"nx={system.nx}, nu={system.nu}")
        if not (np.all(np.isfinite(problem.u_min)) and np.all(np.isfinite(problem.u_max))):
            raise ValueError("the problem's control bounds must be finite: actions in [-1, 1] are scaled to them")
        if not np.isfinite(bound_penalty) or bound_penalty < 0 or not np.isfinite(init_noise) or init_noise < 0:
            raise ValueError(f"bound_penalty and init_noise must be finite and >= 0, got {bound_penalty}, {init_noise}")
        self.system, self.problem = system, problem
        self.plant = plant
        self.p_plant = system.p0.copy() if p_plant is None else system.check_params(p_plant).copy()
        self.bound_penalty, self.init_noise = float(bound_penalty), float(init_noise)
        self.dt = problem.dt
        self.max_steps = int(round((problem.horizon if horizon is None else horizon) / self.dt))
        if self.max_steps < 1:
            raise ValueError(f"horizon {horizon} is shorter than one sample of {self.dt} s")
        self._stage = problem.stage_function()
        self._mid = 0.5 * (problem.u_max + problem.u_min)
        self._half = 0.5 * (problem.u_max - problem.u_min)
        self._obs = observation or (lambda x: x)
        self._track = problem.reference is not None and observation is None
        self.k = 0
        self.action_space = spaces.Box(-1.0, 1.0, shape=(problem.nu,), dtype=np.float32)
        n_obs = self.observe(problem.x0).size
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float32)
        self.x = problem.x0.copy()
        self.k = 0

    def action_to_control(self, action) -> np.ndarray:
        """The control of an action in ``[-1, 1]`` (clipped into that range first)."""
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (self.problem.nu,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.problem.nu} finite numbers, got {action!r}")
        return self._mid + self._half * np.clip(a, -1.0, 1.0)

    def observe(self, x, k: int | None = None) -> np.ndarray:
        """The observation of state ``x`` at step ``k`` (default: the current step)."""
        obs = np.asarray(self._obs(x), dtype=np.float32).reshape(-1)
        if self._track:
            xr, _ = self.references(self.k if k is None else k)
            obs = np.concatenate([obs, xr.astype(np.float32)])
        return obs

    def references(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """State and control references at step ``k`` (time ``k dt``)."""
        p = self.problem
        if p.reference is None:
            return p.cost.x_ref, p.cost.u_ref
        xr, ur = reference_values(p.reference, k * self.dt, p.nx, p.nu, p.cost.u_ref)
        return xr[0], ur[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x, self.k = start_state(self, options), 0
        return self.observe(self.x), {"x": self.x.copy()}

    def step(self, action):
        u = self.action_to_control(action)
        cost = self._stage(self.x, u, self.k * self.dt) * self.dt
        xn = self.system.simulate(self.x, u, self.dt, p=self.p_plant, options=self.plant)
        self.k += 1
        out = (xn < self.problem.x_min) | (xn > self.problem.x_max)
        violated = bool(np.any(out))
        reward = -cost - (self.bound_penalty if violated else 0.0)
        self.x = xn
        truncated = (not violated) and self.k >= self.max_steps
        info = {"x": xn.copy(), "u": u.copy(), "cost": cost, "violated": violated}
        return self.observe(xn), float(reward), violated, truncated, info


def start_state(env, options: dict[str, Any] | None) -> np.ndarray:
    """An episode's start: ``options["x0"]`` or the problem's ``x0``, plus the environment's
    Gaussian ``init_noise`` (drawn from its ``np_random``)."""
    x0 = env.problem.x0.copy() if not options or "x0" not in options else env.system.check_state(options["x0"])
    if env.init_noise > 0:
        x0 = x0 + env.np_random.normal(0.0, env.init_noise, size=x0.size)
    return np.array(x0, float)


def make_env(system: System, problem: OCP, plant: PlantOptions | None = None, p_plant=None,
             observation: Callable[[np.ndarray], np.ndarray] | None = None, bound_penalty: float = 100.0,
             init_noise: float = 0.0, horizon: float | None = None) -> OCPEnv:
    """A gymnasium environment of ``problem`` on ``system``'s plant.

    Parameters
    ----------
    system : System
        The plant (its numeric ``simulate``).
    problem : OCP
        The task: start ``x0``, stage cost, sampling time, control bounds (actions in ``[-1, 1]``
        are scaled to them), state bounds (leaving them terminates the episode with
        ``-bound_penalty``), horizon (the episode's length unless ``horizon`` is given).
    plant : PlantOptions, optional
        Structural differences of the plant (friction, masses, delay...).
    p_plant : array_like, optional
        The plant's parameters (default ``system.p0``), e.g. five times a model's damping.
    observation : callable, optional
        ``x -> observation`` (default: the state).
    bound_penalty, init_noise : float
        The penalty of leaving the state bounds; the standard deviation of a Gaussian
        perturbation of ``x0`` at each reset.
    horizon : float, optional
        Episode length in seconds (default: the problem's horizon).

    Returns
    -------
    OCPEnv
        Rewards ``-L(x_k, u_k) dt``; ``info`` holds the state ``x``, the control ``u``, the stage
        ``cost`` and whether a bound was ``violated``.
    """
    return OCPEnv(system, problem, plant=plant, p_plant=p_plant, observation=observation,
                  bound_penalty=bound_penalty, init_noise=init_noise, horizon=horizon)
