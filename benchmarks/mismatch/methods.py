"""The methods of a mismatch study and the computation of one cell.

A cell is one method on the plant at one knob value, for one seed. ``OC`` solves the OCP with
the plant's value of the knob (the regret baseline; for a plant-option knob, which no model has,
it is the nominal model's optimum). ``iNMPC`` / ``NMPC`` are :class:`~ocrl.ocp.IdealNMPC` /
:class:`~ocrl.ocp.RealTimeIteration` on the nominal model; ``*-adapt`` put a
:class:`~ocrl.estimation.MovingHorizonEstimator` of the declared parameters in front
(:class:`~ocrl.estimation.AdaptiveController`). ``RL`` trains an SB3 policy on the nominal
plant (:func:`ocrl.learning.envs.make_env`) and runs it on every plant. The methods that learn
on the plant (``NMPC-learned``, ``NMPC-learned-adapt``, ``RL-adapt``, ``MPML``) are in
:mod:`ocrl.benchmarks.mismatch.learned`.

Cell functions never raise: an error is returned as ``status="failed"`` and recorded.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.mismatch.problem import Knob, MismatchProblem

__all__ = ["METHODS", "ADAPTIVE", "STOCHASTIC", "LEARNING", "CellTask", "StudySettings", "run_cell", "plant_of"]

METHODS: tuple[str, ...] = ("OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt", "RL", "NMPC-learned",
                             "NMPC-learned-adapt", "RL-adapt", "MPML")
ADAPTIVE: tuple[str, ...] = ("iNMPC-adapt", "NMPC-adapt", "NMPC-learned-adapt")
STOCHASTIC: tuple[str, ...] = ("RL", "NMPC-learned", "NMPC-learned-adapt", "RL-adapt", "MPML")
#: The methods that learn on the plant (:mod:`ocrl.benchmarks.mismatch.learned`), with a learning curve.
LEARNING: tuple[str, ...] = ("NMPC-learned", "NMPC-learned-adapt", "RL-adapt", "MPML")


@dataclass(frozen=True)
class StudySettings:
    """What every cell of a study shares (besides the problem and the knob).

    Attributes
    ----------
    nominal : float or None
        The models' value of a parameter knob (default: the System's nominal ``p0``).
    estimate : tuple of str
        Parameters the adaptive methods estimate (default: the knob, when it is a parameter).
    mhe_window : int
        MHE window in samples.
    meas_std : float
        Standard deviation of the measurement noise the MHE assumes (the plant is measured exactly).
    prior_param_std : float
        Arrival-cost standard deviation of the estimated parameters.
    rl_steps : int
        SB3 training budget of ``RL`` (environment steps, on the nominal plant).
    rl_algo : str
        SB3 algorithm (``"sac"``, ``"td3"``, ``"ppo"`` ...).
    rl_hyperparams : dict
        Overrides of the algorithm's constructor arguments (the user's RL configuration; the
        defaults are :data:`ocrl.learning.sb3.DEFAULT_HYPERPARAMS`).
    rl_reward_scale : float
        Factor on the rewards the learner sees.
    learn_samples : int
        Plant samples (transitions) each learning method (:data:`LEARNING`) learns from at the
        cell's knob value (1000 as ``ocrl mismatch --learn-samples``: every setting is part of the
        study's configuration, so the library's and the command's defaults are the same).
    eval_every : int
        ``RL-adapt`` and ``MPML``: plant samples between two evaluation episodes of the learning
        curve (``NMPC-learned`` evaluates after each round, one episode of collection).
    exploration_std : float
        ``NMPC-learned``: noise on the collected controls, a fraction of each control's range.
    residual_hidden : tuple of int
        ``NMPC-learned``: hidden widths of the :class:`~ocrl.models.MLPResidual`.
    residual_inputs : tuple of str
        ``NMPC-learned``: the states/controls the residual sees (default: all of ``[x, u]``).
    residual_epochs : int
        ``NMPC-learned``: epochs of each fit.
    compensation : float
        ``MPML``: the compensation's bound, a fraction of half the control range.
    out_dir : str
        The study's folder (trained policies are kept in ``out_dir/policies``).
    """

    nominal: float | None = None
    estimate: tuple[str, ...] = ()
    mhe_window: int = 20
    meas_std: float = 1e-3
    prior_param_std: float = 1.0
    rl_steps: int = 20_000
    rl_algo: str = "sac"
    rl_hyperparams: dict[str, Any] = field(default_factory=dict)
    rl_reward_scale: float = 0.01
    learn_samples: int = 1000
    eval_every: int = 500
    exploration_std: float = 0.03
    residual_hidden: tuple[int, ...] = (32, 32)
    residual_inputs: tuple[str, ...] = ()
    residual_epochs: int = 300
    compensation: float = 0.25
    out_dir: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "estimate", tuple(self.estimate))
        object.__setattr__(self, "residual_hidden", tuple(int(h) for h in self.residual_hidden))
        object.__setattr__(self, "residual_inputs", tuple(self.residual_inputs or ()))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["estimate"] = list(self.estimate)
        d["residual_hidden"] = list(self.residual_hidden)
        d["residual_inputs"] = list(self.residual_inputs)
        d.pop("out_dir")
        return d


@dataclass(frozen=True)
class CellTask:
    """One cell, as sent to a worker."""

    method: str
    value: float
    seed: int
    problem: MismatchProblem
    knob: str
    settings: StudySettings

    @property
    def name(self) -> str:
        return cell_name(self.method, self.value, self.seed)


def cell_name(method: str, value: float, seed: int) -> str:
    """The cell's file stem: ``NMPC-adapt_v0.25_s0``."""
    return f"{method}_v{round(float(value), 9):g}_s{seed}"


