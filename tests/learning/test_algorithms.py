"""The SB3 algorithm changes (``ocrl.learning.algorithms``): each one does what it says, on a real
SB3 model, and nothing else changes when none is asked for."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

from ocrl.learning.algorithms import (
    CriticLearningRate,
    KeepNoiseState,
    PolicyWarmup,
    algorithm_class,
    base_class,
)


def _env():
    return gym.make("Pendulum-v1")


def test_no_change_is_the_plain_sb3_class():
    assert algorithm_class("sac") is SAC and algorithm_class("TD3") is TD3 and base_class("ppo") is PPO


def test_critic_rate_and_weight_decay_reach_the_critic_only():
    cls = algorithm_class("ddpg", critic_learning_rate=1e-3, critic_weight_decay=2e-3)
    assert issubclass(cls, DDPG) and issubclass(cls, CriticLearningRate)
    model = cls("MlpPolicy", _env(), learning_rate=1e-4, learning_starts=10, batch_size=8, buffer_size=100,
                policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    model.learn(20)
    critic = model.critic.optimizer.param_groups[0]
    actor = model.actor.optimizer.param_groups[0]
    assert critic["lr"] == 1e-3 and critic["weight_decay"] == 2e-3
    assert actor["lr"] == 1e-4 and actor["weight_decay"] == 0


def test_kept_noise_state_survives_a_new_learn_call_and_sb3_resets_it_otherwise():
    for keep in (True, False):
        cls = algorithm_class("td3", keep_noise_state=True)
        assert issubclass(cls, KeepNoiseState)
        noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.5 * np.ones(1))
        model = cls("MlpPolicy", _env(), action_noise=noise, learning_starts=5, batch_size=8, buffer_size=100,
                    policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
        model.learn(10)
        model.keep_noise_state = keep
        before = model.action_noise.noise_prev.copy()
        assert np.any(before != 0)  # the process has moved
        model._setup_learn(10, reset_num_timesteps=False)
        after = model.action_noise.noise_prev
        assert np.array_equal(after, before) == keep  # SB3 itself resets the process to zero
        if not keep:
            assert np.all(after == 0)


def test_policy_warmup_is_added_for_off_policy_algorithms():
    cls = algorithm_class("sac", warmup="policy")
    assert issubclass(cls, PolicyWarmup) and cls.__name__ == "SACPolicyWarmup"


def test_bad_requests_name_the_problem():
    with pytest.raises(ValueError, match="unknown algorithm 'a2c'"):
        algorithm_class("a2c")
    with pytest.raises(ValueError, match="critic_learning_rate concerns td3/ddpg, not sac"):
        algorithm_class("sac", critic_learning_rate=1e-3)
    with pytest.raises(ValueError, match="critic_learning_rate must be > 0"):
        algorithm_class("td3", critic_learning_rate=0.0)
    with pytest.raises(ValueError, match="critic_weight_decay must be >= 0"):
        algorithm_class("td3", critic_weight_decay=-1.0)
    with pytest.raises(ValueError, match="off-policy algorithms"):
        algorithm_class("ppo", warmup="policy")
    with pytest.raises(ValueError, match="warmup must be 'uniform'"):
        algorithm_class("td3", warmup="random")
