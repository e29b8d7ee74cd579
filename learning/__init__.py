"""Learning beside the controller: gymnasium environments, the Stable-Baselines3 layer, RL
compensators, difference models, exploration and damage measures, curriculum learning.

RL never replaces the controller here: it plugs in beside NMPC (:class:`CompensatedController`,
CAL / MPML rewards), or runs as a baseline through :func:`train` (SB3), under the same controller
protocol (:class:`PolicyController`).

Importing the package registers the environments (``ocrl/CartPendulumSwingUp-v0``,
``ocrl/InvertedPendulum-v0``, ``ocrl/LeoSquatCompensation-v0``, ``ocrl/LeoWalk-v0``) with
gymnasium. The names below are loaded when first used, so that ``import ocrl.learning`` does not
import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ocrl.learning import envs  # noqa: F401  (registers the environments)

#: Public name -> the module that defines it (loaded on first access).
_EXPORTS = {
    "RLConfig": "sb3",
    "train": "sb3",
    "load": "sb3",
    "load_config": "sb3",
    "continue_training": "sb3",
    "evaluate": "sb3",
    "make_algorithm": "sb3",
    "make_env": "sb3",
    "learning_rate_schedule": "sb3",
    "PolicyController": "sb3",
    "ALGORITHMS": "sb3",
    "DEFAULT_HYPERPARAMS": "sb3",
    "algorithm_class": "algorithms",
    "CriticLearningRate": "algorithms",
    "PolicyWarmup": "algorithms",
    "KeepNoiseState": "algorithms",
    "CompensatedController": "compensators",
    "COMPENSATION_MODES": "compensators",
    "make_compensation_env": "envs.compensation",
    "CompensationEnv": "envs.compensation",
    "ResidualLearner": "residual",
    "ExploringController": "residual",
    "Transitions": "residual",
    "deploy_parameters": "residual",
    "DifferenceModel": "diffmodel",
    "DiffModelConfig": "diffmodel",
    "MirroredReplayBuffer": "buffers",
    "KeepBestPolicy": "callbacks",
    "PeriodicAssessment": "callbacks",
    "StartCurriculum": "callbacks",
    "SafetyMonitor": "callbacks",
    "TqdmCallback": "callbacks",
    "ProgressFile": "callbacks",
    "read_progress": "callbacks",
    "AR1ActionNoise": "exploration",
    "ActionGrid": "exploration",
    "make_strategy": "exploration",
    "STRATEGIES": "exploration",
    "GearboxFatigue": "damage",
    "SNCurve": "damage",
    "DamageMonitor": "damage",
    "DamageCallback": "damage",
    "SarsaLambda": "sarsa",
    "TileCoder": "sarsa",
    "configure_torch_cpu": "torch_cpu",
    "configure_jax_cpu": "jax_cpu",
}

__all__ = [
    "envs",
    "RLConfig",
    "train",
    "load",
    "load_config",
    "continue_training",
    "evaluate",
    "make_algorithm",
    "make_env",
    "learning_rate_schedule",
    "PolicyController",
    "ALGORITHMS",
    "DEFAULT_HYPERPARAMS",
    "algorithm_class",
    "CriticLearningRate",
    "PolicyWarmup",
    "KeepNoiseState",
    "CompensatedController",
    "COMPENSATION_MODES",
    "ResidualLearner",
    "ExploringController",
    "Transitions",
    "deploy_parameters",
    "make_compensation_env",
    "CompensationEnv",
    "DifferenceModel",
    "DiffModelConfig",
    "MirroredReplayBuffer",
    "KeepBestPolicy",
    "PeriodicAssessment",
    "StartCurriculum",
    "SafetyMonitor",
    "TqdmCallback",
    "ProgressFile",
    "read_progress",
    "AR1ActionNoise",
    "ActionGrid",
    "make_strategy",
    "STRATEGIES",
    "GearboxFatigue",
    "SNCurve",
    "DamageMonitor",
    "DamageCallback",
    "SarsaLambda",
    "TileCoder",
    "configure_torch_cpu",
    "configure_jax_cpu",
]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"ocrl.learning.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ocrl.learning' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


if TYPE_CHECKING:  # for type checkers and IDEs
    from ocrl.learning.algorithms import CriticLearningRate, KeepNoiseState, PolicyWarmup, algorithm_class
    from ocrl.learning.buffers import MirroredReplayBuffer
    from ocrl.learning.callbacks import (
        KeepBestPolicy,
        PeriodicAssessment,
        ProgressFile,
        SafetyMonitor,
        StartCurriculum,
        TqdmCallback,
        read_progress,
    )
    from ocrl.learning.compensators import COMPENSATION_MODES, CompensatedController
    from ocrl.learning.damage import DamageCallback, DamageMonitor, GearboxFatigue, SNCurve
    from ocrl.learning.diffmodel import DifferenceModel, DiffModelConfig
    from ocrl.learning.envs.compensation import CompensationEnv, make_compensation_env
    from ocrl.learning.exploration import STRATEGIES, ActionGrid, AR1ActionNoise, make_strategy
    from ocrl.learning.jax_cpu import configure_jax_cpu
    from ocrl.learning.sarsa import SarsaLambda, TileCoder
    from ocrl.learning.sb3 import (
        ALGORITHMS,
        DEFAULT_HYPERPARAMS,
        PolicyController,
        RLConfig,
        continue_training,
        evaluate,
        learning_rate_schedule,
        load,
        load_config,
        make_algorithm,
        make_env,
        train,
    )
    from ocrl.learning.torch_cpu import configure_torch_cpu
