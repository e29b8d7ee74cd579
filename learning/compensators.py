"""RL compensators beside a nominal controller (thesis Ch. 4): CAL and MPML.

RL never replaces the controller here: it learns a compensating control ``u_RL`` that is added
to the nominal controller's ``u_hat`` (any controller of the protocol, e.g. the squat's RTI
NMPC), ``u = clip(u_hat + u_RL, +-u_max)``. The two ways of rewarding it:

* **CAL** (Compensatory Action Learning): ``r = -L(x', u)``, the nominal controller's own stage
  cost: RL improves what the NMPC optimises, on the real plant;
* **MPML** (Model-Plant Mismatch Learning): ``r = -||phi' - phi_hat'||_2`` with
  ``phi_hat'`` the nominal model's one-step prediction from ``(x, u_hat)``: RL makes the real
  plant behave like the model under the nominal control, so the NMPC's predictions come true.

:class:`CompensatedController` is the controller (for closed loops and benchmarks),
:class:`LeoSquatCompensationEnv` (registered as ``ocrl/LeoSquatCompensation-v0``) the
gymnasium environment an SB3 algorithm learns ``u_RL`` in: plant + nominal NMPC + squat task.
``mode="rl"`` drops the NMPC (``u = u_RL``, reward ``-L``): the plain-RL baseline of Fig. 4.4.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl.ocp.controller import ControllerBase, check_controller

__all__ = [
    "CompensatedController",
    "LeoSquatCompensationEnv",
    "squat_observation",
    "episode_observation",
    "COMPENSATION_MODES",
]

COMPENSATION_MODES = ("cal", "mpml", "rl")


#: Temperature scale of the observation: ``(T_knee - T_ambient) / 20 K``.
TEMPERATURE_SCALE = 20.0


def squat_observation(x_aug, task=None, temperature: float | None = None, t_ambient: float = 25.0) -> np.ndarray:
    """The RL observation of the squat: ``[q (4), v (4) / 5, (h_bar - mid) / half]`` (the
    setpoint as -1 / +1 for the lower / upper one; rates divided by 5 rad/s, their order in a squat),
    float32. With the knee motors' ``temperature`` (degC, plants with motor heating) a tenth
    entry ``(temperature - t_ambient) / 20`` (the thesis's RL state holds it, Ch. 4.5.1)."""
    from ocrl.ocp.tasks import LEO_SQUAT

    task = task or LEO_SQUAT
    x = np.asarray(x_aug, float).reshape(-1)
    if x.shape != (9,):
        raise ValueError(f"the squat's augmented state [q, v, h_bar] has 9 entries, got shape {x.shape}")
    lo, hi = task.setpoints
    h = (x[8] - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    extra = [] if temperature is None else [(float(temperature) - t_ambient) / TEMPERATURE_SCALE]
    return np.concatenate([x[:4], x[4:8] / 5.0, [h], extra]).astype(np.float32)


def episode_observation(episode, x_aug=None) -> np.ndarray:
    """:func:`squat_observation` of a :class:`ocrl.ocp.squat.SquatEpisode` (with its knee motors'
    temperature when the plant heats them); ``x_aug`` defaults to the episode's augmented state."""
    xa = episode.augmented if x_aug is None else x_aug
    if episode.heating is None:
        return squat_observation(xa, episode.task)
    return squat_observation(xa, episode.task, float(episode.temperature[1]), episode.heating.t_ambient)


def _policy_action(policy, obs) -> np.ndarray:
    if hasattr(policy, "predict"):
        a, _ = policy.predict(obs, deterministic=True)
    else:
        a = policy(obs)
    return np.asarray(a, float).reshape(-1)


class CompensatedController(ControllerBase):
    """``u = clip(nominal(x) + u_rl_max * policy(obs(x)), +-u_max)``.

    Parameters
    ----------
    nominal : Controller
        The nominal controller (e.g. :func:`ocrl.ocp.squat.squat_nmpc`); ``None`` for plain RL.
    policy : SB3 model or callable
        ``predict(obs, deterministic=True)`` or ``obs -> action`` with actions in ``[-1, 1]``.
    mode : {"cal", "mpml", "rl"}
        How the policy was rewarded (recorded in the stats; the control law is the same).
    u_max : float
        Bound of the total control (thesis: 10 V).
    u_rl_max : float
        Scale of the compensation (action 1 = ``u_rl_max`` volts).
    observation : callable
        ``x -> obs`` (default :func:`squat_observation`).
    nu : int
        Number of controls.
    """

    def __init__(
        self,
        nominal,
        policy,
        mode: str = "mpml",
        u_max: float = 10.0,
        u_rl_max: float = 10.0,
        observation=squat_observation,
        nu: int = 3,
    ) -> None:
        if mode not in COMPENSATION_MODES:
            raise ValueError(f"mode must be one of {COMPENSATION_MODES}, got {mode!r}")
        if (nominal is None) != (mode == "rl"):
            raise ValueError('mode="rl" is the policy alone (nominal=None); "cal" and "mpml" need a nominal controller')
        if nominal is not None:
            check_controller(nominal)
        super().__init__(nu, None, -u_max * np.ones(nu), u_max * np.ones(nu))
        self.nominal, self.policy, self.mode = nominal, policy, mode
        self.u_rl_max = float(u_rl_max)
        self.observation = observation

    def _reset(self, x0) -> None:
        if self.nominal is not None:
            self.nominal.reset(x0)

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        u_hat = np.zeros(self.nu) if self.nominal is None else np.asarray(self.nominal(x, t), float)
        nominal_stats = {} if self.nominal is None else dict(self.nominal.stats)
        a = _policy_action(self.policy, self.observation(x))
        if a.shape != (self.nu,) or not np.all(np.isfinite(a)):
            raise ValueError(f"policy action must be {self.nu} finite numbers, got {a!r}")
        u_rl = self.u_rl_max * np.clip(a, -1.0, 1.0)
        ok = bool(nominal_stats.get("success", True))
        self.set_status(
            nominal_stats.get("status", "policy") if self.nominal is not None else "policy",
            ok,
            int(nominal_stats.get("iterations", 0)),
            mode=self.mode,
            u_nominal=u_hat.tolist(),
            u_rl=u_rl.tolist(),
            **{k: v for k, v in nominal_stats.items() if k.endswith("_ms")},
        )
        return self.clip(u_hat + u_rl)


class LeoSquatCompensationEnv(gym.Env):
    """Leo's squat with a nominal NMPC inside: the agent's action is the compensation ``u_RL``.

    One step: ``u_hat = NMPC([x, h_bar])``, ``u = clip(u_hat + u_rl_max a, +-u_max)``, the plant
    advances 33.3 ms (:class:`ocrl.ocp.squat.SquatEpisode`: setpoint switches, violations, falls).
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
        Keyword arguments of :func:`ocrl.ocp.squat.squat_nmpc`.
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
        from ocrl.ocp.squat import LEO_SQUAT, SquatEpisode, squat_nmpc, squat_system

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
