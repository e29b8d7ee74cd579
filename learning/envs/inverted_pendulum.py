"""``ocrl/InvertedPendulum-v0``: the motor-driven pendulum swing-up of the thesis's Chapter 5.

The thesis's Ch. 5.5.1: state ``[phi, phi_dot]`` (``phi = 0`` upright, start hanging at ``pi``),
voltage ``|U| <= 3 V`` (too weak to swing up in one go), reward
``-5 phi^2 - 0.1 phi_dot^2 - 0.01 U^2`` per 0.05 s step on the *next* state, 20 s episodes
(400 steps, then ``truncated``; there is no terminal failure). Actions are scaled to ``[-1, 1]``
(times 3 V). Observations are ``[sin phi, cos phi, phi_dot]`` for the reason given in
:mod:`ocrl.learning.envs.cart_pendulum` (the start is the wrap point); the reward uses the angle
wrapped into ``(-pi, pi]``. The plant's mass can differ from the nominal 0.055 kg through
``added_mass`` (the Ch. 5 "true" pendulum has 0.090 kg: ``added_mass=0.035``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl import models
from ocrl.learning.envs.cart_pendulum import wrap_angle
from ocrl.models.plant import PlantOptions

__all__ = ["InvertedPendulumEnv"]


class InvertedPendulumEnv(gym.Env):
    """The Ch. 5 pendulum swing-up as a gymnasium environment.

    Parameters
    ----------
    added_mass : float
        Mass (kg) added at the pendulum's centre of mass in the plant (0: the idealised model).
    episode_seconds : float
        Episode length (thesis: 20 s).
    dt : float
        Control period (thesis: 0.05 s).
    seed : int, optional
        Seed of the random generator (used only with ``init_noise > 0``).
    init_noise : float
        Standard deviation (rad) of a random initial angle offset from hanging.
    correction : callable, optional
        ``(x, u) -> dx`` added to the plant's next state (before the angle is wrapped): the
        augmented model ``f + D`` of a learned difference model (:mod:`ocrl.learning.diffmodel`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        added_mass: float = 0.0,
        episode_seconds: float = 20.0,
        dt: float = 0.05,
        seed: int | None = None,
        init_noise: float = 0.0,
        correction=None,
    ) -> None:
        super().__init__()
        self.correction = correction
        for name, v in (("added_mass", added_mass), ("init_noise", init_noise)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not np.isfinite(dt) or dt <= 0 or not np.isfinite(episode_seconds) or episode_seconds < dt:
            raise ValueError(
                f"need dt > 0 and episode_seconds >= dt, got dt={dt!r}, episode_seconds={episode_seconds!r}"
            )
        self.system = models.get_system("inverted_pendulum")
        self.u_max = float(self.system.u_max[0])
        self.dt = float(dt)
        self.max_steps = int(round(episode_seconds / dt))
        self.init_noise = float(init_noise)
        self.plant_options = PlantOptions(added_mass={"pendulum": float(added_mass)}) if added_mass else None
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        high = np.array([1.0, 1.0, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.x = np.array([np.pi, 0.0])
        self.k = 0
        if seed is not None:
            self.reset(seed=seed)

    @staticmethod
    def observe(x) -> np.ndarray:
        """``[sin phi, cos phi, phi_dot]``."""
        return np.array([np.sin(x[0]), np.cos(x[0]), x[1]], dtype=np.float32)

    def transition(self, x, u) -> np.ndarray:
        """The plant's next state from ``x`` under the voltage ``u`` (angle not wrapped)."""
        return self.system.simulate(x, u, self.dt, options=self.plant_options)

    @staticmethod
    def state_difference(a, b) -> np.ndarray:
        """``a - b`` with the angle difference wrapped into ``(-pi, pi]``."""
        d = np.asarray(a, float) - np.asarray(b, float)
        d[..., 0] = wrap_angle(d[..., 0])
        return d

    @staticmethod
    def reward_of(x_next, u) -> float:
        """``-5 phi'^2 - 0.1 phi_dot'^2 - 0.01 U^2`` with ``phi'`` wrapped."""
        phi = float(wrap_angle(x_next[0]))
        return float(-5.0 * phi**2 - 0.1 * x_next[1] ** 2 - 0.01 * float(u[0]) ** 2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        x0 = np.array([np.pi, 0.0])
        if options and "x0" in options:
            x0 = self.system.check_state(options["x0"]).copy()
        if self.init_noise > 0:
            x0 = x0 + np.array([self.np_random.normal(0.0, self.init_noise), 0.0])
        self.x = np.array([float(wrap_angle(x0[0])), x0[1]])
        self.k = 0
        return self.observe(self.x), {"x": self.x.copy()}

    def step(self, action):
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (1,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be one finite number in [-1, 1], got {action!r}")
        u = np.clip(a, -1.0, 1.0) * self.u_max
        xn = self.transition(self.x, u)
        if self.correction is not None:
            xn = xn + np.asarray(self.correction(self.x, u), float).reshape(xn.shape)
        xn[0] = float(wrap_angle(xn[0]))
        reward = self.reward_of(xn, u)
        self.x = xn
        self.k += 1
        truncated = self.k >= self.max_steps
        info = {"x": xn.copy(), "u": u.copy(), "cost": -reward, "violated": False}
        return self.observe(xn), reward, False, truncated, info
