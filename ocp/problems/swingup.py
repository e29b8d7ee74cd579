"""The cart-pendulum swing-up: the task as data and its OCP.

The task of the thesis's Ch. 3.4 / Table 3.1 with the weights of the authors' released benchmark
code (W = diag(2, 1, 0.2, 0.5); the text prints diag(1, 0.5, 2, 0.2), but only the code's weights
reproduce the thesis's regret of hanging still, 11.73): swing the pendulum up from hanging and
balance it, with the cart on a 4.8 m track.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocrl import models
from ocrl.ocp.cost import QuadraticCost, trajectory_cost
from ocrl.ocp.problem import OCP
from ocrl.ocp.solvers import make_solver

__all__ = ["SwingUpTask", "SWINGUP", "swingup_ocp", "hanging_cost", "solve_swingup"]


@dataclass(frozen=True)
class SwingUpTask:
    """The cart-pendulum swing-up of Ch. 3.4 / Table 3.1 (weights as the authors' released code)."""

    x0: np.ndarray = field(default_factory=lambda: np.array([0.0, np.pi, 0.0, 0.0]))
    W: np.ndarray = field(default_factory=lambda: np.diag([2.0, 1.0, 0.2, 0.5]))
    V: np.ndarray = field(default_factory=lambda: np.array([[0.0005]]))
    gamma: float = 0.99
    horizon: float = 5.0
    dt: float = 0.05
    s_max: float = 2.4
    f_max: float = 150.0

    @property
    def cost(self) -> QuadraticCost:
        return QuadraticCost(self.W, self.V)

    @property
    def n_intervals(self) -> int:
        return int(round(self.horizon / self.dt))


#: The thesis's task with its default numbers.
SWINGUP = SwingUpTask()




def swingup_ocp(
    mu: float = 0.0,
    horizon: float | None = None,
    dt: float | None = None,
    integrator: str = "rk4",
    substeps: int = 5,
    task: SwingUpTask = SWINGUP,
    terminal: str = "stage",
) -> OCP:
    """The thesis's swing-up: x0 = [0, pi, 0, 0], W = diag(2, 1, 0.2, 0.5), V = 0.0005, gamma = 0.99,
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
    ``regret_hanging`` (hanging still minus the optimum).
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
