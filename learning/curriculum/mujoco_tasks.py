"""MuJoCo task families of thesis Ch. 6 (curriculum learning): balancing and locomotion.

The thesis (Tables 6.2 and 6.3) defines, for Hopper, HalfCheetah and Walker2d, a *balancing*
task (stay up, cheaply) and a *locomotion* task (walk forward at about 0.5 m/s). The thesis ran
Roboschool/Bullet models; here they are gymnasium's MuJoCo ``*-v5`` models, whose own reward
and termination are replaced entirely by :class:`Ch6LocomotionWrapper`.

Rewards (per step, evaluated at the state reached at the end of the step)::

    r_b = -(2/n) u^T phidot - (0.1/n) ||u||^2 - 0.2 n_lim - 5 [x in X_s] - 75 [x in X_a]
    r_l = r_b + 3 sdot - 1.5

``u`` is the action (the normalised torque command, clipped to the action space, i.e. what
MuJoCo applies), ``phidot`` the angular velocities of the ``n`` actuated joints (3 Hopper, 6
HalfCheetah and Walker2d), ``n_lim`` the number of actuated joints within ``limit_tol``
(0.01 rad) of a bound of their joint range, ``sdot`` the forward velocity of the torso
(``qvel[0]``, the ``rootx`` slide joint). ``X_a`` is the absorbing (fall) set: reaching it
terminates the episode. ``X_s`` is a near-fall set, penalised but not terminal. Episodes are
truncated (not terminated) after 16.5 s of simulated time, ``floor(16.5 / dt)`` steps.

Control period: the thesis's Roboschool models step at ``dt = 0.0165 s`` (four Bullet substeps
of 0.0165 / 4 s), so its 16.5 s episodes are 1000 steps and its 600k-step budgets 2.75 h of
robot time. By default (``control_dt =`` :data:`ROBOSCHOOL_DT`) the v5 models are set up the
same way: ``frame_skip = 4`` and a MuJoCo timestep of 0.0165 / 4 s (gymnasium's own: Hopper and
Walker2d 0.008 s, HalfCheetah 0.05 s). With random actions none of the three produced a MuJoCo
warning or a non-finite state at this timestep (20 000 steps each; tested over 3 000). ``control_dt=None`` keeps
gymnasium's rates.

State quantities of the planar v5 models (``qpos = [rootx, rootz, rooty, joints...]``):
height = ``qpos[1]`` (torso z; the ``rootz`` joint has ``ref = 1.25`` for Hopper and Walker2d so
it is the absolute height, the torso starting at 1.25 m; for HalfCheetah it is the offset from
the initial 0.7 m and unused), pitch = ``qpos[2]`` (torso angle, 0 = upright for Hopper and
Walker2d, horizontal for HalfCheetah).

Choices (``[thesis]`` = from the thesis, ``[ours]`` = the thesis is silent or unreadable):

* ``[thesis]`` Hopper ``X_a``: height <= 0.60 m or |pitch| >= 1.5 rad or thigh contact with the
  ground.
* ``[thesis]`` Walker2d ``X_s``: height <= 0.80 m or |pitch| >= 1.0 rad (the table writes
  "pitch >= 1.0"; ``[ours]`` we use the absolute value, falling backwards counts too).
* ``[ours]`` Walker2d ``X_a``: the thesis row is unreadable; we use Hopper's (height <= 0.60 m
  or |pitch| >= 1.5 rad or contact of either thigh with the ground).
* ``[ours]`` Hopper ``X_s``: the thesis says ``X_s`` is used by Hopper and Walker2d but gives only
  Walker2d's; Hopper uses the same (height <= 0.80 m or |pitch| >= 1.0 rad).
* ``[thesis]`` HalfCheetah ``X_a``: |pitch| >= 1.0 rad or shin or thigh contact with the ground
  (``[ours]``: the back and front shin and thigh geoms ``bshin``, ``fshin``, ``bthigh``,
  ``fthigh``); no ``X_s``.
* ``[ours]`` contact = any MuJoCo contact (including those within the geom margin) between the
  ``floor`` geom and a listed geom, from collision detection run at the end-of-step ``qpos`` on
  a scratch ``MjData`` (the simulation's own ``data.contact`` lags by one substep).
* ``[ours]`` ``n_lim`` uses an absolute tolerance of 0.01 rad (Roboschool counted
  ``|normalised position| > 0.99``, about 0.005-0.013 rad here). Standing straight-legged puts the
  Hopper/Walker2d knee (``leg_joint``, range [-150 deg, 0]) and hip near their 0 bound, so
  ``n_lim`` is typically 2 (Hopper) or 4 (Walker2d) at the initial state.
* ``[ours]`` ``u^T phidot`` is the signed mechanical power term exactly as the thesis formula is
  written (Roboschool's electricity cost used the mean of ``|u * phidot|``).
* ``[ours]`` ``sdot`` is read from the observation (index :data:`SDOT_OBS_INDEX`) at the end of the
  step, so that ``r_l - r_b`` is a function of the next observation alone
  (:func:`reward_difference`, used to relabel a replay buffer). For Hopper and Walker2d
  gymnasium clips the observed velocities to [-10, 10] m/s, so ``sdot`` is ``clip(qvel[0], -10,
  10)``; the two differ only above 10 m/s.
* ``[thesis]`` initial states: gymnasium's default reset noise (torso upright, HalfCheetah
  horizontal, small uniform noise on the joint angles) is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np

__all__ = [
    "MUJOCO_SYSTEMS",
    "MUJOCO_TASKS",
    "SDOT_OBS_INDEX",
    "ROBOSCHOOL_DT",
    "SystemSpec",
    "SYSTEM_SPECS",
    "Ch6LocomotionWrapper",
    "make_mujoco_task",
    "reward_difference",
]

MUJOCO_SYSTEMS = ("hopper", "halfcheetah", "walker2d")
MUJOCO_TASKS = ("balance", "walk")

#: Reward weights of thesis Table 6.3.
W_POWER = 2.0
W_TORQUE = 0.1
W_LIMIT = 0.2
C_NEAR_FALL = 5.0
C_FALL = 75.0
W_VELOCITY = 3.0
VELOCITY_OFFSET = 1.5
#: Episode length in simulated seconds.
EPISODE_SECONDS = 16.5
#: Roboschool's control period (s): 4 substeps of 0.0165 / 4 s.
ROBOSCHOOL_DT = 0.0165
#: Tolerance (rad) for a joint to count as being at its range limit.
LIMIT_TOL = 0.01


@dataclass(frozen=True)
class SystemSpec:
    """Per-system constants of the Ch. 6 task family.

    Attributes
    ----------
    env_id : str
        gymnasium id of the MuJoCo model.
    n_act : int
        Number of actuated joints ``n``.
    obs_dim : int
        Length of the default observation.
    sdot_obs_index : int
        Index of the torso forward velocity ``qvel[0]`` in the observation.
    fall_height : float or None
        ``X_a`` contains ``height <= fall_height`` (None: no height criterion).
    fall_pitch : float
        ``X_a`` contains ``|pitch| >= fall_pitch``.
    fall_contact_geoms : tuple of str
        ``X_a`` contains any contact of these geoms with the floor.
    near_height, near_pitch : float or None
        ``X_s`` = ``height <= near_height`` or ``|pitch| >= near_pitch`` (None: no ``X_s``).
    """

    env_id: str
    n_act: int
    obs_dim: int
    sdot_obs_index: int
    fall_height: float | None
    fall_pitch: float
    fall_contact_geoms: tuple[str, ...]
    near_height: float | None
    near_pitch: float | None


SYSTEM_SPECS: dict[str, SystemSpec] = {
    "hopper": SystemSpec(
        env_id="Hopper-v5",
        n_act=3,
        obs_dim=11,
        sdot_obs_index=5,
        fall_height=0.60,
        fall_pitch=1.5,
        fall_contact_geoms=("thigh_geom",),
        near_height=0.80,
        near_pitch=1.0,
    ),
    "halfcheetah": SystemSpec(
        env_id="HalfCheetah-v5",
        n_act=6,
        obs_dim=17,
        sdot_obs_index=8,
        fall_height=None,
        fall_pitch=1.0,
        fall_contact_geoms=("bthigh", "bshin", "fthigh", "fshin"),
        near_height=None,
        near_pitch=None,
    ),
    "walker2d": SystemSpec(
        env_id="Walker2d-v5",
        n_act=6,
        obs_dim=17,
        sdot_obs_index=8,
        fall_height=0.60,
        fall_pitch=1.5,
        fall_contact_geoms=("thigh_geom", "thigh_left_geom"),
        near_height=0.80,
        near_pitch=1.0,
    ),
}

#: Observation index of the torso forward velocity ``qvel[0]`` per system.
SDOT_OBS_INDEX: dict[str, int] = {name: spec.sdot_obs_index for name, spec in SYSTEM_SPECS.items()}


def _system_spec(system: str) -> SystemSpec:
    if system not in SYSTEM_SPECS:
        raise ValueError(f"unknown system {system!r}; allowed: {', '.join(MUJOCO_SYSTEMS)}")
    return SYSTEM_SPECS[system]


def _check_task(task: str) -> None:
    if task not in MUJOCO_TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(MUJOCO_TASKS)}")


def reward_difference(system: str, obs: Any, action: Any, next_obs: Any) -> np.ndarray:
    """Locomotion minus balancing reward, ``r_l - r_b = 3 sdot - 1.5``, of a batch of transitions.

    Depends on ``next_obs`` only (``obs`` and ``action`` are accepted for a uniform relabelling
    interface); equal to machine precision to the difference of the rewards of
    :class:`Ch6LocomotionWrapper`, so a replay buffer filled on one task can be re-evaluated for
    the other (``r_l = r_b + reward_difference(...)``).

    Parameters
    ----------
    system : str
        One of :data:`MUJOCO_SYSTEMS`.
    obs, action : array_like
        Observations and actions of the transitions (unused).
    next_obs : array_like, shape (N, obs_dim) or (obs_dim,)
        Observations reached.

    Returns
    -------
    numpy.ndarray, shape (N,) (or () for one transition)
        ``r_l - r_b`` per transition.
    """
    spec = _system_spec(system)
    nxt = np.asarray(next_obs, dtype=np.float64)
    if nxt.ndim == 0 or nxt.shape[-1] != spec.obs_dim:
        raise ValueError(f"next_obs must have last dimension {spec.obs_dim} for {system}, got shape {nxt.shape}")
    return W_VELOCITY * nxt[..., spec.sdot_obs_index] - VELOCITY_OFFSET


class Ch6LocomotionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Ch. 6 balancing/locomotion reward, fall termination and 16.5 s time-out for a v5 env.

    Parameters
    ----------
    env : gymnasium.Env
        ``Hopper-v5``, ``HalfCheetah-v5`` or ``Walker2d-v5`` (default observation layout, i.e.
        ``exclude_current_positions_from_observation=True``). Its own reward and termination are
        ignored; its truncation (if it has a time limit) is passed on.
    system : str
        One of :data:`MUJOCO_SYSTEMS`, matching ``env``.
    task : str
        ``"balance"`` (``r_b``) or ``"walk"`` (``r_l``).
    limit_tol : float
        Tolerance (rad) for ``n_lim``.
    episode_seconds : float
        Simulated time after which an episode is truncated.

    Notes
    -----
    ``step`` returns the task's reward, ``terminated`` = the state reached is in ``X_a`` and
    ``truncated`` = time-out. ``info`` gets ``fell``, ``near_fall`` (state in ``X_s``),
    ``n_lim``, ``forward_velocity`` (``sdot``), ``reward_balance`` and ``reward_walk``;
    ``reset``'s ``info`` gets the first four for the initial state.
    """

    def __init__(
        self,
        env: gym.Env,
        system: str,
        task: str = "walk",
        *,
        limit_tol: float = LIMIT_TOL,
        episode_seconds: float = EPISODE_SECONDS,
    ) -> None:
        spec = _system_spec(system)
        _check_task(task)
        gym.utils.RecordConstructorArgs.__init__(
            self, system=system, task=task, limit_tol=limit_tol, episode_seconds=episode_seconds
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        model = getattr(base, "model", None)
        if not isinstance(model, mujoco.MjModel) or model.nu != spec.n_act:
            raise ValueError(f"env {env} is not the MuJoCo model of {system} ({spec.env_id})")
        if env.observation_space.shape != (spec.obs_dim,) or not getattr(
            base, "_exclude_current_positions_from_observation", True
        ):
            raise ValueError(
                f"{system}: the observation must be gymnasium's default layout of shape ({spec.obs_dim},) "
                "without the x position"
            )
        if np.any(model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
            raise ValueError(f"{system}: expected joint actuators only")
        self.system = system
        self.task = task
        self.spec_ch6 = spec
        self.limit_tol = float(limit_tol)
        jnt = model.actuator_trnid[:, 0]
        self._qadr = model.jnt_qposadr[jnt].copy()
        self._dadr = model.jnt_dofadr[jnt].copy()
        self._limited = model.jnt_limited[jnt].astype(bool)
        self._lo = model.jnt_range[jnt, 0].copy()
        self._hi = model.jnt_range[jnt, 1].copy()
        self._floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._fall_geoms = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in spec.fall_contact_geoms], dtype=int
        )
        if self._floor < 0 or np.any(self._fall_geoms < 0):
            raise ValueError(f"{system}: geoms floor/{spec.fall_contact_geoms} not found in the model")
        self._scratch = mujoco.MjData(model)
        self.dt = float(base.dt)
        self.max_episode_steps = int(math.floor(episode_seconds / self.dt + 1e-9))
        self._elapsed = 0
        self._pending_seed: int | None = None

    # -- state evaluation ---------------------------------------------------------------------
    def _fall_contact(self) -> bool:
        """Contact of a listed geom with the floor at the current ``qpos`` (scratch collision)."""
        base = self.env.unwrapped
        scratch = self._scratch
        scratch.qpos[:] = base.data.qpos
        mujoco.mj_kinematics(base.model, scratch)
        mujoco.mj_collision(base.model, scratch)
        if scratch.ncon == 0:
            return False
        g1 = scratch.contact.geom1[: scratch.ncon]
        g2 = scratch.contact.geom2[: scratch.ncon]
        other = np.concatenate([g2[g1 == self._floor], g1[g2 == self._floor]])
        return bool(np.isin(other, self._fall_geoms).any())

    def state_flags(self) -> dict[str, Any]:
        """``fell``, ``near_fall`` and ``n_lim`` of the current simulator state."""
        spec = self.spec_ch6
        qpos = self.env.unwrapped.data.qpos
        height, pitch = float(qpos[1]), float(qpos[2])
        fell = abs(pitch) >= spec.fall_pitch
        if spec.fall_height is not None:
            fell = fell or height <= spec.fall_height
        fell = fell or self._fall_contact()
        near = False
        if spec.near_height is not None:
            near = height <= spec.near_height
        if spec.near_pitch is not None:
            near = near or abs(pitch) >= spec.near_pitch
        q = qpos[self._qadr]
        at_lim = self._limited & ((q <= self._lo + self.limit_tol) | (q >= self._hi - self.limit_tol))
        return {"fell": bool(fell), "near_fall": bool(near), "n_lim": int(np.count_nonzero(at_lim))}

    def rewards(self, action: Any, next_obs: np.ndarray) -> dict[str, Any]:
        """Both Ch. 6 rewards of the step just taken with ``action`` that reached ``next_obs``."""
        flags = self.state_flags()
        space = self.action_space
        u = np.clip(np.asarray(action, dtype=np.float64), space.low, space.high)
        phidot = self.env.unwrapped.data.qvel[self._dadr]
        n = self.spec_ch6.n_act
        r_b = (
            -(W_POWER / n) * float(u @ phidot)
            - (W_TORQUE / n) * float(u @ u)
            - W_LIMIT * flags["n_lim"]
            - C_NEAR_FALL * flags["near_fall"]
            - C_FALL * flags["fell"]
        )
        sdot = float(np.asarray(next_obs, dtype=np.float64)[self.spec_ch6.sdot_obs_index])
        r_l = r_b + (W_VELOCITY * sdot - VELOCITY_OFFSET)
        return {**flags, "forward_velocity": sdot, "reward_balance": r_b, "reward_walk": r_l}

    # -- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        obs, info = self.env.reset(seed=seed, options=options)
        self._elapsed = 0
        info = dict(info)
        info.update(self.state_flags())
        info["forward_velocity"] = float(obs[self.spec_ch6.sdot_obs_index])
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _reward, _terminated, inner_truncated, info = self.env.step(action)
        self._elapsed += 1
        terms = self.rewards(action, obs)
        info = dict(info)
        info.update(terms)
        reward = terms["reward_walk"] if self.task == "walk" else terms["reward_balance"]
        terminated = terms["fell"]
        truncated = bool(inner_truncated) or self._elapsed >= self.max_episode_steps
        return obs, float(reward), terminated, truncated, info


