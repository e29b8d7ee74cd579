"""The cart-pendulum swing-up OCP of the thesis (Ch. 3.4, Table 3.1, SPEC.md)."""

from __future__ import annotations

import numpy as np

import models

from .cost import trajectory_cost
from .problem import OCP
from .tasks import SWINGUP, SwingUpTask

__all__ = ["swingup_ocp", "hanging_cost", "make_solver", "solve_swingup"]


def swingup_ocp(
    mu: float = 0.0,
    horizon: float | None = None,
    dt: float | None = None,
    integrator: str = "rk4",
    substeps: int = 5,
    task: SwingUpTask = SWINGUP,
) -> OCP:
    """The SPEC swing-up: x0 = [0, pi, 0, 0], W = diag(2, 1, 0.2, 0.5), V = 0.0005, gamma = 0.99,
    T = 5 s, T_s = 0.05 s, |s| <= 2.4 m, |F| <= 150 N, with the friction ``mu`` as parameter ``p``.

    The objective is the trajectory cost (3.6) of the discrete trajectory.
    """
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"friction mu must be a finite number >= 0, got {mu!r}")
    system = models.get_system("cart_pendulum", s_max=task.s_max, f_max=task.f_max)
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
    )


def hanging_cost(ocp: OCP) -> float:
    """Trajectory cost (3.6) of standing still with the pendulum down (the regret reference)."""
    x = np.tile(ocp.x0, (ocp.N + 1, 1))
    return trajectory_cost(x, np.zeros((ocp.N, ocp.nu)), ocp.cost, ocp.gamma, ocp.dt)


def make_solver(ocp: OCP, solver: str = "ipopt", qp: str = "osqp", **kwargs):
    """An :class:`~ocp.ipopt.IpoptSolver` or :class:`~ocp.sqp.SQPSolver` for ``ocp``."""
    if solver == "ipopt":
        from .ipopt import IpoptSolver

        return IpoptSolver(ocp, **kwargs)
    if solver == "sqp":
        from .sqp import SQPSolver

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

    Returns the :class:`~ocp.solution.OCPSolution`; ``info`` also holds ``hanging_cost`` and
    ``regret_hanging`` (hanging still minus the optimum; thesis: 11.73 at mu = 0).
    """
    from .guesses import solve_multistart

    ocp = swingup_ocp(mu, horizon, dt, integrator=integrator)
    s = make_solver(ocp, solver, qp, **solver_kwargs)
    sol = solve_multistart(s) if multistart else s.solve()
    sol.info["build_time_s"] = s.build_time_s
    sol.info["hanging_cost"] = hanging_cost(ocp)
    sol.info["regret_hanging"] = sol.info["hanging_cost"] - sol.cost
    sol.info["trajectory_cost"] = trajectory_cost(sol.x, sol.u, ocp.cost, ocp.gamma, ocp.dt)
    sol.info["mu"] = mu
    return sol
