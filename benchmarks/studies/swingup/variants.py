"""How the swing-up's RL baseline is trained, by name (without importing torch, SB3 or JAX).

A variant changes how the learner runs, not what it learns: the implementation
(:data:`ocrl.learning.sb3.BACKENDS`), the environments stepped together and the update
hyper-parameters that go with them. Rewards, curriculum and policy selection are those of
:func:`ocrl.benchmarks.studies.swingup.rl.swingup_config` in every variant.
``benchmarks/perf_rl_backends.py`` measures their speed and their steps to regret < 2.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TRAINING_VARIANTS", "DEFAULT_VARIANT", "check_variant"]

#: Variants by name: ``backend``, ``n_envs`` (:class:`ocrl.learning.sb3.RLConfig`), ``hyperparams``
#: over the study's and ``env_kwargs`` of the training environments (how they step, not what).
TRAINING_VARIANTS: dict[str, dict[str, Any]] = {
    # SB3 on torch, one environment, one gradient step per environment step
    "sb3": {},
    "sb3-train-freq-2": {"hyperparams": {"train_freq": 2}},
    "sb3-4-envs": {"n_envs": 4},
    # SBX (JAX): the whole update compiled by XLA
    "sbx": {"backend": "sbx"},
    # SBX, the environment's plant step compiled (System.plant_step; equal to simulate to ~1e-15)
    "sbx-compiled-plant": {"backend": "sbx", "env_kwargs": {"compiled_plant": True}},
    # ... and its updates four at a time (one compiled call every 4 steps; still one per step)
    "sbx-compiled-plant-train-freq-4-utd1": {"backend": "sbx", "hyperparams": {"train_freq": 4, "gradient_steps": 4},
                                             "env_kwargs": {"compiled_plant": True}},
    # SBX, four environments, two gradient steps per vector step (half an update per environment step)
    "sbx-4-envs": {"backend": "sbx", "n_envs": 4, "hyperparams": {"gradient_steps": 2}},
    "sbx-4-envs-utd1": {"backend": "sbx", "n_envs": 4, "hyperparams": {"gradient_steps": 4}},
    "sbx-4-envs-utd1-compiled-plant": {"backend": "sbx", "n_envs": 4, "hyperparams": {"gradient_steps": 4},
                                       "env_kwargs": {"compiled_plant": True}},
}
#: The variant :func:`swingup_config` uses unless told otherwise.
DEFAULT_VARIANT = "sb3"


def check_variant(name: str) -> str:
    """``name`` if it is a variant; ``ValueError`` listing them otherwise."""
    if name not in TRAINING_VARIANTS:
        raise ValueError(f"unknown RL training variant {name!r}; choose one of {list(TRAINING_VARIANTS)}")
    return name
