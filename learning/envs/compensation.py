"""``make_compensation_env``: an RL compensator's environment for any controller, System and problem.

One step: the nominal controller gives ``u_hat = controller(x, t)``; the agent's action ``a`` in
``[-1, 1]`` adds ``u_rl = u_rl_max a``; the plant (``system.simulate`` with the plant's
parameters and :class:`~ocrl.models.PlantOptions`) advances with ``u = clip(u_hat + u_rl)``. The
reward is the thesis's (Ch. 4):

* ``"cal"``: ``-L(x', u) dt``, the problem's own stage cost at the new state (what the nominal
  controller minimises, now on the real plant);
* ``"mpml"``: ``-||x'_S - x_hat'_S||``, with ``x_hat'`` the *model's* one-step prediction from
  ``(x, u_hat)`` (the problem's parameters, no plant options) over the states ``S`` (default: the
  positions): the agent learns to make the plant behave as the controller expects;
* ``"rl"``: no nominal controller, ``u = u_rl`` and ``-L(x', u) dt`` (the plain-RL baseline).

Leaving the problem's state bounds terminates the episode with ``-bound_penalty``; the problem's
horizon (or ``horizon``) truncates it. :class:`~ocrl.learning.compensators.CompensatedController`
runs the trained policy beside the same controller in a closed loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl.learning.compensators import COMPENSATION_MODES, CompensatedController
from ocrl.learning.envs.generic import start_state
from ocrl.models import PlantOptions, System
from ocrl.ocp import OCP

__all__ = ["CompensationEnv", "make_compensation_env"]


class CompensationEnv(gym.Env):
    """A nominal controller on a System's plant, the agent's action its compensation (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, system: System, problem: OCP, controller=None, mode: str = "mpml",
                 plant: PlantOptions | None = None, p_plant=None, u_rl_max=None,
                 observation: Callable[[np.ndarray], np.ndarray] | None = None,
                 mismatch_states: Sequence[int] | None = None, bound_penalty: float = 100.0,
                 init_noise: float = 0.0, horizon: float | None = None, reward_scale: float = 1.0) -> None:
        super().__init__()
        if not isinstance(system, System) or not isinstance(problem, OCP):
            raise TypeError("make_compensation_env(system, problem, controller): an ocrl.models.System and an "
                            "ocrl.ocp.OCP")
        if (system.nx, system.nu) != (problem.nx, problem.nu):
            raise ValueError(f"the problem is for nx={problem.nx}, nu={problem.nu}; {system.name} has "
                             f"nx={system.nx}, nu={system.nu}")
        if mode not in COMPENSATION_MODES:
            raise ValueError(f"mode must be one of {COMPENSATION_MODES}, got {mode!r}")
        if (controller is None) != (mode == "rl"):
            raise ValueError('mode="rl" has no nominal controller (controller=None); "cal" and "mpml" need one')
        if not (np.isfinite(bound_penalty) and bound_penalty >= 0 and np.isfinite(init_noise) and init_noise >= 0):
            raise ValueError(f"bound_penalty and init_noise must be finite and >= 0, got {bound_penalty}, {init_noise}")
        self.system, self.problem, self.controller, self.mode = system, problem, controller, mode
        self.plant = plant
        self.p_plant = system.p0.copy() if p_plant is None else system.check_params(p_plant).copy()
        self.dt = problem.dt
        self.max_steps = int(round((problem.horizon if horizon is None else horizon) / self.dt))
        if self.max_steps < 1:
            raise ValueError(f"horizon {horizon} is shorter than one sample of {self.dt} s")
        self.bound_penalty, self.init_noise = float(bound_penalty), float(init_noise)
        if not (np.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be a positive number, got {reward_scale!r}")
        self.reward_scale = float(reward_scale)
        nq = system.nx // 2
        self.mismatch_states = np.arange(nq) if mismatch_states is None else np.asarray(mismatch_states, int)
        if self.mismatch_states.size == 0 or self.mismatch_states.min() < 0 or self.mismatch_states.max() >= system.nx:
            raise ValueError(f"mismatch_states must be state indices in 0..{system.nx - 1}, got {mismatch_states!r}")
        # the compensated control law (it checks the controller's protocol), the same object the
        # closed loop runs with the trained policy
        self._law = CompensatedController(controller, lambda obs: np.zeros(problem.nu), mode=mode,
                                          u_max=problem.u_max, u_min=problem.u_min, u_rl_max=u_rl_max,
                                          nu=problem.nu, observation=observation)
        self._stage = problem.stage_function()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(problem.nu,), dtype=np.float32)
        n_obs = self.observe(problem.x0).size
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float32)
        self.x = problem.x0.copy()
        self.k = 0

    @property
    def u_rl_max(self) -> np.ndarray:
        """Control per unit action."""
        return self._law.u_rl_max

    def observe(self, x) -> np.ndarray:
        return np.asarray(self._law.observation(x), dtype=np.float32).reshape(-1)

    def policy_controller(self, policy) -> CompensatedController:
        """The trained ``policy`` beside this environment's controller, as one controller for closed loops."""
        law = self._law
        return CompensatedController(self.controller, policy, mode=self.mode, u_max=law.u_max, u_min=law.u_min,
                                     u_rl_max=law.u_rl_max, nu=law.nu, observation=law.observation)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x, self.k = start_state(self, options), 0
        self._law.reset(self.x)
        return self.observe(self.x), {"x": self.x.copy()}

    def step(self, action):
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (self.problem.nu,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.problem.nu} finite numbers in [-1, 1], got {action!r}")
        t = self.k * self.dt
        law = self._law
        u_hat = np.zeros(law.nu) if self.controller is None else np.asarray(self.controller(self.x, t), float)
        nominal_ok = True if self.controller is None else bool(self.controller.stats.get("success", True))
        u_rl = law.u_rl_max * np.clip(a, -1.0, 1.0)
        u = np.minimum(np.maximum(u_hat + u_rl, law.u_min), law.u_max)
        xn = self.system.simulate(self.x, u, self.dt, p=self.p_plant, options=self.plant)
        L = self._stage(xn, u, (self.k + 1) * self.dt) * self.dt
        mismatch = float("nan")
        if self.mode == "mpml":
            pred = self.system.simulate(self.x, u_hat, self.dt, p=self.problem.p)  # the model, nominal control
            mismatch = float(np.linalg.norm(xn[self.mismatch_states] - pred[self.mismatch_states]))
            reward = -mismatch
        else:
            reward = -L
        violated = bool(np.any((xn < self.problem.x_min) | (xn > self.problem.x_max)))
        if violated:
            reward -= self.bound_penalty
        self.x, self.k = xn, self.k + 1
        truncated = (not violated) and self.k >= self.max_steps
        info = {"x": xn.copy(), "u": u, "u_nominal": u_hat, "u_rl": u_rl, "L": L, "mismatch": mismatch,
                "violated": violated, "nominal_success": nominal_ok}
        return self.observe(xn), float(self.reward_scale * reward), violated, truncated, info


