"""The methods of a mismatch study that learn on the plant: ``NMPC-learned`` (-``adapt``), ``RL-adapt``, ``MPML``.

Each learns from the plant at the cell's knob value for :attr:`StudySettings.learn_samples`
plant samples (transitions the learner sees; the evaluation episodes, run without exploration
after each round / chunk to draw the learning curve, are not counted) and is scored by its last
evaluation episode. The cell keeps the curve: ``curve = [{"samples", "cost", ...}, ...]``.

* ``NMPC-learned``: RTI on the model with an :class:`~ocrl.models.MLPResidual` acceleration
  (:meth:`~ocrl.models.System.with_residual`), learned in rounds of one exploring episode by
  :class:`~ocrl.learning.residual.ResidualLearner` (fit, gate, deploy as parameters).
  ``NMPC-learned-adapt`` puts the MHE of the estimated parameters in front
  (:class:`~ocrl.estimation.AdaptiveController`; the learner hands the weights to both).
* ``RL-adapt``: the ``RL`` method's policy (trained on the nominal plant, the same cached file)
  trained on for ``learn_samples`` steps on the plant.
* ``MPML``: an SB3 compensator beside the frozen RTI (thesis Ch. 4,
  :func:`~ocrl.learning.make_compensation_env`), trained on the plant for ``learn_samples`` steps
  from scratch, rewarded by the model's one-step prediction error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["LEARNED", "learned_cell", "check_learning_settings"]

#: The methods of this module.
LEARNED: tuple[str, ...] = ("NMPC-learned", "NMPC-learned-adapt", "RL-adapt", "MPML")


def check_learning_settings(settings) -> None:
    """``ValueError`` naming the setting when a learning setting cannot work."""
    s = settings
    if int(s.learn_samples) < 1:
        raise ValueError(f"learn_samples must be >= 1 plant sample, got {s.learn_samples!r}")
    if not (math.isfinite(s.exploration_std) and s.exploration_std >= 0):
        raise ValueError(f"exploration_std must be a finite number >= 0, got {s.exploration_std!r}")
    if not s.residual_hidden or any(int(h) < 1 for h in s.residual_hidden):
        raise ValueError(f"residual_hidden must be positive layer widths, got {s.residual_hidden!r}")
    if int(s.residual_epochs) < 1:
        raise ValueError(f"residual_epochs must be >= 1, got {s.residual_epochs!r}")
    if not (math.isfinite(s.compensation) and 0 < s.compensation <= 1):
        raise ValueError(f"compensation must be in (0, 1] (a fraction of the control range), got {s.compensation!r}")
    if int(s.eval_every) < 1:
        raise ValueError(f"eval_every must be >= 1 sample, got {s.eval_every!r}")


def _rti_model(task, ocp, p_model):
    model = ocp.replace(p=p_model)
    if task.problem.rti_horizon is not None:
        model = model.replace(horizon=float(task.problem.rti_horizon))
    return model


def _run_on_plant(system, ocp, p_plant, options):
    from ocrl.ocp import simulate_closed_loop

    def run(controller, _round=0):
        return simulate_closed_loop(system, controller, ocp.x0, ocp.horizon, ocp.dt, p_true=p_plant,
                                    plant_options=options, cost=ocp.cost, gamma=ocp.gamma)

    return run


def learned_cell(task, system, ocp, knob, p_model, p_plant, options) -> dict[str, Any]:
    """Compute a cell of one of :data:`LEARNED` (see the module docstring)."""
    from ocrl.benchmarks.mismatch.methods import _closed_loop_numbers

    check_learning_settings(task.settings)
    model = _rti_model(task, ocp, p_model)
    run = _run_on_plant(system, ocp, p_plant, options)
    if task.method.startswith("NMPC-learned"):
        res, extra = _nmpc_learned(task, system, model, knob, run)
    elif task.method == "RL-adapt":
        res, extra = _rl_adapt(task, system, ocp.replace(p=p_model), p_plant, options, run)
    elif task.method == "MPML":
        res, extra = _mpml(task, system, model, ocp, p_plant, options, run)
    else:
        raise ValueError(f"unknown learning method {task.method!r}; they are {', '.join(LEARNED)}")
    out = _closed_loop_numbers(res, ocp)
    out.update(extra)
    return out


def _nmpc_learned(task, system, model, knob, run):
    import dataclasses

    from ocrl.benchmarks.mismatch.methods import make_controller
    from ocrl.learning.residual import ResidualLearner
    from ocrl.learning.torch_cpu import configure_torch_cpu
    from ocrl.models import MLPResidual

    configure_torch_cpu(1)
    s = task.settings
    inputs = list(s.residual_inputs) if s.residual_inputs else None
    n_in = len(inputs) if inputs else system.nx + system.nu
    L = system.with_residual(MLPResidual(n_in, system.nx // 2, tuple(s.residual_hidden)), inputs=inputs)
    learned = dataclasses.replace(model, ode=L.ode, p=L.parameters(p=model.p), residual=L.acceleration_residual())
    base = "NMPC-adapt" if task.method.endswith("-adapt") else "NMPC"
    ctrl = make_controller(base, L, learned, s, knob)
    last: dict[str, Any] = {}

    def run_kept(controller, k):
        r = run(controller, k)
        if controller is ctrl:
            last["result"] = r
        return r

    learner = ResidualLearner(L, ctrl, run_kept, p_nominal=model.p, exploration_std=s.exploration_std,
                              substeps=model.substeps, fit_options={"epochs": int(s.residual_epochs)},
                              seed=task.seed)
    hist = learner.learn(rounds=10**9, max_samples=int(s.learn_samples))
    curve = [{"samples": h.samples, "cost": _finite(h.evaluation["cost"]), "accepted": h.accepted,
              "deployed_worse": h.deployed_worse, "error_nominal": _finite(h.error_nominal),
              "error_learned": _finite(h.error_learned), "seconds": h.seconds} for h in hist]
    extra = {"curve": curve, "samples": learner.samples, "fallbacks": int(learner.fallbacks),
             "rounds": len(hist)}
    return last["result"], extra


def _finite(v):
    return float(v) if v is not None and np.isfinite(v) else None


def _chunks(total: int, every: int) -> list[int]:
    out, n = [], 0
    while n < total:
        step = min(every, total - n)
        out.append(step)
        n += step
    return out


def _rl_adapt(task, system, nominal_ocp, p_plant, options, run):
    from stable_baselines3.common.logger import Logger

    from ocrl.benchmarks.mismatch.methods import PolicyOnProblem, _rl_controller
    from ocrl.learning.envs import make_env

    s = task.settings
    pre = _rl_controller(task, system, nominal_ocp)  # the RL method's policy (trained on the nominal plant)
    model = pre._inner.model
    plant_env = _scaled(make_env(system, nominal_ocp, plant=options, p_plant=p_plant), s.rl_reward_scale)
    plant_env.reset(seed=task.seed + 7919)
    model.set_env(plant_env)
    model.set_logger(Logger(folder=None, output_formats=[]))
    curve, done, res = [], 0, None
    for n in _chunks(int(s.learn_samples), int(s.eval_every)):
        model.learn(n, reset_num_timesteps=False)
        done += n
        res = run(PolicyOnProblem(model, plant_env.unwrapped))
        curve.append({"samples": done, "cost": _finite(res.cost)})
    return res, {"curve": curve, "samples": done, "pretrain_steps": int(s.rl_steps)}


def _scaled(env, scale):
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    scale = float(scale)
    return gym.wrappers.TransformReward(Monitor(env), lambda r: scale * r)


def _mpml(task, system, model, ocp, p_plant, options, run):
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger

    from ocrl.learning import make_compensation_env
    from ocrl.learning.torch_cpu import configure_torch_cpu
    from ocrl.ocp import RealTimeIteration

    configure_torch_cpu(1)
    s = task.settings
    nmpc = RealTimeIteration(model)
    u_rl_max = s.compensation * 0.5 * (np.asarray(model.u_max, float) - np.asarray(model.u_min, float))
    # the working set-up of examples/acrobot_mpml.py: SAC, gamma 0.9, 64x64, rewards x100
    env = make_compensation_env(system, model, nmpc, "mpml", plant=options, p_plant=p_plant, u_rl_max=u_rl_max,
                                horizon=ocp.horizon, reward_scale=100.0)
    env.reset(seed=task.seed)
    env.action_space.seed(task.seed)
    steps = int(s.learn_samples)
    agent = SAC("MlpPolicy", env, seed=task.seed, device="cpu", gamma=0.9, learning_starts=min(500, steps // 2),
                policy_kwargs={"net_arch": [64, 64]}, verbose=0)
    agent.set_logger(Logger(folder=None, output_formats=[]))
    curve, done, res = [], 0, None
    for n in _chunks(steps, int(s.eval_every)):
        agent.learn(n, reset_num_timesteps=False)
        done += n
        res = run(env.policy_controller(agent))
        curve.append({"samples": done, "cost": _finite(res.cost)})
    return res, {"curve": curve, "samples": done, "u_rl_max": np.atleast_1d(u_rl_max).tolist()}
