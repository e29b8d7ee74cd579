"""Results of OCP solves."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["OCPSolution"]


@dataclass
class OCPSolution:
    """One solve of a multiple-shooting OCP.

    Attributes
    ----------
    status : str
        Solver's return status.
    success : bool
        Whether the solver reports convergence.
    cost : float
        Objective value (for the default terminal cost: the trajectory cost (3.6) of ``x``, ``u``).
    t : numpy.ndarray, shape (N + 1,)
    x : numpy.ndarray, shape (N + 1, nx)
    u : numpy.ndarray, shape (N, nu)
    iterations : int
    solve_time_s : float
        Wall time of the solver call(s), excluding building and compiling.
    solver : str
    w : numpy.ndarray
        The raw NLP variables (interleaved ``x_0, u_0, ..., x_N``).
    lam_g, lam_x : numpy.ndarray or None
        Multipliers, for warm starts.
    info : dict
        Extras, e.g. which initial guess won a multistart and the costs of all candidates.
    """

    status: str
    success: bool
    cost: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    iterations: int
    solve_time_s: float
    solver: str
    w: np.ndarray
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary (lists instead of arrays)."""
        return {
            "status": self.status,
            "success": self.success,
            "cost": self.cost,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "solver": self.solver,
            "t": self.t.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "info": self.info,
        }
