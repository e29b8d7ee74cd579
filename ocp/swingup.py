"""The cart-pendulum swing-up OCP of the thesis (Ch. 3.4, Table 3.1, SPEC.md)."""

from __future__ import annotations

import numpy as np

from ocrl import models
from ocrl.ocp.cost import trajectory_cost
from ocrl.ocp.problem import OCP
from ocrl.ocp.tasks import SWINGUP, SwingUpTask

__all__ = ["swingup_ocp", "hanging_cost", "make_solver", "solve_swingup"]


def swingup_ocp(
    mu: float = 0.0,
    horizon: float | None = None,
    dt: float | None = None,
    integrator: str = "rk4",
    substeps: int = 5,
    task: SwingUpTask = SWINGUP,
    terminal: str = "stage",
) -> OCP:
    """The SPEC swing-up: x0 = [0, pi, 0, 0], W = diag(2, 1, 0.2, 0.5), V = 0.0005, gamma = 0.99,
    T = 5 s, T_s = 0.05 s, |s| <= 2.4 m, |F| <= 150 N, with the friction ``mu`` as parameter ``p``.

    ``terminal="stage"`` (default) makes the objective the trajectory cost (3.6) of the discrete
    trajectory; ``terminal="lqr"`` uses the LQR cost-to-go ``x' P x`` of the upright equilibrium
    (python-control, weights ``W dt`` and ``V dt``) instead, for shorter NMPC horizons.
    """
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"friction mu must be a finite number >= 0, got {mu!r}")
    if terminal not in ("stage", "lqr"):
        raise ValueError(f"terminal must be 'stage' or 'lqr', got {terminal!r}")
    system = models.get_system("cart_pendulum", s_max=task.s_max, f_max=task.f_max)
    terminal_cost = "stage"
    if terminal == "lqr":
        import casadi as ca

        from ocrl.ocp.lqr import LQRController

        dt_ = task.dt if dt is None else dt
        P = ca.DM(LQRController(system, task.W * dt_, task.V * dt_, dt_, p=[mu]).P)

        def terminal_cost(x):
            return ca.bilin(P, x, x)

    return OCP.from_system(
        system,
        horizon=task.horizon if horizon is None else horizon,
        dt=task.dt if dt is None else dt,
        x0=task.x0,
        cost=task.cost,
        gamma=task.gamma,
        p=[mu],
        integrator=integrator,
        substeps=substeps,
        terminal_cost=terminal_cost,
    )


def hanging_cost(ocp: OCP) -> float:
    """Trajectory cost (3.6) of standing still with the pendulum down (the regret reference)."""
    x = np.tile(ocp.x0, (ocp.N + 1, 1))
    return trajectory_cost(x, np.zeros((ocp.N, ocp.nu)), ocp.cost, ocp.gamma, ocp.dt)


def make_solver(ocp: OCP, solver: str = "ipopt", qp: str = "osqp", **kwargs):
    """An :class:`~ocrl.ocp.ipopt.IpoptSolver` or :class:`~ocrl.ocp.sqp.SQPSolver` for ``ocp``."""
    if solver == "ipopt":
        from ocrl.ocp.ipopt import IpoptSolver

        return IpoptSolver(ocp, **kwargs)
    if solver == "sqp":
        from ocrl.ocp.sqp import SQPSolver

        return SQPSolver(ocp, qp=qp, **kwargs)
    raise ValueError(f"unknown solver {solver!r}; choose 'ipopt' or 'sqp'")


def solve_swingup(
    mu: float = 0.0,
    horizon: float | None = None,
    dt: float | None = None,
    solver: str = "ipopt",
    qp: str = "osqp",
    integrator: str = "rk4",
    multistart: bool = True,
    **solver_kwargs,
):
    """Solve the swing-up from the default (structured-multistart) initialisation.

    Returns the :class:`~ocrl.ocp.solution.OCPSolution`; ``info`` also holds ``hanging_cost`` and
    ``regret_hanging`` (hanging still minus the optimum; thesis: 11.73 at mu = 0).
    """
    from ocrl.ocp.guesses import solve_multistart

    ocp = swingup_ocp(mu, horizon, dt, integrator=integrator)
    s = make_solver(ocp, solver, qp, **solver_kwargs)
    sol = solve_multistart(s) if multistart else s.solve()
    sol.info["build_time_s"] = s.build_time_s
    sol.info["hanging_cost"] = hanging_cost(ocp)
    sol.info["regret_hanging"] = sol.info["hanging_cost"] - sol.cost
    sol.info["trajectory_cost"] = trajectory_cost(sol.x, sol.u, ocp.cost, ocp.gamma, ocp.dt)
    sol.info["mu"] = mu
    return sol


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
        from ocrl.estimation.mhe import MovingHorizonEstimator

        std = max(noise, 1e-3)
        if estimator == "mhe":
            est = MovingHorizonEstimator(
                system, task.dt, horizon=20, meas_std=std, prior_param_std=1.0, p_init=[model_mu], mode=mhe_mode
            )
        elif estimator in ("ekf", "ukf"):
            cls = ExtendedKalmanEstimator if estimator == "ekf" else UnscentedKalmanEstimator
            est = cls(system, task.dt, meas_std=std, param_std=3e-3, p_init=[model_mu])
        else:
            raise ValueError(f"unknown estimator {estimator!r}; choose 'mhe', 'ekf' or 'ukf'")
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
