"""Learning: gymnasium environments, Stable-Baselines3 baselines, RL compensators.

Importing the package registers the environments ``ocrl/CartPendulumSwingUp-v0`` and
``ocrl/InvertedPendulum-v0`` with gymnasium.
"""

from ocrl.learning import envs  # noqa: F401  (registers the environments)
