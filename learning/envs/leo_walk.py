"""``ocrl/LeoWalk-v0``: Leo walking on the boom (thesis Ch. 2, 5, 6) as a gymnasium environment.

The plant is :class:`ocrl.models.leo_walk.LeoWalkSimulator` (planar floating base, compliant heel and
toe contact, XM-430 motor model). Choices, where the thesis leaves them open (see benchmarks/studies/walking/README.md):

* **Reward** (the thesis states its numbers only in Ch. 5.5.2): ``+300`` per metre the hip
  moves forward, ``-1.5`` per step, ``-2`` per joule of electrical work (each motor's positive
  ``int U I dt`` over the step, summed over the motors), ``-75`` on a fall. All four are
  :class:`WalkReward` fields.
* **Fall** (Ch. 6, Table 6.3): hip height ``<= 0.15 m``, ``|torso pitch| >= 1 rad`` or either
  ankle ``>= 1.1 rad``; the episode terminates.
* **Episodes** last ``episode_seconds`` (Ch. 2: 25 s, Ch. 5/6: 20 s) at ``dt = 0.03`` s. They
  start upright, torso pitched 0.1 rad forward, on the left leg (straight, foot flat, heel at the
  origin) with the right leg bent at hip and knee (thigh 0.72 rad forward, knee -1.27 rad), every
  joint angle perturbed by ``U(-5, 5)`` degrees (``init_noise``), at rest (the authors' code).

Two interfaces:

* ``state="full"``: observation ``[z, pitch, 7 joint angles, xd, zd, pitchd, 7 joint rates]``
  (19; not the forward position), action: the 7 voltages (hips, knees, ankles, shoulder).
* ``state="symmetric"`` (Ch. 2, after Schuitema 2012): observation ``[pitch, hip_stance,
  hip_swing, knee_stance, knee_swing]`` and their rates (10), action ``[hip_stance, hip_swing,
  knee_swing]`` (3). The stance knee is held straight, the ankles at 3.72 deg and the shoulder
  at -15 deg by the authors' P controllers (voltage ``(14 / 3.3) * gain * error``, gains 5, 10, 5
  N m/rad). The stance leg is the foot in contact; with both feet down, the front one; with none,
  the last. Left and right swap in the mapping whenever the stance leg changes (``info["swapped"]``).

* ``state="ch6"`` (Ch. 6, the authors' curriculum code): observation ``[pitch, hips, knees, ankles]``
  (left, right), their rates and the hip's forward velocity (15; the velocity makes the walking
  reward's extra term a function of the observation, so a replay buffer can be re-evaluated),
  action the 6 leg voltages; the shoulder is P-held at -15 deg.

Ch. 6's tasks (:mod:`ocrl.learning.curriculum`) use ``start="stand"`` (both feet flat, legs straight,
torso upright, joint angles perturbed by ``init_noise``: the authors' balancing start) for the
balancing tasks, ``start="step"`` (the pose above) for walking, the rewards
:meth:`WalkReward.ch6_balance` / :meth:`WalkReward.ch6_walk` (Table 6.2) and, for upper-body
balancing, ``locked=("knee_left", "ankle_left", "knee_right", "ankle_right")``.

Actions are in ``[-1, 1]`` times ``u_max`` (10.7 V: the Ch. 2 voltage range, whose 7 grid values
are :class:`ocrl.learning.exploration.ActionGrid`'s default). ``info`` carries what the damage monitors
of :mod:`ocrl.learning.damage` need: ``torque`` (each motor's mean torque over the step, N m),
``work`` (J), ``fell``, plus ``x`` (the full state), ``stance`` and ``distance`` (m walked).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocrl.models.leo_walk import LeoWalkParams, LeoWalkSimulator

__all__ = ["LeoWalkEnv", "WalkReward", "WALK_STATES", "WALK_STARTS", "LOWER_BODY"]

WALK_STATES = ("full", "symmetric", "ch6")
WALK_STARTS = ("step", "stand")
#: The knees and ankles: locked in Ch. 6's upper-body balancing.
LOWER_BODY = ("knee_left", "ankle_left", "knee_right", "ankle_right")
# indices into the joint block q[3:10] (and v[3:10])
_HIP, _KNEE, _ANKLE = {"left": 0, "right": 3}, {"left": 1, "right": 4}, {"left": 2, "right": 5}
_SHOULDER = 6
#: The authors' torque-to-voltage conversion of the P-held joints, (14 / 3.3) V per N m.
_V_PER_NM = 14.0 / 3.3
_ANKLE_REF = np.deg2rad(3.72)
_SHOULDER_REF = np.deg2rad(-15.0)


@dataclass(frozen=True)
class WalkReward:
    """Weights of the walking reward; the defaults are the thesis's (Ch. 5.5.2).

    ``forward`` pays per metre the hip moves forward; ``footstep`` per metre the swing ankle's
    lead over the stance ankle grows (continuous over a leg swap, where the lead changes sign);
    ``energy`` per joule of positive electrical work of the motors in ``energy_motors`` (``"all"``
    or ``"hips_knees"``); ``step`` per control step; ``fall`` once; ``effort`` per squared volt
    of the six leg motors' voltages; ``velocity`` per m/s of the hip's forward velocity at the
    end of the step. :meth:`ch2` gives the authors' Ch. 2 code's reward, :meth:`ch6_balance` and
    :meth:`ch6_walk` Table 6.2's.
    """

    forward: float = 300.0  # per metre of hip travel
    step: float = -1.5  # per control step
    energy: float = -2.0  # per joule of electrical work
    fall: float = -75.0  # once, when the robot falls
    footstep: float = 0.0  # per metre of swing-ankle lead gained
    energy_motors: str = "all"
    effort: float = 0.0  # per V^2 of the six leg voltages
    velocity: float = 0.0  # per m/s of hip forward velocity (end of step)

    def __post_init__(self) -> None:
        if self.energy_motors not in ("all", "hips_knees"):
            raise ValueError(f"energy_motors must be 'all' or 'hips_knees', got {self.energy_motors!r}")

    @classmethod
    def ch2(cls) -> WalkReward:
        """The reward of the authors' Ch. 2 walking code (the thesis's Ch. 2 gives no numbers):
        300 per metre of swing-ankle lead, -1 per step, -3 per joule of the hips' and knees'
        positive electrical work, -125 on a fall. Unlike hip travel, the lead grows only by
        stepping: diving forward does not pay."""
        return cls(forward=0.0, step=-1.0, energy=-3.0, fall=-125.0, footstep=300.0, energy_motors="hips_knees")

    @classmethod
    def ch6_balance(cls) -> WalkReward:
        """Table 6.2's balancing reward ``r_b = -0.014 ||u||^2 - 75 [fall]`` (u in volts)."""
        return cls(forward=0.0, step=0.0, energy=0.0, fall=-75.0, effort=-0.014)

    @classmethod
    def ch6_walk(cls) -> WalkReward:
        """Table 6.2's locomotion reward ``r_l = r_b + 10 sdot - 1.5`` (sdot the hip's forward
        velocity, m/s)."""
        return cls(forward=0.0, step=-1.5, energy=0.0, fall=-75.0, effort=-0.014, velocity=10.0)


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