def plant_of(system, knob: Knob, value: float, nominal: np.ndarray):
    """``(p_model, p_plant, plant_options)`` for a knob value."""
    p_model = nominal.copy()
    if knob.is_parameter:
        p_plant = nominal.copy()
        p_plant[list(system.param_names).index(knob.name)] = value
        return p_model, p_plant, None
    return p_model, nominal.copy(), knob.plant_options(value)


def nominal_parameters(system, ocp, knob: Knob, settings: StudySettings) -> np.ndarray:
    p = np.asarray(ocp.p, float).copy()
    if knob.is_parameter and settings.nominal is not None:
        p[list(system.param_names).index(knob.name)] = float(settings.nominal)
    return p


def run_cell(task: CellTask) -> dict[str, Any]:
    """Compute one cell; returns ``status`` ``"ok"`` with the run's numbers, or ``"failed"`` with ``error``."""
    t0 = time.perf_counter()
    try:
        out = _compute(task)
        out["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failing cell is recorded, not fatal
        out = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _compute(task: CellTask) -> dict[str, Any]:
    system, ocp = task.problem.build(task.knob)
    knob = Knob(task.knob)
    nominal = nominal_parameters(system, ocp, knob, task.settings)
    p_model, p_plant, options = plant_of(system, knob, task.value, nominal)
    if task.method == "OC":
        return _oc(system, ocp, p_plant if knob.is_parameter else p_model)
    if task.method in LEARNING:
        from ocrl.benchmarks.mismatch.learned import learned_cell

        return learned_cell(task, system, ocp, knob, p_model, p_plant, options)
    if task.method == "RL":
        controller = _rl_controller(task, system, ocp.replace(p=p_model))
    else:
        model = ocp.replace(p=p_model)
        if task.method.startswith("NMPC") and task.problem.rti_horizon is not None:
            model = model.replace(horizon=float(task.problem.rti_horizon))
        controller = make_controller(task.method, system, model, task.settings, knob)
    return _closed_loop(system, ocp, controller, p_plant, options)


def _oc(system, ocp, p) -> dict[str, Any]:
    from ocrl.ocp import IpoptSolver, solve_multistart, trajectory_cost

    sol = solve_multistart(IpoptSolver(ocp.replace(p=p)))
    x, u = np.asarray(sol.x), np.asarray(sol.u)
    out = {"converged": bool(sol.success), "solver_status": sol.status, "failures": 0, "violation_samples": 0,
           "x": x.tolist(), "u": u.tolist(), "guess": sol.info.get("guess"),
           "final_error": float(np.linalg.norm(x[-1] - ocp.cost.x_ref))}
    out["cost"] = float(trajectory_cost(x, u, ocp.cost, ocp.gamma, ocp.dt)) if sol.success else None
    return out


def make_controller(method: str, system, ocp, settings: StudySettings, knob: Knob):
    """The controller of an (i)NMPC method on the model ``ocp`` (its ``p`` is the model's)."""
    from ocrl.ocp import IdealNMPC, RealTimeIteration

    base, _, adapt = method.partition("-")
    if base not in ("iNMPC", "NMPC") or adapt not in ("", "adapt"):
        raise ValueError(f"unknown method {method!r}; methods are {', '.join(METHODS)}")
    ctrl = IdealNMPC(ocp) if base == "iNMPC" else RealTimeIteration(ocp)
    if not adapt:
        return ctrl
    from ocrl.estimation import AdaptiveController, MovingHorizonEstimator

    estimate = settings.estimate or ((knob.name,) if knob.is_parameter else ())
    if not estimate:
        raise ValueError(f"the knob {knob.name!r} is not a model parameter: say which parameters the adaptive "
                         "methods estimate (estimate=..., --estimate)")
    # the thesis's MHE: plain least squares on every sample (no gate, no Huber loss, no step limit,
    # the smoothed arrival update), as the study's recorded cells were computed; the library's
    # robust defaults are left out on purpose (the gate rejects about one consistent sample in a
    # thousand), not in the cell's key
    mhe = MovingHorizonEstimator(system, ocp.dt, horizon=settings.mhe_window, estimate=tuple(estimate),
                                 meas_std=settings.meas_std, prior_param_std=settings.prior_param_std,
                                 p_init=ocp.p, substeps=ocp.substeps, mode="ideal" if base == "iNMPC" else "rti",
                                 gate=False, loss="l2", param_rate_max=None, arrival_update="smoothed")
    return AdaptiveController(ctrl, mhe)


def _closed_loop(system, ocp, controller, p_plant, options) -> dict[str, Any]:
    from ocrl.ocp import simulate_closed_loop

    res = simulate_closed_loop(system, controller, ocp.x0, ocp.horizon, ocp.dt, p_true=p_plant,
                               plant_options=options, cost=ocp.cost, gamma=ocp.gamma)
    return _closed_loop_numbers(res, ocp)


def _closed_loop_numbers(res, ocp) -> dict[str, Any]:
    """What a cell stores of a closed loop on the plant."""
    out = {
        "cost": None if res.cost is None or not np.isfinite(res.cost) else float(res.cost),
        "failures": int(res.failures),
        "restorations": int(res.restorations),
        "violation_samples": int(res.violations["samples"]),
        "final_error": float(np.linalg.norm(res.x[-1] - ocp.cost.x_ref)),
        "x": res.x.tolist(),
        "u": res.u.tolist(),
        "timing": res.timing,
    }
    p_hat = [s["p_hat"] for s in res.stats if "p_hat" in s]
    if p_hat:
        out["p_hat_final"] = [float(v) for v in p_hat[-1]]
    return out


# --- RL -----------------------------------------------------------------------------------------


def rl_config_dict(task: CellTask) -> dict[str, Any]:
    """What the RL policy of a seed depends on (its cache key)."""
    s = task.settings
    return {"problem": task.problem.to_dict(), "knob": task.knob, "nominal": s.nominal, "steps": s.rl_steps,
            "algo": s.rl_algo, "hyperparams": s.rl_hyperparams, "reward_scale": s.rl_reward_scale,
            "seed": task.seed}


def _rl_controller(task: CellTask, system, ocp):
    """Train (once per seed, cached under ``out_dir/policies``) on the nominal plant; the policy as a controller.

    The learner sees the rewards times ``rl_reward_scale`` (returns of order one suit SB3's
    defaults); the policy acts in ``[-1, 1]``, scaled to the problem's control bounds.
    """
    import gymnasium as gym
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.monitor import Monitor

    from ocrl.benchmarks.engine.store import config_hash
    from ocrl.learning.algorithms import base_class
    from ocrl.learning.envs import make_env
    from ocrl.learning.sb3 import DEFAULT_HYPERPARAMS
    from ocrl.learning.torch_cpu import configure_torch_cpu

    s = task.settings
    if s.rl_algo not in DEFAULT_HYPERPARAMS:
        raise ValueError(f"unknown RL algorithm {s.rl_algo!r}; choose one of {list(DEFAULT_HYPERPARAMS)}")
    configure_torch_cpu(1)
    env = make_env(system, ocp, p_plant=ocp.p)
    path = Path(s.out_dir or ".") / "policies" / f"rl-{config_hash(rl_config_dict(task))}" / "model.zip"
    cls = base_class(s.rl_algo)
    if path.exists():
        model = cls.load(path, device="cpu")
    else:
        scale = float(s.rl_reward_scale)
        learner_env = gym.wrappers.TransformReward(Monitor(env), lambda r: scale * r)
        learner_env.reset(seed=task.seed)
        learner_env.action_space.seed(task.seed)
        kw = {**DEFAULT_HYPERPARAMS[s.rl_algo], **s.rl_hyperparams}
        model = cls("MlpPolicy", learner_env, seed=task.seed, verbose=0, device="cpu", **kw)
        model.set_logger(Logger(folder=None, output_formats=[]))
        model.learn(int(s.rl_steps))
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
    return PolicyOnProblem(model, env)


class PolicyOnProblem:
    """An SB3 policy acting on an :func:`~ocrl.learning.envs.make_env` problem, as a controller."""

    def __init__(self, model, env) -> None:
        from ocrl.learning.sb3 import PolicyController

        self._inner = PolicyController(model, env.observe, 1.0)
        self._env = env

    def reset(self, x0=None) -> None:
        self._inner.reset(x0)

    def __call__(self, x, t: float = 0.0):
        return self._env.action_to_control(self._inner(x, t))

    @property
    def stats(self):
        return self._inner.stats
