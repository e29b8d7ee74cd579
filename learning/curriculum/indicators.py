"""Learning indicators of thesis Ch. 6.3, computed after every testing episode.

Three numbers describe how far an off-policy actor-critic agent (Stable-Baselines3 TD3 or DDPG) has
come on its current task; concatenated they form the indicator vector ``I`` that the RNN switching
strategy (:class:`ocrl.learning.curriculum.switching.RNNSwitch`) reads:

1. ``length`` - the testing episode's length divided by the maximum episode length (1 when the
   robot survives the whole episode);
2. ``td_error`` - the mean absolute temporal-difference error over a minibatch of the replay
   buffer, ``mean |r + gamma (1 - done) Q'(x', pi'(x')) - Q(x, u)|`` with the first critic ``Q``,
   the target critic ``Q'`` and the target actor ``pi'`` (no target-policy smoothing noise);
3. ``critic_norm`` - the critic's regularisation term ``W * sum(w**2)`` over the weights (not the
   biases) of the first Q-network, ``W = 0.001``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

__all__ = [
    "INDICATOR_NAMES",
    "td_error_indicator",
    "critic_norm_indicator",
    "indicator_vector",
]

#: Names of the entries of :func:`indicator_vector`, in order.
INDICATOR_NAMES = ("length", "td_error", "critic_norm")


def _require(model: Any, *names: str) -> None:
    missing = [n for n in names if not hasattr(model, n)]
    if missing:
        raise ValueError(
            f"model lacks {', '.join(missing)}; the indicators need an SB3 TD3/DDPG model "
            "(critic, critic_target, actor_target, replay_buffer, gamma)"
        )


def td_error_indicator(model: Any, n_samples: int = 256, batch: Any = None) -> float:
    """Mean absolute TD error of the first critic over a replay-buffer minibatch.

    Parameters
    ----------
    model
        A Stable-Baselines3 TD3 or DDPG model (anything with ``critic``, ``critic_target``,
        ``actor_target``, ``replay_buffer`` and ``gamma``).
    n_samples
        Minibatch size drawn with ``model.replay_buffer.sample`` (which uses NumPy's global
        random state; seed it with ``np.random.seed`` for a reproducible draw). Ignored when
        ``batch`` is given.
    batch
        Optional ``ReplayBufferSamples`` to evaluate instead of sampling one.

    Returns
    -------
    float
        ``mean |r + gamma (1 - done) Q_target(x', pi_target(x')) - Q(x, u)|``, where ``Q`` and
        ``Q_target`` are the first Q-networks of ``model.critic`` and ``model.critic_target``.
        When the batch carries n-step ``discounts`` they replace ``gamma``.

    Raises
    ------
    ValueError
        If the model is not a TD3/DDPG-like model, ``n_samples < 1`` or the buffer is empty.
    """
    _require(model, "critic", "critic_target", "actor_target", "gamma")
    if batch is None:
        _require(model, "replay_buffer")
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
        if model.replay_buffer.size() == 0:
            raise ValueError("the replay buffer is empty; no TD error to compute")
        batch = model.replay_buffer.sample(n_samples, env=getattr(model, "_vec_normalize_env", None))
    discounts = getattr(batch, "discounts", None)
    gamma = discounts if discounts is not None else float(model.gamma)
    with torch.no_grad():
        next_actions = model.actor_target(batch.next_observations)
        next_q = model.critic_target(batch.next_observations, next_actions)[0]
        target = batch.rewards + (1.0 - batch.dones) * gamma * next_q
        q = model.critic(batch.observations, batch.actions)[0]
        value = float(torch.mean(torch.abs(target - q)))
    return value


def _first_q_network(critic: Any) -> torch.nn.Module:
    q_networks = getattr(critic, "q_networks", None)
    if q_networks:
        return q_networks[0]
    if isinstance(critic, torch.nn.Module):
        return critic
    raise ValueError("the critic is neither an SB3 ContinuousCritic nor a torch module")


def critic_norm_indicator(model: Any, weight: float = 1e-3) -> float:
    """Critic regularisation term ``weight * sum of squared weights`` of the first Q-network.

    Parameters
    ----------
    model
        A Stable-Baselines3 TD3 or DDPG model; ``model.critic.q_networks[0]`` is used (TD3's
        second Q-network is ignored).
    weight
        The regularisation coefficient ``W`` (thesis: 0.001).

    Returns
    -------
    float
        ``weight * sum(w**2)`` over the parameters named ``weight`` with at least two
        dimensions (the connection matrices of linear/convolutional layers; biases and
        normalisation gains are excluded).

    Raises
    ------
    ValueError
        If ``weight`` is not finite and non-negative or the model has no critic.
    """
    _require(model, "critic")
    weight = float(weight)
    if not math.isfinite(weight) or weight < 0:
        raise ValueError(f"weight must be finite and >= 0, got {weight!r}")
    net = _first_q_network(model.critic)
    total = 0.0
    with torch.no_grad():
        for name, param in net.named_parameters():
            if name.rsplit(".", 1)[-1] == "weight" and param.dim() >= 2:
                total += float(torch.sum(param.double() ** 2))
    return weight * total


def indicator_vector(
    model: Any, episode_length: int, max_length: int, n_samples: int = 256, batch: Any = None
) -> np.ndarray:
    """The indicator vector ``I = (length, td_error, critic_norm)`` of one testing episode.

    Parameters
    ----------
    model
        The learning SB3 TD3/DDPG model.
    episode_length
        Length (steps) of the testing episode just finished, ``0 <= episode_length <= max_length``.
    max_length
        Maximum episode length (steps), ``> 0``.
    n_samples
        Minibatch size for :func:`td_error_indicator`.
    batch
        Optional explicit replay batch for :func:`td_error_indicator`.

    Returns
    -------
    numpy.ndarray
        Shape ``(3,)``, entries in the order of :data:`INDICATOR_NAMES`.

    Raises
    ------
    ValueError
        On bad lengths or a non-finite indicator (e.g. a diverged critic).
    """
    try:
        max_length, episode_length = float(max_length), float(episode_length)
    except (TypeError, ValueError):
        raise ValueError(f"lengths must be numbers, got {episode_length!r} and {max_length!r}") from None
    if not math.isfinite(max_length) or max_length <= 0:
        raise ValueError(f"max_length must be > 0, got {max_length!r}")
    if not 0 <= episode_length <= max_length:
        raise ValueError(f"episode_length must be in [0, max_length={max_length}], got {episode_length}")
    vec = np.array(
        [
            episode_length / max_length,
            td_error_indicator(model, n_samples=n_samples, batch=batch),
            critic_norm_indicator(model),
        ],
        dtype=float,
    )
    bad = [name for name, v in zip(INDICATOR_NAMES, vec, strict=True) if not np.isfinite(v)]
    if bad:
        raise ValueError(f"non-finite indicator(s): {', '.join(bad)} = {vec.tolist()}")
    return vec