def make_compensation_env(system: System, problem: OCP, controller=None, mode: str = "mpml", *,
                          plant: PlantOptions | None = None, p_plant=None, u_rl_max=None,
                          observation: Callable[[np.ndarray], np.ndarray] | None = None,
                          mismatch_states: Sequence[int] | None = None, bound_penalty: float = 100.0,
                          init_noise: float = 0.0, horizon: float | None = None,
                          reward_scale: float = 1.0) -> CompensationEnv:
    """The gymnasium environment in which an RL agent learns to compensate ``controller``.

    Parameters
    ----------
    system : System
        The plant (its numeric ``simulate``) and the model's one-step prediction (MPML).
    problem : OCP
        The task (start, stage cost, sampling time, control and state bounds, horizon, the
        model's parameters ``p``); usually the one ``controller`` solves.
    controller : Controller, optional
        The nominal controller (``None`` with ``mode="rl"``), called with the plant's state.
    mode : {"cal", "mpml", "rl"}
        The reward (see the module docstring).
    plant : PlantOptions, optional
        What the plant has and the model lacks (friction, masses, delay...).
    p_plant : array_like, optional
        The plant's parameters (default ``system.p0``).
    u_rl_max : float or array_like, optional
        Control per unit action (default: half the range of the problem's control bounds).
    observation : callable, optional
        ``x -> observation`` (default: the state).
    mismatch_states : sequence of int, optional
        The states MPML compares (default: the positions, the first half of the state).
    bound_penalty, init_noise, horizon
        As :func:`ocrl.learning.envs.make_env`.
    reward_scale : float
        Factor on the rewards (MPML's are the size of one sample's prediction error: small).

    Returns
    -------
    CompensationEnv
        ``info`` holds ``x``, ``u``, ``u_nominal``, ``u_rl``, the stage cost ``L``, the MPML
        ``mismatch``, ``violated`` and ``nominal_success``; :meth:`CompensationEnv.policy_controller`
        gives the closed-loop controller of a trained policy.
    """
    return CompensationEnv(system, problem, controller, mode, plant=plant, p_plant=p_plant, u_rl_max=u_rl_max,
                           observation=observation, mismatch_states=mismatch_states, bound_penalty=bound_penalty,
                           init_noise=init_noise, horizon=horizon, reward_scale=reward_scale)
