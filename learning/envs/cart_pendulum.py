"""``ocrl/CartPendulumSwingUp-v0``: the thesis's RL formulation of the cart-pendulum swing-up.

The thesis's Ch. 3.4: the plant is :meth:`ocrl.models.System.simulate` (Pinocchio, RK4 at 5 ms) with the
pendulum friction ``mu``; one step is ``T_s = 0.05 s`` of zero-order-hold force; an episode is 5 s
(100 steps, then ``truncated``). Reward

* ``-1000`` and ``terminated`` when the next state leaves the cart limits ``|s| <= 2.4 m``
  (absorbing);
* otherwise ``-L(x', u) + Psi(x, x')`` with the stage cost ``L`` of the swing-up (W, V of the swing-up task) and
  the potential-based shaping ``Psi = gamma P(x') - P(x)``, ``P(x) = -psi ||W x||_1`` (psi = 20,
  App. B.1). Shaping of this form leaves the optimal policy unchanged (Ng et al. 1999); its sign
  rewards approaching the goal.

Actions are scaled to ``[-1, 1]`` (times 150 N). Observations are ``[s / 2.4, sin phi, cos phi,
s_dot / 5, phi_dot / 10]``: the angle enters as its sine and cosine because the task starts
exactly at the wrap point ``phi = pi`` - a wrapped angle would jump between ``+pi`` and ``-pi``
there, which a function approximator sees as two far-apart states; positions and rates are
divided by their typical ranges (:data:`OBSERVATION_SCALE`: cart limit, rates of a swing-up) so
every input of a network with default initialisation is of order one. The raw state (``info["x"]``, angle wrapped
into ``(-pi, pi]`` so the cost stays periodic), the un-shaped cost term ``info["cost"] = L(x', u)``
and the constraint flag ``info["violated"]`` come with every step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl import models
from ocrl.models.plant import PlantOptions
from ocrl.ocp.problems.swingup import SWINGUP, SwingUpTask

__all__ = [
    "CartPendulumSwingUpEnv",
    "wrap_angle",
    "swingup_observation",
    "swingup_trajectory_cost",
    "mirror_swingup",
    "OBSERVATION_SCALE",
]

#: Divisors of ``[s, sin phi, cos phi, s_dot, phi_dot]`` in the observation: the cart limit (m),
#: and cart and pendulum rates of the order a swing-up reaches (OC: |s_dot| <= 2.8 m/s,
#: |phi_dot| <= 6.8 rad/s).
OBSERVATION_SCALE = np.array([2.4, 1.0, 1.0, 5.0, 10.0])


def wrap_angle(a):
    """Wrap an angle (or array of angles) into ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)


def swingup_observation(x) -> np.ndarray:
    """The observation ``[s, sin phi, cos phi, s_dot, phi_dot] / OBSERVATION_SCALE`` of the state
    ``x = [s, phi, s_dot, phi_dot]``."""
    x = np.asarray(x, float)
    obs = np.array([x[0], np.sin(x[1]), np.cos(x[1]), x[2], x[3]]) / OBSERVATION_SCALE
    return obs.astype(np.float32)


def mirror_swingup(x) -> np.ndarray:
    """The mirror image ``(-s, 2 pi - phi, -s_dot, -phi_dot)`` of swing-up states ``x`` (K, 4)
    (angle unwrapped from ``pi``); the forces mirror to ``-F``. It has the same dynamics and cost."""
    x = np.asarray(x, float)
    return np.column_stack([-x[:, 0], 2 * np.pi - x[:, 1], -x[:, 2], -x[:, 3]])