def make_mujoco_task(
    system: str, task: str, seed: int | None = None, control_dt: float | None = ROBOSCHOOL_DT, **env_kwargs: Any
) -> gym.Env:
    """Make a Ch. 6 task: the gymnasium v5 model wrapped in :class:`Ch6LocomotionWrapper`.

    Parameters
    ----------
    system : str
        One of :data:`MUJOCO_SYSTEMS`.
    task : str
        ``"balance"`` or ``"walk"``.
    seed : int, optional
        Seed of the first ``reset`` (when it is called without one) and of the action and
        observation spaces.
    control_dt : float or None
        Control period (s): ``frame_skip = 4`` substeps of ``control_dt / 4`` (default the
        thesis's Roboschool period, 0.0165 s); None: gymnasium's own timestep and frame skip.
    **env_kwargs
        Passed to :func:`gymnasium.make` (e.g. ``reset_noise_scale``). Gymnasium's time limit is
        not applied (the wrapper times out at 16.5 s) and, for Hopper and Walker2d,
        ``terminate_when_unhealthy`` defaults to False.

    Returns
    -------
    gymnasium.Env
        The wrapped environment.
    """
    spec = _system_spec(system)
    _check_task(task)
    kwargs = dict(env_kwargs)
    if system in ("hopper", "walker2d"):
        kwargs.setdefault("terminate_when_unhealthy", False)
    kwargs.setdefault("max_episode_steps", -1)
    if control_dt is not None:
        if not (math.isfinite(float(control_dt)) and 0.0 < float(control_dt) <= 0.1):
            raise ValueError(f"control_dt must be in (0, 0.1] s, got {control_dt!r}")
        if "frame_skip" in kwargs:
            raise ValueError("give control_dt or frame_skip, not both (control_dt=None keeps gymnasium's rates)")
        kwargs["frame_skip"] = 4
    inner = gym.make(spec.env_id, **kwargs)
    if control_dt is not None:
        inner.unwrapped.model.opt.timestep = float(control_dt) / 4
    env = Ch6LocomotionWrapper(inner, system, task)
    if seed is not None:
        env._pending_seed = int(seed)
        env.action_space.seed(int(seed))
        env.observation_space.seed(int(seed))
    return env
