"""SQP with a Gauss-Newton Hessian; the QPs go to OSQP or ProxSuite.

For least-squares costs (every :class:`~ocrl.ocp.cost.QuadraticCost`) the Hessian of the objective
is the Gauss-Newton Hessian and constant; the curvature of the dynamics is neglected. The
step is globalised with an l1 merit function and Armijo backtracking. The same evaluation
and QP-assembly code serves the real-time iteration of :mod:`ocrl.ocp.rti`.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ocrl.models.codegen import codegen_enabled, compile_functions
from ocrl.ocp.problem import OCP
from ocrl.ocp.qp import QPBackend, make_qp
from ocrl.ocp.solution import OCPSolution
from ocrl.ocp.transcription import MultipleShooting

__all__ = ["SQPSolver", "GaussNewtonFunctions"]


def _to_csc(dm: ca.DM) -> sp.csc_matrix:
    sparsity = dm.sparsity()
    r, c = sparsity.get_triplet()
    return sp.csc_matrix((np.array(dm.nonzeros()), (r, c)), shape=dm.shape)


class GaussNewtonFunctions:
    """The functions an SQP/RTI iteration evaluates, built (and compiled) once.

    ``fg(w, p) -> (f, g)``, ``lin(w, p) -> (grad_f, jac_g)`` and the constant-pattern
    objective Hessian ``hess_f(w, p)``.
    """

    def __init__(self, ms: MultipleShooting, codegen: bool | str = "auto") -> None:
        w, p = ms.nlp["x"], ms.nlp["p"]
        f, g = ms.nlp["f"], ms.nlp["g"]
        fns = [
            ca.Function("gn_fg", [w, p], [f, g]),
            ca.Function("gn_lin", [w, p], [ca.gradient(f, w), ca.jacobian(g, w)]),
            ca.Function("gn_hess", [w, p], [ca.hessian(f, w)[0]]),
        ]
        self.codegen = ms.expandable and codegen_enabled(codegen)
        if self.codegen:
            fns = compile_functions(fns, tag="ocp_gn")
        self.fg, self.lin, self.hess = fns

    def hessian(self, w, p, reg: float = 1e-9) -> sp.csc_matrix:
        H = _to_csc(self.hess(w, p))
        return (H + reg * sp.eye(H.shape[0], format="csc")).tocsc()

    def linearize(self, w, p) -> tuple[np.ndarray, sp.csc_matrix]:
        gf, Jg = self.lin(w, p)
        return np.array(gf).ravel(), _to_csc(Jg)

    def values(self, w, p) -> tuple[float, np.ndarray]:
        f, g = self.fg(w, p)
        return float(f), np.array(g).ravel()


class SQPSolver:
    """Gauss-Newton SQP for multiple-shooting OCPs.

    Parameters
    ----------
    ocp : OCP or MultipleShooting
    qp : {"osqp", "proxsuite"} or QPBackend
    tol : float
        Convergence: step ``||d||_inf`` and constraint violation below ``tol``.
    max_iter : int
    codegen : bool or "auto"
        Compile the evaluation functions (cached; see :mod:`ocrl.models.codegen`).
    qp_options : dict, optional
        Passed to the QP backend.
    """

    name = "sqp"

    def __init__(
        self,
        ocp: OCP | MultipleShooting,
        qp: str | QPBackend = "osqp",
        tol: float = 1e-6,
        max_iter: int = 300,
        codegen: bool | str = "auto",
        qp_options: dict | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.ms = ocp if isinstance(ocp, MultipleShooting) else MultipleShooting(ocp)
        self.ocp = self.ms.ocp
        self.qp = make_qp(qp, **(qp_options or {}))
        self.tol = tol
        self.max_iter = int(max_iter)
        self.fun = GaussNewtonFunctions(self.ms, codegen)
        self.codegen = self.fun.codegen
        self._eye = sp.eye(self.ms.nw, format="csc")
        self.restoration_weight = 1e3
        self.build_time_s = time.perf_counter() - t0

    @property
    def name_full(self) -> str:
        return f"sqp-{self.qp.name}"

    def _violation(self, g: np.ndarray) -> np.ndarray:
        ms = self.ms
        return np.maximum(ms.lbg - g, 0) + np.maximum(g - ms.ubg, 0)

    def qp_step(self, w, p, lbw, ubw, H=None, warm=None):
        """Assemble and solve the QP at ``w``; returns (QPResult, f, g, grad_f, jac_g, relaxed)."""
        ms = self.ms
        f, g = self.fun.values(w, p)
        gf, Jg = self.fun.linearize(w, p)
        H = self.fun.hessian(w, p) if H is None else H
        A = sp.vstack([Jg, self._eye], format="csc")
        lo = np.concatenate([ms.lbg - g, lbw - w])
        hi = np.concatenate([ms.ubg - g, ubw - w])
        res = self.qp.solve(H, gf, A, lo, hi, *(warm or (None, None)))
        relaxed = False
        if not res.success:
            # Far from a solution the linearised constraints can be infeasible (or too badly
            # conditioned for the QP solver: unstable dynamics amplify the defects over the
            # horizon). Restoration step: the dynamics become a quadratic penalty
            # rho ||Jg d + g||^2, leaving only the always-feasible variable bounds.
            self.qp.reset()
            rho = self.restoration_weight
            Hr = (H + rho * (Jg.T @ Jg)).tocsc()
            gr = gf + rho * (Jg.T @ g)
            res = self.qp.solve(Hr, gr, self._eye, lbw - w, ubw - w)
            self.qp.reset()
            relaxed = True
        return res, f, g, gf, Jg, relaxed

    def solve(self, x0=None, p=None, guess=None, t0: float = 0.0) -> OCPSolution:
        """Solve from ``x0`` with parameters ``p``, starting from ``guess`` (as for IPOPT; ``t0``: the
        time of the first node, for a time-varying reference)."""
        ms = self.ms
        x0 = ms.check_x0(x0)
        p = ms.nlp_parameters(p, t0)
        lbw, ubw = ms.bounds(x0)
        if isinstance(guess, OCPSolution):
            w = guess.w.copy()
        elif isinstance(guess, tuple):
            w = ms.pack(*guess)
        elif guess is not None:
            w = np.asarray(guess, float).ravel().copy()
        else:
            w = ms.pack(np.tile(x0, (ms.N + 1, 1)), np.zeros((ms.N, ms.nu)))
        w = np.clip(w, lbw, ubw)
        H = self.fun.hessian(w, p)  # constant for least-squares costs
        rho, status, success, it = 1.0, "max_iter", False, 0
        y = None
        t0 = time.perf_counter()
        qp_time, n_relaxed = 0.0, 0
        for it in range(1, self.max_iter + 1):  # noqa: B007 - it is reported after the loop
            res, f, g, gf, _, relaxed = self.qp_step(w, p, lbw, ubw, H)
            qp_time += res.time_s
            n_relaxed += relaxed
            if not res.success:
                status = f"qp_failed:{res.status}"
                break
            d, y = res.x, res.y
            viol = self._violation(g)
            step = float(np.max(np.abs(d)))
            if step < self.tol and float(np.max(viol, initial=0.0)) < self.tol:
                status, success = "converged", True
                break
            # l1 merit, penalty above the largest constraint multiplier
            rho = max(rho, 1.1 * float(np.max(np.abs(y[: ms.ng]), initial=0.0)))
            merit0 = f + rho * float(np.sum(viol))
            dmerit = float(gf @ d) - rho * float(np.sum(viol))
            alpha = 1.0
            while True:
                w_try = w + alpha * d
                f_t, g_t = self.fun.values(w_try, p)
                merit = f_t + rho * float(np.sum(self._violation(g_t)))
                if merit <= merit0 + 1e-4 * alpha * min(dmerit, 0.0) or alpha < 1e-6:
                    break
                alpha *= 0.5
            w = np.clip(w_try, lbw, ubw)
        dt = time.perf_counter() - t0
        f, g = self.fun.values(w, p)
        x, u = ms.unpack(w)
        lam_g = y[: ms.ng] if y is not None else None
        return OCPSolution(
            status=status,
            success=success,
            cost=f,
            t=ms.t,
            x=x,
            u=u,
            iterations=it,
            solve_time_s=dt,
            solver=self.name_full,
            w=w,
            lam_g=lam_g,
            info={
                "codegen": self.codegen,
                "qp_time_s": qp_time,
                "relaxed_qps": n_relaxed,
                "max_violation": float(np.max(self._violation(g))),
            },
        )