def swingup_trajectory_cost(x, u, task: SwingUpTask = SWINGUP) -> float:
    """The swing-up's trajectory cost (3.6) of a run, as the regret study measures it.

    As for OC and NMPC the angle is continuous along the run (unwrapped: a full turn costs), and
    upright may be reached on either side (``0`` or ``2 pi`` from the hanging start): the cheaper
    of the two readings counts (a mirrored swing-up costs what its mirror image in OC's direction
    costs).

    Parameters
    ----------
    x : array_like, shape (K + 1, 4)
        States from the start (angle wrapped or not).
    u : array_like, shape (K,) or (K, 1)
        Forces (N).
    task : SwingUpTask
    """
    from ocrl.ocp.cost import trajectory_cost

    x = np.array(x, float).reshape(-1, 4)
    u = np.asarray(u, float).reshape(-1, 1)
    x[:, 1] = np.unwrap(x[:, 1])
    x[:, 1] += 2 * np.pi * np.round((np.pi - x[0, 1]) / (2 * np.pi))  # measured from the hanging pi
    mirrored = mirror_swingup(x)
    g, dt = task.gamma, task.dt
    return min(trajectory_cost(x, u, task.cost, g, dt), trajectory_cost(mirrored, -u, task.cost, g, dt))


class CartPendulumSwingUpEnv(gym.Env):
    """The cart-pendulum swing-up as a gymnasium environment (see the module docstring).

    Parameters
    ----------
    mu : float
        Viscous friction coefficient of the pendulum joint of the *plant* (N s m^-2), ``>= 0``.
    shaping_weight : float
        ``psi`` of the potential ``P(x) = -psi ||W x||_1`` (0 disables shaping).
    seed : int, optional
        Seed of the environment's random generator (used only with ``init_noise > 0``).
    init_noise : float
        Standard deviation of a Gaussian perturbation of the initial state (0: the thesis's fixed
        start ``[0, pi, 0, 0]``).
    random_start_prob : float
        Probability that an episode starts from a uniformly random state instead, drawn from
        ``[-b, b]`` with ``b = random_start_box`` (default: ``s`` in [-1, 1] m, ``phi`` in
        (-pi, pi], ``s_dot`` in [-1, 1] m/s, ``phi_dot`` in [-2, 2] rad/s; changed during
        training by :meth:`set_start_box`, e.g. by a start-state curriculum):
        "exploring starts" for *training*, so the learner visits the upright region early instead
        of first having to discover the swing-up from the bottom. Assessment always uses the
        fixed start.
    task : SwingUpTask
        Cost weights, discount, sampling time, horizon and limits (default: the thesis's numbers).
    plant_options : PlantOptions, optional
        Further structural plant differences (added masses, Coulomb friction...).
    crash_reward : float
        Reward of leaving the cart limits (thesis: -1000).
    compiled_plant : bool
        Step the plant with :meth:`ocrl.models.System.plant_step` (the nominal plant compiled:
        no Python RK4 loop, equal to :meth:`~ocrl.models.System.simulate` to ~1e-15) instead of
        ``simulate``. Off by default: the RL runs recorded so far were trained on ``simulate``,
        and which seeds of a training reach a given regret changes with such rounding
        differences (see the swing-up study's "Faster training?").
    """

    metadata = {"render_modes": []}
    #: The task's mirror symmetry on observations and actions: ``s, phi, s_dot, phi_dot, F ->
    #: -s, -phi, -s_dot, -phi_dot, -F`` leaves the dynamics, the cost, the shaping and the
    #: hanging start unchanged (used by :class:`ocrl.learning.buffers.MirroredReplayBuffer`).
    mirror_signs = (np.array([-1.0, -1.0, 1.0, -1.0, -1.0]), np.array([-1.0]))

    def __init__(
        self,
        mu: float = 0.0,
        shaping_weight: float = 20.0,
        seed: int | None = None,
        init_noise: float = 0.0,
        random_start_prob: float = 0.0,
        random_start_box=(1.0, np.pi, 1.0, 2.0),
        task: SwingUpTask = SWINGUP,
        plant_options: PlantOptions | None = None,
        crash_reward: float = -1000.0,
        compiled_plant: bool = False,
    ) -> None:
        super().__init__()
        for name, v in (("mu", mu), ("shaping_weight", shaping_weight), ("init_noise", init_noise)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 <= random_start_prob <= 1.0:
            raise ValueError(f"random_start_prob must be in [0, 1], got {random_start_prob!r}")
        self.random_start_prob = float(random_start_prob)
        self.task = task
        self.set_start_box(random_start_box)
        self.system = models.get_system("cart_pendulum")
        self.mu = float(mu)
        self.p = np.array([self.mu])
        self.psi = float(shaping_weight)
        self.init_noise = float(init_noise)
        self.cost = task.cost
        self.plant_options = plant_options
        self._plant_step = None
        self.compiled_plant = bool(compiled_plant)
        self.crash_reward = float(crash_reward)
        self.max_steps = task.n_intervals
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        high = np.array([np.inf, 1.0, 1.0, np.inf, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._w_abs = np.abs(np.diag(task.W))
        self.x = task.x0.copy()
        self.k = 0
        if seed is not None:
            self.reset(seed=seed)

    def set_start_box(self, box) -> None:
        """Set the half-widths ``[s, phi, s_dot, phi_dot]`` of the random starts (next resets).

        Raises ``ValueError`` unless they are 4 finite numbers >= 0 with ``s`` inside the cart limit.
        """
        b = np.asarray(box, float).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)) or np.any(b < 0) or b[0] >= self.task.s_max:
            raise ValueError(
                "random_start_box must be 4 half-widths >= 0 for [s, phi, s_dot, phi_dot] with "
                f"s < {self.task.s_max}, got {box!r}"
            )
        self.random_start_box = b

    def potential(self, x) -> float:
        """``P(x) = -psi ||W x||_1`` (angle wrapped)."""
        x = np.asarray(x, float).copy()
        x[1] = wrap_angle(x[1])
        return -self.psi * float(self._w_abs @ np.abs(x))

    def trajectory_cost(self, x, u) -> float:
        """The task's trajectory cost (3.6) of an episode (:func:`swingup_trajectory_cost`): ``x``
        the states from the reset on (``info["x"]``, K+1 of them), ``u`` the forces applied
        (``info["u"]``, K). What :class:`ocrl.learning.callbacks.KeepBestPolicy` ranks policies by."""
        return swingup_trajectory_cost(x, u, self.task)

    def action_to_force(self, action) -> np.ndarray:
        """The force (N) of an action in ``[-1, 1]`` (clipped into that range first)."""
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"action must have shape (1,), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a}")
        return np.clip(a, -1.0, 1.0) * self.task.f_max

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        x0 = (
            self.task.x0.copy() if not options or "x0" not in options else self.system.check_state(options["x0"]).copy()
        )
        if self.random_start_prob > 0 and self.np_random.random() < self.random_start_prob:
            x0 = self.np_random.uniform(-self.random_start_box, self.random_start_box)
        elif self.init_noise > 0:
            x0 = x0 + self.np_random.normal(0.0, self.init_noise, size=4) * np.array([0.1, 1.0, 0.1, 1.0])
            x0[0] = np.clip(x0[0], -self.task.s_max + 0.1, self.task.s_max - 0.1)
        self.x = x0
        self.x[1] = wrap_angle(self.x[1])
        self.k = 0
        return swingup_observation(self.x), {"x": self.x.copy()}

    def step(self, action):
        u = self.action_to_force(action)
        x = self.x
        if not self.compiled_plant:
            xn = self.system.simulate(x, u, self.task.dt, p=self.p, options=self.plant_options)
        else:
            if self._plant_step is None or self._plant_step[0] is not self.plant_options:
                # System.simulate, compiled when the plant is nominal (RL steps it 10^5 times)
                self._plant_step = (self.plant_options, self.system.plant_step(self.task.dt, self.plant_options))
            xn = self._plant_step[1](x, u, self.p)
        xn[1] = wrap_angle(xn[1])
        self.k += 1
        violated = bool(abs(xn[0]) > self.task.s_max)
        cost = self.cost(xn, u)
        if violated:
            reward = self.crash_reward
        else:
            reward = -cost + self.task.gamma * self.potential(xn) - self.potential(x) if self.psi else -cost
        self.x = xn
        terminated = violated
        truncated = (not terminated) and self.k >= self.max_steps
        info = {"x": xn.copy(), "u": u.copy(), "cost": cost, "violated": violated}
        return swingup_observation(xn), float(reward), terminated, truncated, info
