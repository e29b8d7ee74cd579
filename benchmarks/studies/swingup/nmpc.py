"""NMPC closed loops of the swing-up study: the thesis's iNMPC and RTI controllers, frozen or
adaptive (MHE, EKF, UKF), on a plant whose friction differs from the controller's model."""

from __future__ import annotations

import warnings

import numpy as np

from ocrl import models
from ocrl.ocp.problems.swingup import SWINGUP, solve_swingup, swingup_ocp

__all__ = ["nmpc_controller", "run_nmpc_swingup", "learned_swingup_controller", "run_learned_swingup",
           "NominalPlanSolver", "RefinedPlanSolver"]


def nmpc_controller(kind: str, model_mu: float = 0.0, qp: str = "auto", horizon: float | None = None):
    """The thesis's NMPC controllers on the swing-up: ``"inmpc"`` (IPOPT to convergence every
    sample, horizon 5 s) or ``"rti"`` (real-time iteration, horizon 3 s = 60 intervals)."""
    if kind == "inmpc":
        from ocrl.ocp.nmpc import IdealNMPC

        return IdealNMPC(swingup_ocp(model_mu, horizon=horizon or SWINGUP.horizon))
    if kind == "rti":
        from ocrl.ocp.rti import RealTimeIteration

        return RealTimeIteration(swingup_ocp(model_mu, horizon=horizon or 3.0), qp=qp)
    raise ValueError(f"unknown controller {kind!r}; choose 'inmpc' or 'rti'")


def run_nmpc_swingup(
    controller: str = "rti",
    mu: float = 0.0,
    model_mu: float = 0.0,
    qp: str = "auto",
    duration: float = 5.0,
    noise: float = 0.0,
    seed: int = 0,
    horizon: float | None = None,
    estimator: str | None = None,
    mhe_mode: str = "ideal",
) -> dict:
    """Closed loop of an NMPC controller on the cart-pendulum plant with friction ``mu``.

    The controller's model has friction ``model_mu`` (default 0: the frozen ideal model of the
    thesis). With ``estimator="mhe"``, ``"ekf"`` or ``"ukf"`` the controller is adaptive (the thesis's
    *-adapt): the estimate of ``mu`` (starting from ``model_mu``) is handed to it every sample,
    and the result adds ``mu_hat`` (per sample) and ``estimator_ms`` {median, p95, max}.
    ``mhe_mode`` is the MHE's mode: ``"ideal"`` (solved to convergence) or ``"rti"`` (one
    Gauss-Newton step per sample, the real-time pairing for ``controller="rti"``).
    Returns the closed-loop record (``ClosedLoopResult.to_dict()``) plus ``regret``
    against OC re-solved with the true ``mu``, ``r2`` (per component, vs the OC trajectory, over
    the common horizon) and the OC cost.
    """
    from ocrl.ocp.closed_loop import r_squared, simulate_closed_loop

    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive number, got {duration!r}")
    if not np.isfinite(mu) or mu < 0 or not np.isfinite(model_mu) or model_mu < 0:
        raise ValueError(f"friction values must be finite and >= 0, got mu={mu!r}, model_mu={model_mu!r}")
    task = SWINGUP
    system = models.get_system("cart_pendulum")
    ctrl = nmpc_controller(controller, model_mu, qp, horizon)
    if estimator is not None:
        from ocrl.estimation.adaptive import AdaptiveController
        from ocrl.estimation.kalman import ExtendedKalmanEstimator, UnscentedKalmanEstimator

        std = max(noise, 1e-3)
        if estimator == "mhe":
            # the thesis's MHE: plain least squares on every sample, no gate, no Huber loss, no
            # limit on the step, the arrival cost's mean the window's smoothed estimate (the
            # library's default is the filtered one, consistent with its covariance). The library's
            # gate rejects one consistent sample in a thousand (gate_probability 0.999; measured
            # NIS mean 4.0 on 4 entries, max 17.5 against the gate's 18.5 in one noisy run), which
            # would change recorded results that were computed without it; said here, not in the
            # cell's key, which stays as recorded.
            est = _study_mhe(system, [model_mu], mhe_mode, noise)
        elif estimator in ("ekf", "ukf"):
            cls = ExtendedKalmanEstimator if estimator == "ekf" else UnscentedKalmanEstimator
            est = cls(system, task.dt, estimate=("mu",), substeps=2, meas_std=std, param_std=3e-3, p_init=[model_mu])
        else:
            raise ValueError(f"unknown estimator {estimator!r}; choose 'mhe', 'ekf' or 'ukf'")
        with warnings.catch_warnings():
            # the study's estimators keep their 2 RK4 substeps on purpose (its recorded results were
            # computed so); a user's own AdaptiveController is still warned about the mismatch
            warnings.filterwarnings("ignore", message="the estimator integrates with RK4 steps")
            ctrl = AdaptiveController(ctrl, est)
    res = simulate_closed_loop(
        system,
        ctrl,
        task.x0,
        duration,
        task.dt,
        p_true=[mu],
        cost=task.cost,
        gamma=task.gamma,
        noise_std=noise,
        seed=seed,
    )
    out = res.to_dict()
    # the contract lists both phases; ideal NMPC has no preparation phase (all work is feedback)
    out["timing"].setdefault("preparation_ms", {"median": 0.0, "p95": 0.0, "max": 0.0})
    oc = solve_swingup(mu, horizon=duration if abs(duration / task.dt - round(duration / task.dt)) < 1e-9 else None)
    k = min(len(oc.u), len(res.u))
    xr = np.asarray(res.x)[: k + 1]
    ur = np.asarray(res.u)[:k]
    r2x = r_squared(xr, oc.x[: k + 1])
    r2u = r_squared(ur, oc.u[:k])
    out.update(
        {
            "controller": controller,
            "qp": qp if controller == "rti" else None,
            "mu": mu,
            "model_mu": model_mu,
            "oc_cost": oc.cost,
            "regret": out["cost"] - oc.cost,
            "r2": dict(
                zip(
                    ["s", "phi", "sd", "phid", "F"],
                    [*np.atleast_1d(r2x).tolist(), *np.atleast_1d(r2u).tolist()],
                    strict=True,
                )
            ),
            "init_time_s": getattr(ctrl, "init_time_s", None),
            "estimator": estimator,
            "mhe_mode": mhe_mode if estimator == "mhe" else None,
        }
    )
    if estimator is not None:
        out["mu_hat"] = [st["p_hat"][0] for st in res.stats]
        out["estimator_ms"] = out["timing"].get("estimator_ms")
    return out