class LeoWalkEnv(gym.Env):
    """Leo walking on the boom.

    Parameters
    ----------
    state : {"full", "symmetric"}
        The observation/action interface (see the module docstring).
    episode_seconds : float
        Episode length (Ch. 2: 25 s; Ch. 5/6: 20 s).
    dt : float
        Control period (s).
    u_max : float
        Volts of a full action.
    init_noise : float
        Half-width (rad) of the uniform perturbation of the initial joint angles (5 deg).
    torso_mass_scale, viscous : float
        Perturbed plants of Ch. 5/6 (torso mass x scale; viscous joint friction N m s/rad).
    reward : WalkReward or {"spec", "ch2", "ch6_balance", "ch6_walk"}
        The reward weights (default ``"spec"``: :class:`WalkReward`'s defaults; the names: the
        :class:`WalkReward` class methods).
    start : {"step", "stand"}
        Initial pose: one leg forward (Ch. 2, walking) or standing on both feet (Ch. 6 balancing).
    locked : tuple of str
        Joints locked by a large rotor inertia (:class:`ocrl.models.leo_walk.LeoWalkParams`).
    seed : int, optional
    simulator : LeoWalkSimulator, optional
        Share one compiled simulator between environments (its parameters win).
    correction : callable, optional
        ``(x, u) -> dx`` added to the simulator's next state (``u`` the 7 voltages): the
        augmented model ``f + D`` of a learned difference model (:mod:`ocrl.learning.diffmodel`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        state: str = "full",
        episode_seconds: float = 20.0,
        dt: float = 0.03,
        u_max: float = 10.7,
        init_noise: float = np.deg2rad(5.0),
        torso_mass_scale: float = 1.0,
        viscous: float = 0.0,
        reward: WalkReward | str | None = None,
        seed: int | None = None,
        simulator: LeoWalkSimulator | None = None,
        correction=None,
        start: str = "step",
        locked: tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        self.correction = correction
        if state not in WALK_STATES:
            raise ValueError(f"state must be one of {WALK_STATES}, got {state!r}")
        if not (np.isfinite(dt) and dt > 0 and np.isfinite(episode_seconds) and episode_seconds >= dt):
            raise ValueError(
                f"need dt > 0 and episode_seconds >= dt, got dt={dt!r}, episode_seconds={episode_seconds!r}"
            )
        if start not in WALK_STARTS:
            raise ValueError(f"start must be one of {WALK_STARTS}, got {start!r}")
        self.start = start
        if not (np.isfinite(u_max) and 0 < u_max):
            raise ValueError(f"u_max must be > 0 volts, got {u_max!r}")
        if not (np.isfinite(init_noise) and init_noise >= 0):
            raise ValueError(f"init_noise must be >= 0 rad, got {init_noise!r}")
        self.sim = simulator or LeoWalkSimulator(
            LeoWalkParams(torso_mass_scale=torso_mass_scale, viscous=viscous, locked=tuple(locked)), dt=dt
        )
        if abs(self.sim.dt - dt) > 1e-12 and simulator is not None:
            raise ValueError(f"the shared simulator's dt {self.sim.dt} differs from dt={dt}")
        self.state = state
        self.dt = float(dt)
        self.u_max = float(u_max)
        self.max_steps = int(round(episode_seconds / dt))
        self.init_noise = float(init_noise)
        if reward is None or reward == "spec":
            reward = WalkReward()
        elif isinstance(reward, str) and reward in ("ch2", "ch6_balance", "ch6_walk"):
            reward = getattr(WalkReward, reward)()
        elif not isinstance(reward, WalkReward):
            raise ValueError(
                f"reward must be a WalkReward, 'spec', 'ch2', 'ch6_balance' or 'ch6_walk', got {reward!r}"
            )
        self.reward_weights = reward
        self._energy_idx = slice(None) if reward.energy_motors == "all" else [0, 1, 3, 4]
        self._lead = 0.0
        n_act = {"full": 7, "symmetric": 3, "ch6": 6}[state]
        n_obs = {"full": 19, "symmetric": 10, "ch6": 15}[state]
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n_act,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float32)
        self.x = self.initial_state(np.zeros(7))
        self.stance = "left"
        self.k = 0
        self._rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ state
    def initial_state(self, perturbation) -> np.ndarray:
        """The start pose (``start``, module docstring) with ``perturbation`` (7,) added to the
        joint angles, lowered until the lowest contact point touches the ground, at rest."""
        if self.start == "stand":
            pitch = 0.0
            qj = np.array([0.0, -0.02, 0.02, 0.0, -0.02, 0.02, _SHOULDER_REF])
        else:
            pitch = 0.1
            thigh_r, knee_r = -0.72, -1.27
            qj = np.array([pitch, -0.02, 0.02, pitch - thigh_r, knee_r, 0.0, _SHOULDER_REF])
        qj = qj + np.asarray(perturbation, float)
        lo, hi = self.sim.system.x_min[3:10], self.sim.system.x_max[3:10]
        qj = np.clip(qj, lo, hi)
        q = np.concatenate([[0.0, 0.0, pitch], qj])
        pts = self.sim.contact_points(q)
        q[0] = -pts[0, 0]  # left heel at the origin
        q[1] = -pts[:, 1].min()
        return np.concatenate([q, np.zeros(self.sim.system.nv)])

    def _update_stance(self, x) -> bool:
        """Stance leg from the contacts; returns whether it changed."""
        z = self.sim.contact_points(x[:10])
        down = {"left": bool((z[:2, 1] < 0).any()), "right": bool((z[2:, 1] < 0).any())}
        new = self.stance
        if down["left"] and down["right"]:
            # the front foot (larger ankle x): heel/toe midpoint
            new = "left" if z[:2, 0].mean() >= z[2:, 0].mean() else "right"
        elif down["left"] or down["right"]:
            new = "left" if down["left"] else "right"
        changed = new != self.stance
        self.stance = new
        return changed

    def _obs(self) -> np.ndarray:
        x = self.x
        if self.state == "full":
            return np.concatenate([x[1:10], x[10:20]]).astype(np.float32)
        if self.state == "ch6":
            return np.concatenate([x[2:9], x[12:19], x[10:11]]).astype(np.float32)
        st, sw = self.stance, _other(self.stance)
        idx = [2, 3 + _HIP[st], 3 + _HIP[sw], 3 + _KNEE[st], 3 + _KNEE[sw]]
        return np.concatenate([x[idx], x[[10 + i for i in idx]]]).astype(np.float32)

    def _voltages(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a}")
        a = np.clip(a, -1.0, 1.0) * self.u_max
        if self.state == "full":
            return a
        q = self.x[3:10]
        if self.state == "ch6":
            u = np.append(a, _V_PER_NM * 5.0 * (_SHOULDER_REF - q[_SHOULDER]))
            return np.clip(u, -self.u_max, self.u_max)
        st, sw = self.stance, _other(self.stance)
        u = np.zeros(7)
        u[_HIP[st]], u[_HIP[sw]], u[_KNEE[sw]] = a
        u[_KNEE[st]] = _V_PER_NM * 5.0 * (0.0 - q[_KNEE[st]])
        for side in ("left", "right"):
            u[_ANKLE[side]] = _V_PER_NM * 10.0 * (_ANKLE_REF - q[_ANKLE[side]])
        u[_SHOULDER] = _V_PER_NM * 5.0 * (_SHOULDER_REF - q[_SHOULDER])
        return np.clip(u, -self.u_max, self.u_max)

    def transition(self, x, u) -> np.ndarray:
        """The simulator's next state from ``x`` under the 7 voltages ``u``."""
        return self.sim.step(x, u)[0]

    @staticmethod
    def state_difference(a, b) -> np.ndarray:
        """``a - b`` (no angle wraps in this state)."""
        return np.asarray(a, float) - np.asarray(b, float)

    def swing_lead(self, x=None) -> float:
        """Horizontal distance of the swing ankle ahead of the stance ankle (m)."""
        q = (self.x if x is None else x)[:10]
        st, sw = self.stance, _other(self.stance)
        return float(
            self.sim.system.frame_position(f"foot_{sw}")(q)[0] - self.sim.system.frame_position(f"foot_{st}")(q)[0]
        )

    def fallen(self, x=None) -> bool:
        """Table 6.3: hip height <= 0.15 m, |pitch| >= 1 rad or an ankle >= 1.1 rad."""
        x = self.x if x is None else x
        return bool(x[1] <= 0.15 or abs(x[2]) >= 1.0 or max(x[3 + _ANKLE["left"]], x[3 + _ANKLE["right"]]) >= 1.1)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        pert = self._rng.uniform(-self.init_noise, self.init_noise, 7)
        pert[_SHOULDER] = 0.0
        self.x = self.initial_state(pert)
        self.stance = "left"
        self.k = 0
        self.x0 = float(self.x[0])
        self._lead = self.swing_lead() if self.reward_weights.footstep else 0.0
        return self._obs(), {"x": self.x.copy(), "stance": self.stance}

    def step(self, action):
        u = self._voltages(action)
        x_prev = self.x
        x, info = self.sim.step(x_prev, u)
        if self.correction is not None:
            x = x + np.asarray(self.correction(x_prev, u), float).reshape(x.shape)
        self.x = x
        self.k += 1
        work = np.maximum(info["work"], 0.0)
        fell = self.fallen(x)
        w = self.reward_weights
        r = (
            w.forward * (x[0] - x_prev[0])
            + w.step
            + w.energy * float(work[self._energy_idx].sum())
            + (w.fall if fell else 0.0)
        )
        if w.effort:
            r += w.effort * float(u[:6] @ u[:6])
        if w.velocity:
            r += w.velocity * float(x[10])
        lead = 0.0
        if w.footstep:
            lead = self.swing_lead(x)  # in the stance assignment of the step
            r += w.footstep * (lead - self._lead)
        swapped = self._update_stance(x)
        self._lead = -lead if swapped else lead
        truncated = (not fell) and self.k >= self.max_steps
        return (
            self._obs(),
            float(r),
            fell,
            truncated,
            {
                "x": x.copy(),
                "u": u,
                "torque": info["torque"],
                "work": work,
                "fell": fell,
                "stance": self.stance,
                "swapped": swapped,
                "distance": float(x[0] - self.x0),
            },
        )
