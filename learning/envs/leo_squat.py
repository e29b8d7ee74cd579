"""Leo's squat as an episode and as a gymnasium environment with a nominal NMPC inside.

:class:`SquatEpisode` is the squat's bookkeeping, one plant step at a time: the plant (the
idealized model or one with Coulomb friction, springs, a delay, motor heating:
:data:`SQUAT_PLANTS`, :data:`SQUAT_VARIANTS`), setpoint switches, constraint violations and
falls. :class:`LeoSquatCompensationEnv` (registered as ``ocrl/LeoSquatCompensation-v0``) is the
environment an RL compensator learns ``u_RL`` in beside the NMPC (CAL, MPML; ``mode="rl"``: the
policy alone).

The episode starts at rest at one setpoint, aims at the other, and switches the setpoint
whenever the root point is within ``switch_tol`` of it; a fall (|torso pitch| > the task's fall
angle) ends it.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl.learning.compensators import COMPENSATION_MODES
from ocrl.models.heating import MotorHeating
from ocrl.models.plant import PlantOptions
from ocrl.models.system import System
from ocrl.ocp.problems.squat import LEO_SQUAT, LeoSquatTask, rest_pose, squat_functions

__all__ = [
    "SQUAT_PLANTS",
    "SQUAT_VARIANTS",
    "squat_plant",
    "squat_heating",
    "SquatEpisode",
    "LeoSquatCompensationEnv",
    "squat_observation",
    "episode_observation",
    "COMPENSATION_MODES",
]


#: The plants: the idealized model (no friction) and one with Coulomb friction
#: ``-0.2 tanh(2000 phid)`` in all joints. That friction is stiff near rest (eigenvalues of order
#: -1e5 /s on Leo's joint inertias), far outside RK4's stability at a 1 ms substep, so the plant
#: takes fixed 1 ms semi-implicit Euler steps with the friction linearly implicit
#: (``method="implicit-friction"``; how it compares with RK4 and Radau: the squat study's README).
SQUAT_PLANTS: dict[str, PlantOptions] = {
    "ideal": PlantOptions(),
    "coulomb": PlantOptions(coulomb=0.2, coulomb_k=2000.0, method="implicit-friction"),
}

#: Plant variants that ``+`` adds to a base plant (``"coulomb+springs+delay"``): the hip
#: springs of App. B.2, the control delay of Ch. 4.5.1 and motor heating (:class:`MotorHeating`).
SQUAT_VARIANTS = ("springs", "delay", "thermal")

#: App. B.2: torsion springs ``-K_hip (phi_hip - phi_hip_bar)`` in the hips, K_hip = 3.50 N m/rad,
#: unloaded at the hip angle of the upper setpoint (thesis 1.03 rad; ours at rest 0.996 rad).
HIP_SPRING = 3.5

#: Ch. 4.5.1: measurement, computation and actuation delay 13.0 +- 1.7 ms.
CONTROL_DELAY = 0.013

def _parse_plant(plant: str) -> tuple[str, tuple[str, ...]]:
    if not isinstance(plant, str):
        raise ValueError(f"a squat plant is a name such as 'coulomb+springs' or PlantOptions, got {plant!r}")
    base, *mods = plant.split("+")
    if base not in SQUAT_PLANTS:
        raise ValueError(f"unknown squat plant {plant!r}; choose one of {sorted(SQUAT_PLANTS)} or pass PlantOptions")
    bad = [m for m in mods if m not in SQUAT_VARIANTS]
    if bad:
        raise ValueError(f"unknown plant variant(s) {bad} in {plant!r}; variants are {SQUAT_VARIANTS}")
    if "thermal" in mods and base == "ideal":
        raise ValueError("'thermal' makes the Coulomb friction depend on temperature: use 'coulomb+thermal'")
    return base, tuple(mods)

@functools.cache
def _upper_hip_angle() -> float:
    return float(rest_pose(max(LEO_SQUAT.setpoints))[0][2])

def squat_plant(plant: str | PlantOptions) -> PlantOptions:
    """:class:`~ocrl.models.plant.PlantOptions` of a named plant (:data:`SQUAT_PLANTS`, with
    ``+``-joined :data:`SQUAT_VARIANTS`, e.g. ``"coulomb+springs+delay"``) or the options given.
    ``"thermal"`` is not in the options (see :func:`squat_heating`)."""
    if isinstance(plant, PlantOptions):
        return plant
    base, mods = _parse_plant(plant)
    opts = SQUAT_PLANTS[base]
    if "springs" in mods:
        opts = replace(opts, spring=(("hip", HIP_SPRING, _upper_hip_angle()),))
    if "delay" in mods:
        opts = replace(opts, delay=CONTROL_DELAY)
    return opts

def squat_heating(plant: str | PlantOptions) -> MotorHeating | None:
    """The motor heating of a named plant with ``"thermal"`` (default :class:`MotorHeating`), else None."""
    if isinstance(plant, PlantOptions):
        return None
    return MotorHeating() if "thermal" in _parse_plant(plant)[1] else None

class SquatEpisode:
    """The squat episode's bookkeeping, one plant step at a time (shared by :func:`run_squat` and
    the RL environments of :mod:`ocrl.learning.compensators`).

    ``reset`` puts the robot at rest at a setpoint aiming at the other; ``step(u)`` advances the
    plant by one sample, counts constraint violations, switches the setpoint when the root point
    is within ``switch_tol`` of it and detects a fall (which ends the episode).

    Parameters
    ----------
    system : System
        The plant's rigid-body model (:func:`squat_system`).
    plant : str or PlantOptions
        ``"ideal"``, ``"coulomb"``, optionally with ``+springs``, ``+delay``, ``+thermal``.
    task : LeoSquatTask
    heating : MotorHeating, optional
        Motor temperatures and temperature-dependent friction (default: the plant name's).
        ``temperature`` holds the ankle, knee and hip motors' (degC); they persist over resets.
    """

    def __init__(
        self,
        system: System,
        plant: str | PlantOptions = "ideal",
        task: LeoSquatTask = LEO_SQUAT,
        heating: MotorHeating | None = None,
    ) -> None:
        self.system, self.task = system, task
        self.options = squat_plant(plant)
        self.plant = plant
        self.heating = heating if heating is not None else squat_heating(plant)
        self.fn = squat_functions(system, task)
        self._q_lo, self._q_hi = system.x_min[: system.nq], system.x_max[: system.nq]
        self.x = None
        self.temperature = None
        if self.heating is not None:
            names = system.joint_names
            self._c_nominal = self.options.joint_vector(self.options.coulomb, names, "coulomb")
            par = system.params
            self._k_motor = par.k_tau * par.k_gear
            self._resistance = par.resistance
            t0 = self.heating.t_ambient if self.heating.t_start is None else self.heating.t_start
            self.temperature = np.full(3, float(t0))

    @property
    def augmented(self) -> np.ndarray:
        """``[q, v, h_bar]``: what the controller sees."""
        return np.concatenate([self.x, [self.h_bar]])

    def reset(self, start: str, temperature: float | None = None) -> np.ndarray:
        """Rest at the ``"lower"`` or ``"upper"`` setpoint, aiming at the other; returns the
        augmented state. ``temperature`` (degC) sets the motors' (with heating; else kept)."""
        if start not in ("lower", "upper"):
            raise ValueError(f"start must be 'lower' or 'upper', got {start!r}")
        if temperature is not None:
            if self.heating is None:
                raise ValueError("temperature given but the plant has no motor heating (use '...+thermal')")
            if not np.isfinite(temperature):
                raise ValueError(f"temperature must be finite, got {temperature!r}")
            self.temperature = np.full(3, float(temperature))
        lo, hi = self.task.setpoints
        self.x, _ = rest_pose(lo if start == "lower" else hi, self.system, self.task)
        self.h_bar = hi if start == "lower" else lo
        self.start = start
        self.k = 0
        self.switches: list[int] = []
        self.fell = False
        self.u_prev = None
        self.violations = {"support": 0, "support_max": 0.0, "joint_limits": 0, "joint_limits_max": 0.0}
        return self.augmented

    def stage_cost(self, x, u, h_bar) -> float:
        """The NMPC stage cost ``L(x, u)`` with setpoint ``h_bar``."""
        return float(self.fn["L"](x, u, h_bar))

    def step(self, u) -> dict[str, Any]:
        """Apply ``u`` for one sample. Returns ``{"x", "h_bar", "L", "switched", "fell",
        "violated"}``: the new plant state, the setpoint aimed at next, the stage cost of this step
        (state before the step, ``u``, this step's setpoint), and the step's events."""
        if self.x is None:
            raise RuntimeError("call reset() before step()")
        if self.fell:
            raise RuntimeError("the robot fell: reset() before stepping again")
        u = self.system.check_control(u)
        task, nq = self.task, self.system.nq
        L = self.stage_cost(self.x, u, self.h_bar)
        options = self.options
        if self.heating is not None:
            c = self._c_nominal.copy()
            c[:3] = self.heating.friction(c[:3], self.temperature)
            options = replace(options, coulomb=tuple(zip(self.system.joint_names, c.tolist(), strict=True)))
        x_next = self.system.simulate(
            self.x, u, task.dt, options=options, u_prev=u if self.u_prev is None else self.u_prev
        )
        if self.heating is not None:
            w = 0.5 * (self.x[nq : nq + 3] + x_next[nq : nq + 3])
            current = (np.asarray(u[:3], float) - self._k_motor * w) / self._resistance
            self.temperature = self.heating.update(self.temperature, current**2 * self._resistance, task.dt)
        q = x_next[:nq]
        v = self.violations
        s = np.asarray(self.fn["support"](q)).ravel()
        violated = False
        if s.min() < -1e-9:
            v["support"] += 1
            v["support_max"] = max(v["support_max"], float(-s.min()))
            violated = True
        lim = max(float(np.max(self._q_lo - q)), float(np.max(q - self._q_hi)))
        if lim > 1e-9:
            v["joint_limits"] += 1
            v["joint_limits_max"] = max(v["joint_limits_max"], lim)
            violated = True
        switched = abs(float(self.fn["height"](q)) - self.h_bar) <= task.switch_tol
        if switched:
            self.switches.append(self.k)
            lo, hi = task.setpoints
            self.h_bar = lo if self.h_bar == hi else hi
        self.fell = abs(float(self.fn["pose"](q))) > task.fall_angle
        self.x, self.u_prev = x_next, u
        self.k += 1
        return {"x": x_next, "h_bar": self.h_bar, "L": L, "switched": switched, "fell": self.fell, "violated": violated}


#: Temperature scale of the observation: ``(T_knee - T_ambient) / 20 K``.
TEMPERATURE_SCALE = 20.0


def squat_observation(x_aug, task=None, temperature: float | None = None, t_ambient: float = 25.0) -> np.ndarray:
    """The RL observation of the squat: ``[q (4), v (4) / 5, (h_bar - mid) / half]`` (the
    setpoint as -1 / +1 for the lower / upper one; rates divided by 5 rad/s, their order in a squat),
    float32. With the knee motors' ``temperature`` (degC, plants with motor heating) a tenth
    entry ``(temperature - t_ambient) / 20`` (the thesis's RL state holds it, Ch. 4.5.1)."""
    task = task or LEO_SQUAT
    x = np.asarray(x_aug, float).reshape(-1)
    if x.shape != (9,):
        raise ValueError(f"the squat's augmented state [q, v, h_bar] has 9 entries, got shape {x.shape}")
    lo, hi = task.setpoints
    h = (x[8] - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    extra = [] if temperature is None else [(float(temperature) - t_ambient) / TEMPERATURE_SCALE]
    return np.concatenate([x[:4], x[4:8] / 5.0, [h], extra]).astype(np.float32)


def episode_observation(episode, x_aug=None) -> np.ndarray:
    """:func:`squat_observation` of a :class:`ocrl.learning.envs.leo_squat.SquatEpisode` (with its knee motors'
    temperature when the plant heats them); ``x_aug`` defaults to the episode's augmented state."""
    xa = episode.augmented if x_aug is None else x_aug
    if episode.heating is None:
        return squat_observation(xa, episode.task)
    return squat_observation(xa, episode.task, float(episode.temperature[1]), episode.heating.t_ambient)


class LeoSquatCompensationEnv(gym.Env):
    """Leo's squat with a nominal NMPC inside: the agent's action is the compensation ``u_RL``.

    One step: ``u_hat = NMPC([x, h_bar])``, ``u = clip(u_hat + u_rl_max a, +-u_max)``, the plant
    advances 33.3 ms (:class:`ocrl.learning.envs.leo_squat.SquatEpisode`: setpoint switches, violations, falls).
    Reward (before ``reward_scale``): CAL ``-L(x', u)`` (the NMPC's stage cost at the new state,
    this step's setpoint); MPML ``-||phi' - phi_hat'||_2`` over the leg joints (ankle, knee, hip),
    ``phi_hat'`` the idealized model's prediction from ``(x, u_hat)``; ``"rl"`` (no NMPC):
    ``-L(x', u)``. A fall (|torso pitch| > 57.3 deg) terminates the episode with
    ``fall_reward`` (thesis: none, NMPC keeps the robot up); 15 s truncate it. Episodes start at
    rest at a random setpoint.

    With a heating plant (``"coulomb+thermal"``) the observation ends with the knee motors'
    temperature, which persists over resets (``reset(options={"temperature": T})`` sets it).

    ``info``: the plant state ``x``, ``u``, ``u_nominal``, ``u_rl``, ``L``, ``mismatch`` (the
    MPML error), ``fell``, ``violated`` (centre of mass off the foot or a joint limit passed),
    ``switched``, ``nominal_success``.

    ``split_at_switch=True`` ends an episode (as a truncation) at each setpoint switch: the step
    returns the observation with the setpoint just reached, the learner bootstraps from it, and
    the next ``reset()`` continues from the same plant state with the new setpoint (the 15 s clock
    runs on; only a fall or the end of the 15 s starts a new squat episode). So a CAL / plain-RL
    learner's return is the cost-to-go of the reach in progress with the setpoint held fixed,
    which is what the NMPC minimises. Without the split the value of reaching a setpoint includes
    the large costs of the next reach that the switch starts, and a discounted ``-L`` learner is
    paid to hover just outside the switching window (``±0.01 m``) instead of reaching it.
    (MPML's reward does not depend on the setpoint, so there it changes nothing of substance.)

    Parameters
    ----------
    mode : {"cal", "mpml", "rl"}
    plant : {"ideal", "coulomb"} or PlantOptions
    u_rl_max : float
        Volts of a full action.
    reward_scale : float
        Factor on the reward.
    fall_reward : float
    seed : int, optional
    nominal_kwargs : dict, optional
        Keyword arguments of :func:`ocrl.ocp.problems.squat.squat_nmpc`.
    split_at_switch : bool
        One learner episode per reach (see above).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        mode: str = "mpml",
        plant="coulomb",
        u_rl_max: float = 10.0,
        reward_scale: float = 1.0,
        fall_reward: float = 0.0,
        seed: int | None = None,
        nominal_kwargs: dict | None = None,
        split_at_switch: bool = False,
    ) -> None:
        from ocrl.ocp.problems.squat import squat_nmpc, squat_system

        super().__init__()
        if mode not in COMPENSATION_MODES:
            raise ValueError(f"mode must be one of {COMPENSATION_MODES}, got {mode!r}")
        for name, v in (("u_rl_max", u_rl_max), ("reward_scale", reward_scale)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        self.mode, self.task = mode, LEO_SQUAT
        self.system = squat_system()
        self.episode = SquatEpisode(self.system, plant, self.task)
        self.nominal = None if mode == "rl" else squat_nmpc(system=self.system, **(nominal_kwargs or {}))
        self.u_rl_max, self.u_max = float(u_rl_max), self.task.u_max
        self.reward_scale, self.fall_reward = float(reward_scale), float(fall_reward)
        self.max_steps = self.task.n_steps
        self.split_at_switch = bool(split_at_switch)
        self._continue = False  # the last episode ended at a switch: reset() goes on from there
        nu = self.system.nu
        self.action_space = spaces.Box(-1.0, 1.0, shape=(nu,), dtype=np.float32)
        n_obs = 9 if self.episode.heating is None else 10
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float32)
        if seed is not None:
            self.reset(seed=seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self._continue and not (options or {}).get("start"):
            self._continue = False
            return self._obs(self.episode.augmented), {"x": self.episode.x.copy(), "start": "continued"}
        self._continue = False
        start = (options or {}).get("start") or ("lower" if self.np_random.random() < 0.5 else "upper")
        xa = self.episode.reset(start, (options or {}).get("temperature"))
        if self.nominal is not None:
            self.nominal.reset(xa)
        return self._obs(xa), {"x": self.episode.x.copy(), "start": start}

    def _obs(self, xa) -> np.ndarray:
        return episode_observation(self.episode, xa)

    def step(self, action):
        a = np.asarray(action, float).reshape(-1)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.action_space.shape[0]} finite numbers in [-1, 1], got {action!r}")
        ep = self.episode
        xa = ep.augmented
        x, h_bar = ep.x.copy(), ep.h_bar
        if self.nominal is not None:
            u_hat = np.asarray(self.nominal(xa, ep.k * self.task.dt), float)
            nominal_ok = bool(self.nominal.stats.get("success", True))
        else:
            u_hat, nominal_ok = np.zeros_like(a), True
        u_rl = self.u_rl_max * np.clip(a, -1.0, 1.0)
        u = np.clip(u_hat + u_rl, -self.u_max, self.u_max)
        ev = ep.step(u)
        L_next = ep.stage_cost(ev["x"], u, h_bar)
        mismatch = float("nan")
        if self.mode == "mpml":
            pred = self.system.simulate(x, u_hat, self.task.dt)  # the idealized model, nominal control
            mismatch = float(np.linalg.norm(ev["x"][:3] - pred[:3]))
            reward = -mismatch
        else:
            reward = -L_next
        terminated = bool(ev["fell"])
        if terminated:
            reward += self.fall_reward
        truncated = (not terminated) and ep.k >= self.max_steps
        obs = self._obs(ep.augmented)
        if self.split_at_switch and ev["switched"] and not terminated and not truncated:
            truncated = self._continue = True
            obs = self._obs(np.concatenate([ev["x"], [h_bar]]))  # the setpoint just reached
        info = {
            "x": ev["x"].copy(),
            "u": u,
            "u_nominal": u_hat,
            "u_rl": u_rl,
            "L": L_next,
            "mismatch": mismatch,
            "fell": ev["fell"],
            "violated": ev["violated"],
            "switched": ev["switched"],
            "temperature": None if ep.temperature is None else ep.temperature.copy(),
            "nominal_success": nominal_ok,
        }
        return obs, float(self.reward_scale * reward), terminated, truncated, info