def _study_mhe(system, model_p, mode: str, noise: float = 0.0, substeps: int = 2, prior_param_std: float = 1.0):
    """The study's MHE of mu (see :func:`run_nmpc_swingup`) on ``system`` starting from ``model_p``
    (the full parameter vector: ``[mu]``, or ``[mu, theta]`` for a learned model)."""
    from ocrl.estimation.mhe import MovingHorizonEstimator

    return MovingHorizonEstimator(
        system, SWINGUP.dt, horizon=20, estimate=("mu",), substeps=substeps, meas_std=max(noise, 1e-3),
        prior_param_std=prior_param_std, p_init=model_p, mode=mode, gate=False, loss="l2", param_rate_max=None,
        arrival_update="smoothed",
    )


class NominalPlanSolver:
    """The initial NLP of an RTI on a learned model solved on its nominal model (the residual's
    weights zero): the RTI's ``init_solver``. The RTI starts from the plan the nominal model makes
    and then iterates on the learned model, as NMPC-adapt starts from the plan of its initial
    estimate (mu = 0). Planned on the learned model instead, the RTI's 3 s multistart sometimes
    keeps the near-rest candidate, nearly as cheap over 3 s at large mu, and the closed loop then
    swings up late (at mu = 0.2 regret 8.76 against ~0.01; the study page, "NMPC on a learned
    model"). The study uses :class:`RefinedPlanSolver`.

    Parameters
    ----------
    ocp : OCP
        The RTI's problem (on the learned model).
    learned : ResidualSystem
        Its model (for the residual's slice of the parameters and its zero weights).
    """

    def __init__(self, ocp, learned) -> None:
        from ocrl.ocp.ipopt import IpoptSolver

        self.solver = IpoptSolver(ocp)
        self.ms = self.solver.ms
        self._slice, self._zero = learned.residual_slice, learned.residual.zero_theta()

    def nominal(self, p) -> np.ndarray:
        q = np.array(p, float, copy=True)
        q[self._slice] = self._zero
        return q

    def solve(self, x0=None, p=None, guess=None, t0: float = 0.0):
        return self.solver.solve(x0, None if p is None else self.nominal(p), guess=guess, t0=t0)


