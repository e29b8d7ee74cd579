"""SBX policies with a cheaper exploration step (imported only with ``backend="sbx"``).

SBX's SAC policy draws a stochastic action in two dispatches per environment step: an un-jitted
``jax.random.split`` of its key and the jitted sampling. :class:`FusedSACPolicy` does both in
one compiled call. The key stream is SBX's own (``key, noise_key = split(key)``, the action
drawn with ``noise_key``), so a seed explores exactly as with SBX's policy;
``tests/learning/test_backends.py`` checks that.
"""

from __future__ import annotations

import jax
import numpy as np
import sbx
from sbx.sac.policies import SACPolicy

__all__ = ["FusedSAC", "FusedSACPolicy", "sample_and_split"]


@jax.jit
def sample_and_split(actor_state, observations, key):
    """``(action, key)``: SBX's ``reset_noise`` and ``sample_action`` in one compiled call."""
    key, noise_key = jax.random.split(key, 2)
    return actor_state.apply_fn(actor_state.params, observations).sample(seed=noise_key), key


class FusedSACPolicy(SACPolicy):
    """SBX's :class:`~sbx.sac.policies.SACPolicy`, its stochastic action drawn by
    :func:`sample_and_split` (gSDE, which keeps its noise key over steps, is left to SBX)."""

    def _predict(self, observation: np.ndarray, deterministic: bool = False) -> np.ndarray:  # type: ignore[override]
        if deterministic or self.use_sde:
            return super()._predict(observation, deterministic=deterministic)
        action, self.key = sample_and_split(self.actor_state, observation, self.key)
        return action


class FusedSAC(sbx.SAC):
    """SBX's SAC whose ``"MlpPolicy"`` is :class:`FusedSACPolicy` (what ``backend="sbx"`` trains)."""

    policy_aliases = {**sbx.SAC.policy_aliases, "MlpPolicy": FusedSACPolicy, "MultiInputPolicy": FusedSACPolicy}
