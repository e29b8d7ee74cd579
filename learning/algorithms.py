"""Stable-Baselines3 algorithms with the changes the toolbox's learners need.

SB3 has one learning rate for actor and critic and starts off-policy learners with uniformly
random actions; both matter on a robot. The changes are mixins in front of an SB3 algorithm
class, combined by :func:`algorithm_class`:

* :class:`CriticLearningRate`: the critic learns at its own constant rate (and Adam weight
  decay), the actor at the model's ``learning_rate`` (TD3 and DDPG, whose critic has its own
  optimiser), e.g. DDPG's classic 1e-4 / 1e-3;
* :class:`PolicyWarmup`: the steps before ``learning_starts`` act with the (untrained) policy plus
  the action noise instead of uniformly random actions, so the warm-up is no wilder than the
  exploration being studied (the updates still wait for ``learning_starts`` samples);
* :class:`KeepNoiseState`: the exploration noise's state (an OU process, say) survives ``learn``
  calls, which SB3 otherwise resets, so that a run split into chunks explores as one run.

They override private SB3 methods (``_update_learning_rate``, ``_sample_action``,
``_setup_learn``); the SB3 versions they are tested with are pinned below its next major version
in ``pyproject.toml``.

>>> cls = algorithm_class("td3", critic_learning_rate=1e-3, warmup="policy")
>>> cls.__name__, cls.critic_learning_rate
('TD3CriticRatePolicyWarmup', 0.001)
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = ["ALGORITHM_NAMES", "CriticLearningRate", "PolicyWarmup", "KeepNoiseState", "base_class", "algorithm_class"]

#: SB3 algorithms by name.
ALGORITHM_NAMES = ("sac", "td3", "ddpg", "ppo")

_OFF_POLICY = ("sac", "td3", "ddpg")


class CriticLearningRate:
    """Mixin: the critic's optimiser gets ``critic_learning_rate`` (and ``critic_weight_decay``)
    every time SB3 updates the learning rates; the actor follows the model's schedule.

    Attributes
    ----------
    critic_learning_rate : float or None
        Constant learning rate of the critic (``None``: the model's, as in SB3).
    critic_weight_decay : float or None
        Adam weight decay of the critic (``None``: unchanged). Note Adam's weight decay ``w`` is an
        L2 penalty ``w / 2 ||theta||^2``.
    """

    critic_learning_rate: float | None = None
    critic_weight_decay: float | None = None

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        for g in self.critic.optimizer.param_groups:
            if self.critic_learning_rate is not None:
                g["lr"] = self.critic_learning_rate
            if self.critic_weight_decay is not None:
                g["weight_decay"] = self.critic_weight_decay


class PolicyWarmup:
    """Mixin for off-policy algorithms: act with the policy plus its action noise from the first step."""

    def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
        return super()._sample_action(0, action_noise, n_envs)


class KeepNoiseState:
    """Mixin: with ``keep_noise_state = True`` the action noise's state survives ``learn`` calls."""

    #: Keep the exploration noise's state across ``learn`` calls (SB3 resets it in each).
    keep_noise_state: bool = False

    def _setup_learn(self, *args, **kwargs):
        saved = copy.deepcopy(self.action_noise) if self.keep_noise_state else None
        out = super()._setup_learn(*args, **kwargs)
        if saved is not None:
            self.action_noise = saved
        return out


def base_class(algo: str, backend: str = "sb3") -> type:
    """The algorithm class of a name in :data:`ALGORITHM_NAMES`: Stable-Baselines3's
    (``backend="sb3"``) or SBX's, its JAX implementation (``"sbx"``, an optional dependency:
    ``pip install 'ocrl[sbx]'``; its SAC is :class:`ocrl.learning.sbx_policies.FusedSAC`, which
    explores as SBX's with one compiled call per step)."""
    algo = str(algo).lower()
    if algo not in ALGORITHM_NAMES:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {list(ALGORITHM_NAMES)}")
    if backend == "sb3":
        import stable_baselines3 as lib
    elif backend == "sbx":
        try:
            import sbx as lib
        except ImportError as exc:
            raise ImportError(
                "backend='sbx' needs SBX (Stable-Baselines3 on JAX): pip install 'ocrl[sbx]'"
            ) from exc
    else:
        raise ValueError(f"unknown backend {backend!r}; choose 'sb3' or 'sbx'")
    if backend == "sbx" and algo == "sac":
        from ocrl.learning.sbx_policies import FusedSAC  # SBX's SAC, its exploration step one compiled call

        return FusedSAC
    return getattr(lib, algo.upper())


def algorithm_class(
    algo: str,
    *,
    critic_learning_rate: float | None = None,
    critic_weight_decay: float | None = None,
    warmup: str = "uniform",
    keep_noise_state: bool = False,
    backend: str = "sb3",
) -> type:
    """An SB3 algorithm class with the requested changes (the plain SB3 class if none).

    Parameters
    ----------
    algo : {"sac", "td3", "ddpg", "ppo"}
    critic_learning_rate, critic_weight_decay : float, optional
        See :class:`CriticLearningRate` (TD3 and DDPG only).
    warmup : {"uniform", "policy"}
        SB3's uniformly random warm-up actions, or the policy plus noise (:class:`PolicyWarmup`;
        off-policy algorithms only).
    keep_noise_state : bool
        Add :class:`KeepNoiseState` (its attribute starts ``False``; set it on the model to keep
        the noise over the next ``learn`` calls).
    backend : {"sb3", "sbx"}
        The implementation (:func:`base_class`). :class:`CriticLearningRate` changes torch
        optimisers: with ``"sbx"`` pass SBX's own ``qf_learning_rate`` instead.

    Returns
    -------
    type
        A subclass of the SB3 class (named after it and the changes), or the SB3 class itself.

    Raises
    ------
    ValueError
        For an unknown algorithm, a change the algorithm does not have, or a bad value.
    """
    base = base_class(algo, backend)
    algo = str(algo).lower()
    mixins: list[type] = []
    attrs: dict[str, Any] = {}
    suffix = ""
    if critic_learning_rate is not None or critic_weight_decay is not None:
        if algo not in ("td3", "ddpg"):
            raise ValueError(f"critic_learning_rate concerns td3/ddpg, not {algo}")
        if backend != "sb3":
            raise ValueError(
                "critic_learning_rate / critic_weight_decay change SB3's torch optimisers; "
                "with backend='sbx' pass SBX's qf_learning_rate (no weight decay)"
            )
        if critic_learning_rate is not None and not float(critic_learning_rate) > 0:
            raise ValueError(f"critic_learning_rate must be > 0, got {critic_learning_rate!r}")
        if critic_weight_decay is not None and not float(critic_weight_decay) >= 0:
            raise ValueError(f"critic_weight_decay must be >= 0, got {critic_weight_decay!r}")
        attrs["critic_learning_rate"] = None if critic_learning_rate is None else float(critic_learning_rate)
        attrs["critic_weight_decay"] = None if critic_weight_decay is None else float(critic_weight_decay)
        mixins.append(CriticLearningRate)
        suffix += "CriticRate"
    if warmup == "policy":
        if algo not in _OFF_POLICY:
            raise ValueError(f"warmup='policy' concerns off-policy algorithms (sac, td3, ddpg), not {algo}")
        mixins.append(PolicyWarmup)
        suffix += "PolicyWarmup"
    elif warmup != "uniform":
        raise ValueError(f"warmup must be 'uniform' (SB3's random actions) or 'policy', got {warmup!r}")
    if keep_noise_state:
        mixins.insert(0, KeepNoiseState)
        suffix += "KeepNoise"
    if not mixins:
        return base
    name = f"{base.__name__}{suffix}"
    cls = type(name, (*mixins, base), {**attrs, "__module__": __name__, "__qualname__": name})
    return cls
