"""gymnasium environments of ocrl, registered on import as ``ocrl/<Name>-v<k>``.

>>> import gymnasium as gym
>>> import ocrl.learning  # registers the environments
>>> env = gym.make("ocrl/CartPendulumSwingUp-v0", mu=0.1)
>>> obs, info = env.reset(seed=0)
>>> obs.shape, info["x"].tolist()
((5,), [0.0, 3.141592653589793, 0.0, 0.0])
"""

from __future__ import annotations

import gymnasium as gym

from ocrl.learning.envs.cart_pendulum import (
    CartPendulumSwingUpEnv,
    mirror_swingup,
    swingup_observation,
    swingup_trajectory_cost,
    wrap_angle,
)
from ocrl.learning.envs.compensation import CompensationEnv, make_compensation_env
from ocrl.learning.envs.generic import OCPEnv, make_env
from ocrl.learning.envs.inverted_pendulum import InvertedPendulumEnv
from ocrl.learning.envs.leo_walk import LeoWalkEnv, WalkReward

__all__ = [
    "make_env",
    "OCPEnv",
    "make_compensation_env",
    "CompensationEnv",
    "CartPendulumSwingUpEnv",
    "InvertedPendulumEnv",
    "LeoWalkEnv",
    "WalkReward",
    "register_envs",
    "ENV_IDS",
    "mirror_swingup",
    "swingup_observation",
    "swingup_trajectory_cost",
    "wrap_angle",
]

#: Short names (as used by the CLI) -> registered ids.
ENV_IDS = {
    "cart_pendulum": "ocrl/CartPendulumSwingUp-v0",
    "inverted_pendulum": "ocrl/InvertedPendulum-v0",
    "leo_squat": "ocrl/LeoSquatCompensation-v0",
    "leo_walk": "ocrl/LeoWalk-v0",
}


def register_envs() -> None:
    """Register the environments with gymnasium (idempotent)."""
    specs = {
        "ocrl/CartPendulumSwingUp-v0": "ocrl.learning.envs.cart_pendulum:CartPendulumSwingUpEnv",
        "ocrl/InvertedPendulum-v0": "ocrl.learning.envs.inverted_pendulum:InvertedPendulumEnv",
        "ocrl/LeoSquatCompensation-v0": "ocrl.learning.envs.leo_squat:LeoSquatCompensationEnv",
        "ocrl/LeoWalk-v0": "ocrl.learning.envs.leo_walk:LeoWalkEnv",
    }
    for env_id, entry in specs.items():
        if env_id not in gym.registry:
            # episode limits are the environments' own (truncated at time-out), no TimeLimit wrapper
            gym.register(id=env_id, entry_point=entry)


register_envs()