class RefinedPlanSolver(NominalPlanSolver):
    """The nominal model's best plan (:func:`~ocrl.ocp.guesses.solve_multistart` on the nominal
    model), then one IPOPT solve on the learned model from it: the learned model's optimum on the
    nominal plan's branch (an RTI ``init_solver`` with ``init_multistart=False``)."""

    def solve(self, x0=None, p=None, guess=None, t0: float = 0.0):
        from ocrl.ocp.guesses import solve_multistart

        p = self.solver.ms.check_p(self.solver.ocp.p if p is None else p)
        nom = solve_multistart(self.solver, x0=x0, p=self.nominal(p), t0=t0)
        sol = self.solver.solve(x0, p, guess=(nom.x, nom.u), t0=t0)
        sol.info["nominal_plan_cost"] = nom.cost
        return sol if sol.success else nom


def learned_swingup_controller(
    hidden=(16, 16),
    inputs=("phi", "phid"),
    activation: str = "tanh",
    bound: float = 3.0,
    model_mu: float = 0.0,
    horizon: float = 3.0,
    estimator: str | None = None,
    mhe_mode: str = "rti",
    plan: str = "refined",
    mhe_prior_std: float = 1.0,
):
    """``(learned_system, controller)``: the study's RTI (horizon 3 s) on the cart-pendulum model with
    friction ``model_mu`` and a learned residual acceleration ``MLPResidual(len(inputs), 2, hidden)``
    of ``inputs`` (names of ``s, phi, sd, phid, F``; ``None``: all), its weights zero (the nominal
    model) until :class:`~ocrl.learning.residual.ResidualLearner` deploys a fit. With
    ``estimator="mhe"`` the RTI is wrapped in an :class:`~ocrl.estimation.AdaptiveController` with
    the study's MHE of mu on the learned model (``mhe_mode`` as in :func:`run_nmpc_swingup`; its
    prior standard deviation of mu ``mhe_prior_std``, the study's 1 by default).
    ``plan="nominal"`` solves the RTI's initial NLP on the nominal model (:class:`NominalPlanSolver`),
    ``"refined"`` on the learned one from the nominal model's plan (:class:`RefinedPlanSolver`),
    ``"learned"`` on the learned one with the RTI's multistart (its default)."""
    import dataclasses

    from ocrl.models import MLPResidual
    from ocrl.ocp.rti import RealTimeIteration

    task = SWINGUP
    nominal = models.get_system("cart_pendulum", s_max=task.s_max, f_max=task.f_max)
    n_in = 5 if inputs is None else len(inputs)
    learned = nominal.with_residual(MLPResidual(n_in, 2, tuple(hidden), activation, bound),
                                    inputs=None if inputs is None else list(inputs))
    base = swingup_ocp(model_mu, horizon=horizon)
    ocp = dataclasses.replace(base, ode=learned.ode, p=learned.parameters(p=base.p),
                              residual=learned.acceleration_residual())
    if plan not in ("nominal", "refined", "learned"):
        raise ValueError(f"plan must be 'nominal', 'refined' or 'learned', got {plan!r}")
    if plan == "learned":
        ctrl = RealTimeIteration(ocp)
    elif plan == "nominal":
        ctrl = RealTimeIteration(ocp, init_solver=NominalPlanSolver(ocp, learned))
    else:
        ctrl = RealTimeIteration(ocp, init_solver=RefinedPlanSolver(ocp, learned), init_multistart=False)
    if estimator is None:
        return learned, ctrl
    if estimator != "mhe":
        raise ValueError(f"unknown estimator {estimator!r} for the learned model; choose 'mhe' or None")
    from ocrl.estimation.adaptive import AdaptiveController

    est = _study_mhe(learned, learned.parameters(p=[model_mu]), mhe_mode, prior_param_std=mhe_prior_std)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="the estimator integrates with RK4 steps")
        return learned, AdaptiveController(ctrl, est)


