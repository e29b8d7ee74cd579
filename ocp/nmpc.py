"""Ideal NMPC ("iNMPC" in the thesis): the OCP solved to convergence at every sample."""

from __future__ import annotations

import time

import numpy as np

from ocrl.ocp.controller import ControllerBase
from ocrl.ocp.guesses import solve_multistart
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.problem import OCP

__all__ = ["IdealNMPC"]


class IdealNMPC(ControllerBase):
    """Receding-horizon NMPC that solves its OCP to convergence at every sample (no time limit).

    Parameters
    ----------
    ocp : OCP
        The controller's problem (horizon, sampling time, model parameters ``p``, bounds).
    solver : IpoptSolver, optional
        Default: IPOPT on the (compiled) multiple-shooting NLP, tolerance 1e-7.
    multistart_on_reset : bool
        Initialise with the structured multistart (the best known optimum) at :meth:`reset`.

    Notes
    -----
    Every call warm-starts IPOPT from the previous solution shifted by one interval. If that
    solve fails, the structured multistart is tried; if that fails too, the shifted previous
    plan's first control is applied and the step is reported as a failure (``success=False``).
    """

    def __init__(self, ocp: OCP, solver: IpoptSolver | None = None, multistart_on_reset: bool = True) -> None:
        super().__init__(ocp.nu, ocp.nx, ocp.u_min, ocp.u_max)
        self.ocp = ocp
        self.solver = solver or IpoptSolver(ocp)
        self.ms = self.solver.ms
        self.p = ocp.p.copy()
        self.multistart_on_reset = multistart_on_reset
        self.solution = None
        self.failures = 0
        self.init_time_s = 0.0

    def set_parameters(self, p) -> None:
        """Model parameters used from the next sample on (e.g. an MHE estimate)."""
        self.p = self.ms.check_p(p)

    def predicted_state(self) -> np.ndarray | None:
        """The model's prediction of the current state: the last plan's second node (its first right
        after :meth:`reset`); ``None`` before :meth:`reset`."""
        if self.solution is None:
            return None
        xs, _ = self.ms.unpack(self.solution.w)
        return xs[0 if getattr(self, "_fresh", False) else 1].copy()

    def _reset(self, x0) -> None:
        x0 = self.ocp.x0 if x0 is None else x0
        t0 = time.perf_counter()
        self.solution = (
            solve_multistart(self.solver, x0=x0, p=self.p)
            if self.multistart_on_reset
            else (self.solver.solve(x0=x0, p=self.p))
        )
        self._fresh = True
        self.failures = 0
        self.init_time_s = time.perf_counter() - t0

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        if self.solution is None:
            self._reset(x)
        if getattr(self, "_fresh", False) and np.allclose(x, self.solution.x[0], atol=1e-12):
            sol = self.solution  # reset() just solved from this very state
            self._fresh = False
            self.set_status(sol.status, sol.success, sol.iterations, cost=sol.cost)
            return self.clip(sol.u[0])
        self._fresh = False
        guess = self.ms.shift(self.solution.w)
        sol = self.solver.solve(x0=x, p=self.p, guess=guess, t0=t)
        tries = 1
        if not sol.success:
            sol = solve_multistart(self.solver, x0=x, p=self.p, t0=t)
            tries += 1
        if sol.success:
            self.solution = sol
            self.set_status(sol.status, True, sol.iterations, cost=sol.cost, tries=tries)
            return self.clip(sol.u[0])
        # fall back to the shifted previous plan, reported as a failure
        self.failures += 1
        _, u_prev = self.ms.unpack(guess)
        self.solution.w = guess
        self.set_status(f"failed:{sol.status}", False, sol.iterations, tries=tries)
        return self.clip(u_prev[0])
