"""The thesis's "RL" and "RL-adapt" on the cart-pendulum swing-up (Ch. 3), on Stable-Baselines3.

* :func:`train_swingup` learns a policy on the plant with friction ``mu`` (thesis: ``mu = 0``,
  the ideal system) and saves the run;
* :func:`adapt_swingup` continues a saved policy on another friction for a fraction of its
  experience (thesis: 5 %), weights and replay buffer restored;
* :func:`evaluate_swingup` assesses a policy in one deterministic 5 s episode from the hanging
  start: the trajectory cost (3.6), the regret against OC re-solved with the true ``mu``,
  constraint violation, and the R^2 of the trajectory to OC's.

The swing-up is symmetric: a policy may swing to the other side than OC does, with the same
cost. Trajectories are therefore returned *aligned* with OC's direction (mirrored
``s, phi, s_dot, phi_dot, F -> -s, 2 pi - phi, ...`` when that matches OC better) with the angle
unwrapped from ``pi``; ``mirrored`` says when that happened. Costs never depend on it: the cost
counts upright on either side (:func:`ocrl.learning.envs.swingup_trajectory_cost`).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.studies.swingup.variants import DEFAULT_VARIANT, TRAINING_VARIANTS, check_variant
from ocrl.learning.sb3 import PolicyController, RLConfig, continue_training, load, load_config, train

__all__ = [
    "SWINGUP_ENV",
    "DEFAULT_STEPS",
    "ADAPT_LEARNING_RATE",
    "TRAINING_VARIANTS",
    "DEFAULT_VARIANT",
    "swingup_config",
    "train_swingup",
    "adapt_swingup",
    "evaluate_swingup",
    "rollout_swingup",
    "align_to_reference",
]

SWINGUP_ENV = "ocrl/CartPendulumSwingUp-v0"
#: Default training budget (environment steps) of "RL" on the swing-up (the issue's target is
#: 300 000, the thesis used 2e7). With the curriculum below SAC first swung up after 30 000 -
#: 60 000 steps in every run so far; ``benchmarks/perf_rl.py`` measures what this budget gives.
DEFAULT_STEPS = 100_000
#: Exploring starts while training (see :class:`ocrl.learning.envs.CartPendulumSwingUpEnv`): 70 % of the
#: training episodes start from a random state, the others hanging at rest (the task itself);
#: assessment always starts hanging at rest.
TRAIN_RANDOM_START_PROB = 0.7
#: Half-widths ``[s, phi, s_dot, phi_dot]`` of the random starts once the curriculum is through
#: (the whole circle of angles).
TRAIN_START_BOX = (1.0, float(np.pi), 1.0, 4.0)
#: The start-state curriculum: random starts grow from this box around the upright goal ...
CURRICULUM_START_BOX = (0.2, 0.3, 0.2, 0.3)
#: ... to :data:`TRAIN_START_BOX` over this many steps (at most half of the run, or of the run
#: ``schedule_steps`` lays it out for). Without it SAC never found the swing-up (all variants up
#: to 180 000 steps hung still): a crash costs -1000, about what hanging forever costs (10 per
#: step over 1 / (1 - gamma) steps), so the learner has no reason to keep a swinging pendulum on
#: the track until it knows how to catch it at the top; started near the top it learns that
#: first, then ever lower starts.
CURRICULUM_STEPS = 60_000
#: Reward scale of the learner (:attr:`ocrl.learning.sb3.RLConfig.reward_scale`).
REWARD_SCALE = 0.01
#: Hyper-parameters of the swing-up baseline over :data:`ocrl.learning.sb3.DEFAULT_HYPERPARAMS`: SAC
#: aims at a lower policy entropy than SB3's default (-dim(A) = -1). Measured on seed 0: regret
#: 1.8-2.1 from 60 000 to 100 000 steps with -4, 2.0-3.2 with -1 (exploration noise left in a
#: policy that has to time one pump to within a sample).
#: Its learning rate decays linearly from SB3's 3e-4 to 3e-5 over the budget: at a constant
#: rate the policy kept moving by a few per cent of the cost between assessments (seed 0:
#: regret 2.4 - 5.7 from 45k to 100k steps, never below 2), decayed it settles (below 2 from
#: 64k on, 1.6 - 1.7 at the end).
#: The replay buffer also stores every transition's mirror image (``mirror_buffer``,
#: :class:`ocrl.learning.buffers.MirroredReplayBuffer`; the swing-up is symmetric under ``s, phi, F ->
#: -s, -phi, -F``). Without it, 2 of 4 seeds settled in a "hard push" swing-up (one big push,
#: twice OC's pendulum speed over the top; regret 5.85 and 4.76 at 100k steps); with it all four
#: went below 2 (first at 67k / 77k / 67k / 53k steps, best 1.04 / 1.19 / 1.13 / 1.08) at the
#: same cost per step. A bigger critic had helped one of the two (256x256) or neither (128x128).
SWINGUP_HYPERPARAMS: dict[str, dict] = {
    "sac": {"target_entropy": -4.0, "learning_rate": {"linear": [3e-4, 3e-5]}, "mirror_buffer": True}
}
#: Steps between the learner's assessments of its deterministic policy from the fixed start
#: (no exploring starts), scored by the trajectory cost (3.6) of its own episode (the measure
#: of the regret, :func:`ocrl.learning.envs.swingup_trajectory_cost`); the best assessed policy is
#: kept (:attr:`ocrl.learning.sb3.RLConfig.keep_best`).
#: Scoring by the shaped return instead adds the shaping's terminal potential, which ranked an
#: adapted policy ending a little off-centre below its starting policy although its cost was
#: lower.
SELECT_EVERY = 1_000
#: "RL-adapt" restarts the learning-rate decay over its own steps (3e-4 -> 3e-5): a learner
#: moved to another system learns again. Continuing at the decayed 3e-5 changed little in 5 %
#: of the experience (a seed-0 policy at mu = 0.1: regret 5.32 frozen, 4.97 continued, 3.70 restarted).
ADAPT_LEARNING_RATE: dict = {"linear": [3e-4, 3e-5]}


def swingup_config(
    mu: float = 0.0,
    steps: int = DEFAULT_STEPS,
    seed: int = 0,
    algo: str = "sac",
    variant: str = DEFAULT_VARIANT,
    schedule_steps: int | None = None,
    **hyper,
) -> RLConfig:
    """The :class:`~ocrl.learning.sb3.RLConfig` of the swing-up baseline: exploring starts with a
    start-state curriculum (:data:`CURRICULUM_STEPS`), rewards scaled by :data:`REWARD_SCALE`
    for the learner, the best of its periodically assessed policies kept (:data:`SELECT_EVERY`),
    run as the :data:`TRAINING_VARIANTS` ``variant`` says, ``hyper`` overriding the algorithm's
    defaults (and the variant's).

    ``schedule_steps`` lays the learning-rate decay and the curriculum out for a run of that many
    steps (default: ``steps``); with ``steps < schedule_steps`` the run is the first ``steps``
    steps of the longer one, step for step (its best policy up to there is kept)."""
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"mu must be a finite number >= 0, got {mu!r}")
    if schedule_steps is not None and (
        isinstance(schedule_steps, bool) or not isinstance(schedule_steps, (int, np.integer)) or schedule_steps < 1
    ):
        raise ValueError(f"schedule_steps must be an integer >= 1, got {schedule_steps!r}")
    plan = int(steps) if schedule_steps is None else int(schedule_steps)
    change = TRAINING_VARIANTS[check_variant(variant)]
    env_kwargs = {
        "mu": float(mu),
        "random_start_prob": TRAIN_RANDOM_START_PROB,
        "random_start_box": list(TRAIN_START_BOX),
        **change.get("env_kwargs", {}),
    }
    curriculum = {"steps": min(CURRICULUM_STEPS, max(1, plan // 2)), "from": list(CURRICULUM_START_BOX)}
    hyperparams = {**SWINGUP_HYPERPARAMS.get(str(algo).lower(), {}), **change.get("hyperparams", {}), **hyper}
    rate = hyperparams.get("learning_rate")
    if plan != int(steps) and isinstance(rate, dict) and not {"until", "steps"} & set(rate):
        hyperparams["learning_rate"] = {**rate, "steps": plan}  # decays over `plan` steps, not over this run
    return RLConfig(
        env=SWINGUP_ENV,
        env_kwargs=env_kwargs,
        algo=algo,
        steps=steps,
        seed=seed,
        hyperparams=hyperparams,
        reward_scale=REWARD_SCALE,
        start_curriculum=curriculum,
        keep_best={"every": SELECT_EVERY, "env_kwargs": {"random_start_prob": 0.0}, "objective": "cost"},
        backend=change.get("backend", "sb3"),
        n_envs=change.get("n_envs", 1),
    )


def train_swingup(
    out_dir: str | Path,
    *,
    mu: float = 0.0,
    steps: int = DEFAULT_STEPS,
    seed: int = 0,
    algo: str = "sac",
    variant: str = DEFAULT_VARIANT,
    schedule_steps: int | None = None,
    progress: bool = False,
    callback=None,
    **hyper,
) -> Path:
    """Train "RL" on the plant with friction ``mu`` and save it to ``out_dir`` (cached: a finished
    run of the same configuration there is reused). ``schedule_steps``: as in
    :func:`swingup_config`. ``callback``: SB3 callback(s), e.g. a
    :class:`~ocrl.learning.callbacks.ProgressFile`. Returns ``out_dir``."""
    out = Path(out_dir)
    config = swingup_config(mu, steps, seed, algo, variant, schedule_steps=schedule_steps, **hyper)
    train(config, out, progress=progress, callback=callback)
    return out


def adapt_swingup(
    from_dir: str | Path,
    out_dir: str | Path,
    *,
    mu: float,
    fraction: float = 0.05,
    seed: int = 0,
    progress: bool = False,
) -> Path:
    """ "RL-adapt": continue the policy of ``from_dir`` on the plant with friction ``mu`` for
    ``fraction`` of its training steps, the learning rate of SAC restarting its decay
    (:data:`ADAPT_LEARNING_RATE`); saved to ``out_dir`` (cached). Returns ``out_dir``."""
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"mu must be a finite number >= 0, got {mu!r}")
    lr = ADAPT_LEARNING_RATE if load_config(from_dir).algo == "sac" else None
    return continue_training(
        from_dir,
        out_dir,
        env_kwargs={"mu": float(mu)},
        fraction=fraction,
        seed=seed,
        learning_rate=lr,
        progress=progress,
    )


def rollout_swingup(controller, mu: float, duration: float | None = None) -> dict[str, Any]:
    """One assessment episode of a controller (toolbox protocol) on the swing-up plant.

    Runs the gymnasium environment itself (same plant, same termination), so the assessment is
    what the policy was trained on. Returns ``x`` (K+1, 4, angle unwrapped), ``u`` (K, 1),
    ``violated`` and ``steps``. After a violation the episode ends (absorbing, as in training).
    """
    from ocrl.learning.envs import CartPendulumSwingUpEnv, wrap_angle

    env = CartPendulumSwingUpEnv(mu=mu)
    if duration is not None:
        env.max_steps = int(round(duration / env.task.dt))
    _, info = env.reset()
    controller.reset(info["x"])
    xs, us = [info["x"]], []
    violated = False
    for k in range(env.max_steps):
        # the controller sees the angle unwrapped (continuous from pi), as in the closed-loop
        # simulator: a model-based controller's cost is not periodic in the angle
        u = np.asarray(controller(xs[-1], k * env.task.dt), float).reshape(1)
        _, _, terminated, _, info = env.step(u / env.task.f_max)
        xn = info["x"].copy()
        xn[1] = xs[-1][1] + wrap_angle(xn[1] - xs[-1][1])
        xs.append(xn)
        us.append(info["u"])
        if terminated:
            violated = bool(info["violated"])
            break
    return {"x": np.array(xs), "u": np.array(us).reshape(-1, 1), "violated": violated, "steps": len(us)}


def align_to_reference(x, u, x_ref) -> tuple[np.ndarray, np.ndarray, bool]:
    """Mirror a swing-up trajectory into the direction of ``x_ref`` if that fits it better.

    The mirror image of ``(s, phi, s_dot, phi_dot, F)`` (angle unwrapped from ``pi``) is
    ``(-s, 2 pi - phi, -s_dot, -phi_dot, -F)``; it has the same cost. Returns ``(x, u, mirrored)``.
    """
    from ocrl.learning.envs import mirror_swingup

    x, u, x_ref = np.asarray(x, float), np.asarray(u, float), np.asarray(x_ref, float)
    k = min(len(x), len(x_ref))
    xm = mirror_swingup(x)
    if np.sum((xm[:k] - x_ref[:k]) ** 2) < np.sum((x[:k] - x_ref[:k]) ** 2):
        return xm, -u, True
    return x, u, False


def evaluate_swingup(run_dir, *, mu: float, seed: int = 0, model=None) -> dict[str, Any]:
    """Assess the policy of ``run_dir`` (or an in-memory ``model``) on the plant with friction ``mu``.

    Returns ``cost`` (3.6 over the episode), ``oc_cost`` and ``regret`` (OC re-solved with the
    true ``mu``, 5 s), ``violated``, ``x``/``u`` (aligned with OC, lists), ``mirrored``, ``r2``
    (per component s, phi, sd, phid, F against OC) and ``steps_trained``. A violated run has
    ``cost``/``regret`` of the truncated episode and is excluded from means by the regret study
    (the thesis does not draw it).
    """
    from ocrl.learning.envs import swingup_trajectory_cost
    from ocrl.ocp.closed_loop import r_squared
    from ocrl.ocp.problems.swingup import SWINGUP

    if model is None:
        model = load(run_dir)
        steps_trained = load_config(run_dir).steps
    else:
        steps_trained = int(getattr(model, "num_timesteps", 0))
    ctrl = PolicyController(model, _observe, SWINGUP.f_max)
    roll = rollout_swingup(ctrl, mu)
    oc = _oc_reference(float(mu))
    x, u, mirrored = align_to_reference(roll["x"], roll["u"], oc.x)
    cost = swingup_trajectory_cost(roll["x"], roll["u"], SWINGUP)  # the learner's own selection measure
    k = len(u)
    r2 = dict(
        zip(
            ["s", "phi", "sd", "phid", "F"],
            [*np.atleast_1d(r_squared(x[: k + 1], oc.x[: k + 1])), float(r_squared(u[:, 0], oc.u[:k, 0]))],
            strict=True,
        )
    )
    return {
        "cost": cost,
        "oc_cost": float(oc.cost),
        "regret": cost - float(oc.cost),
        "violated": roll["violated"],
        "x": x.tolist(),
        "u": u.tolist(),
        "mirrored": mirrored,
        "r2": {k_: float(v) for k_, v in r2.items()},
        "mu": float(mu),
        "seed": int(seed),
        "steps_trained": int(steps_trained),
    }


@functools.lru_cache(maxsize=64)
def _oc_reference(mu: float):
    """OC at ``mu`` (deterministic), solved once per process: a study assesses many policies at
    the same friction values. Read only."""
    from ocrl.ocp.problems.swingup import solve_swingup

    return solve_swingup(mu)


def _observe(x):
    from ocrl.learning.envs import swingup_observation

    return swingup_observation(x)
