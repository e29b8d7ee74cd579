"""Replay buffers that know the task's symmetry.

A task whose dynamics and reward are invariant under a sign flip of some observation and action
entries (the cart-pendulum under ``s, phi, s_dot, phi_dot, F -> -s, -phi, -s_dot, -phi_dot, -F``)
gives two transitions for every one experienced: the transition and its mirror image.
:class:`MirroredReplayBuffer` stores both, so an off-policy learner (SAC, TD3, DDPG) trains on
a symmetric data set and cannot prefer one swing direction merely because it happened to explore
it first.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

__all__ = ["MirroredReplayBuffer"]


class MirroredReplayBuffer(ReplayBuffer):
    """SB3 :class:`~stable_baselines3.common.buffers.ReplayBuffer` that adds each transition's
    mirror image too.

    Parameters
    ----------
    obs_sign, action_sign : array_like of +-1
        The symmetry: observation ``o -> obs_sign * o``, action ``a -> action_sign * a``; the
        reward and the done flag are unchanged. The environment must be invariant under it
        (e.g. :attr:`ocrl.learning.envs.CartPendulumSwingUpEnv.mirror_signs`).
    *args, **kwargs
        Those of :class:`~stable_baselines3.common.buffers.ReplayBuffer`.

    Notes
    -----
    Every environment step fills two slots, so the buffer holds ``buffer_size / 2`` steps of
    experience.
    """

    def __init__(self, *args, obs_sign=None, action_sign=None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if obs_sign is None or action_sign is None:
            raise ValueError("MirroredReplayBuffer needs obs_sign and action_sign (the task's symmetry)")
        self.obs_sign = np.asarray(obs_sign, dtype=np.float32).reshape(self.obs_shape)
        self.action_sign = np.asarray(action_sign, dtype=np.float32).reshape(self.action_dim)
        for name, sign in (("obs_sign", self.obs_sign), ("action_sign", self.action_sign)):
            if not np.all(np.abs(sign) == 1):
                raise ValueError(f"{name} must hold +1 or -1 only, got {sign.tolist()}")
        if self.optimize_memory_usage:
            raise ValueError("MirroredReplayBuffer does not support optimize_memory_usage")

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        super().add(obs, next_obs, action, reward, done, infos)
        a = np.asarray(action).reshape((self.n_envs, self.action_dim))
        super().add(obs * self.obs_sign, next_obs * self.obs_sign, a * self.action_sign, reward, done, infos)