def run_learned_swingup(
    mu: float = 0.0,
    samples: int = 1000,
    seed: int = 0,
    duration: float = 5.0,
    hidden=(16, 16),
    inputs=("phi", "phid"),
    activation: str = "tanh",
    bound: float = 3.0,
    exploration_std: float = 0.03,
    epochs: int = 300,
    substeps: int = 5,
    model_mu: float = 0.0,
    estimator: str | None = None,
    mhe_mode: str = "rti",
    mhe_prior_std: float = 1.0,
    plan: str = "refined",
    progress=None,
) -> dict:
    """NMPC-learned (and, with ``estimator="mhe"``, NMPC-learned-adapt): the RTI of
    :func:`learned_swingup_controller` whose residual is learned on the plant with friction ``mu``
    by :class:`~ocrl.learning.residual.ResidualLearner` from ``samples`` plant samples (episodes of
    ``duration`` s from the swing-up's start, controls with exploration noise ``exploration_std`` of
    the force range, seeded by ``seed``; each round fits a fresh residual on all the data but a
    held-out fifth, ``epochs`` of Adam, and deploys it when it predicts the held-out fifth better
    than the nominal model; otherwise the nominal model, counted as a fallback). ``plan``,
    ``estimator``, ``mhe_mode`` and ``mhe_prior_std`` (the MHE's prior standard deviation of mu; the
    study's MHE: 1) as in :func:`learned_swingup_controller`.

    Returns the record of the last evaluation episode (the deployed model, no exploration) as
    :func:`run_nmpc_swingup` does (``cost``, ``regret`` against OC at ``mu``, ``r2``, ``x``, ``u``,
    ...), plus ``learning``: per round ``samples``, ``regret`` of its evaluation episode,
    ``accepted``, the held-out one-step errors, the fit's and the round's seconds; and the totals
    ``samples``, ``rounds``, ``fallbacks``, ``seconds``.
    """
    import time

    from ocrl.learning.residual import ResidualLearner
    from ocrl.ocp.closed_loop import simulate_closed_loop

    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"friction mu must be finite and >= 0, got {mu!r}")
    task = SWINGUP
    t0 = time.perf_counter()
    plant = models.get_system("cart_pendulum")
    learned, ctrl = learned_swingup_controller(hidden, inputs, activation, bound, model_mu,
                                               estimator=estimator, mhe_mode=mhe_mode, plan=plan,
                                               mhe_prior_std=mhe_prior_std)
    episode = int(round(duration / task.dt))
    rounds = max(1, -(-int(samples) // episode))
    last: dict = {}

    def run(controller, k):
        res = simulate_closed_loop(plant, controller, task.x0, duration, task.dt, p_true=[mu], cost=task.cost,
                                   gamma=task.gamma)
        if controller is ctrl:
            last["result"] = res
        return res

    learner = ResidualLearner(learned, ctrl, run, p_nominal=[model_mu], exploration_std=exploration_std,
                              substeps=substeps, fit_options={"epochs": int(epochs)}, seed=int(seed))
    history = learner.learn(rounds, max_samples=int(samples), progress=progress)
    res = last["result"]
    out = _closed_loop_record(res, ctrl, mu, duration)
    oc_cost = out["oc_cost"]
    out.update({"controller": "rti", "qp": "auto", "model_mu": model_mu, "estimator": estimator,
                "mhe_mode": mhe_mode if estimator == "mhe" else None})
    if estimator is not None:
        out["mu_hat"] = [st["p_hat"][0] for st in res.stats]
    out["learning"] = {
        "rounds": [
            {"round": h.round, "samples": h.samples, "regret": float(h.evaluation["cost"] - oc_cost),
             "collect_regret": float(h.collect_cost - oc_cost), "accepted": bool(h.accepted),
             "error_nominal": float(h.error_nominal), "error_learned": float(h.error_learned),
             "fit_s": float((h.fit or {}).get("seconds", float("nan"))), "seconds": float(h.seconds)}
            for h in history
        ],
        "samples": int(learner.samples),
        "fallbacks": int(learner.fallbacks),
        "seconds": time.perf_counter() - t0,
    }
    return out


def _closed_loop_record(res, ctrl, mu: float, duration: float) -> dict:
    """``res.to_dict()`` with the OC cost at ``mu``, the regret and R^2 per component against OC."""
    from ocrl.ocp.closed_loop import r_squared

    task = SWINGUP
    out = res.to_dict()
    out["timing"].setdefault("preparation_ms", {"median": 0.0, "p95": 0.0, "max": 0.0})
    oc = solve_swingup(mu, horizon=duration if abs(duration / task.dt - round(duration / task.dt)) < 1e-9 else None)
    k = min(len(oc.u), len(res.u))
    r2x = np.atleast_1d(r_squared(np.asarray(res.x)[: k + 1], oc.x[: k + 1]))
    r2u = np.atleast_1d(r_squared(np.asarray(res.u)[:k], oc.u[:k]))
    out.update({"mu": mu, "oc_cost": oc.cost, "regret": out["cost"] - oc.cost,
                "r2": dict(zip(["s", "phi", "sd", "phid", "F"], [*r2x.tolist(), *r2u.tolist()], strict=True)),
                "init_time_s": getattr(ctrl, "init_time_s", None)})
    return out
