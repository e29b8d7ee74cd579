"""Choose an OCP solver by name."""

from __future__ import annotations

from typing import Any

from ocrl.ocp.problem import OCP

__all__ = ["SOLVERS", "make_solver"]

#: Solver names :func:`make_solver` knows.
SOLVERS = ("ipopt", "sqp")


def make_solver(ocp: OCP, solver: str = "ipopt", qp: str = "osqp", **kwargs: Any):
    """An :class:`~ocrl.ocp.ipopt.IpoptSolver` or :class:`~ocrl.ocp.sqp.SQPSolver` for ``ocp``.

    Parameters
    ----------
    ocp : OCP
    solver : {"ipopt", "sqp"}
        IPOPT with the exact Hessian, or Gauss-Newton SQP.
    qp : str
        The SQP's QP backend (``"osqp"`` or ``"proxsuite"``); ignored by IPOPT.
    **kwargs
        Passed to the solver.
    """
    if solver == "ipopt":
        from ocrl.ocp.ipopt import IpoptSolver

        return IpoptSolver(ocp, **kwargs)
    if solver == "sqp":
        from ocrl.ocp.sqp import SQPSolver

        return SQPSolver(ocp, qp=qp, **kwargs)
    raise ValueError(f"unknown solver {solver!r}; choose one of {list(SOLVERS)}")
