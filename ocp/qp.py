"""QP backends for SQP, real-time iterations and MHE: sparse OSQP and ProxSuite, dense ProxSuite.

Both solve ``min 1/2 d'Hd + g'd  s.t.  l <= A d <= u`` (rows with ``l == u`` are equalities)
and keep their factorisation set-up between calls when the sparsity pattern is unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["QPResult", "QPBackend", "OSQPBackend", "ProxSuiteBackend", "DenseProxQP", "make_qp", "QP_BACKENDS"]

_BIG = 1e30  # OSQP's infinity


@dataclass
class QPResult:
    """Solution of one QP: primal ``x``, multipliers ``y`` of ``A`` rows (sign: ``H d + g + A'y = 0``)."""

    x: np.ndarray
    y: np.ndarray
    success: bool
    status: str
    iterations: int
    time_s: float


class QPBackend:
    """Interface: ``solve(H, g, A, l, u, x0=None, y0=None) -> QPResult`` (``H``, ``A`` sparse)."""

    name = "base"

    def reset(self) -> None:
        """Forget the set-up and warm-start state (e.g. after an infeasible QP)."""

    def solve(self, H, g, A, l, u, x0=None, y0=None) -> QPResult:  # pragma: no cover - interface
        raise NotImplementedError


class OSQPBackend(QPBackend):
    """OSQP (operator splitting) with warm starts and matrix updates on a fixed pattern."""

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-8, eps_rel: float = 1e-8, max_iter: int = 20000, **settings) -> None:
        self.settings = {
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "max_iter": max_iter,
            "polishing": True,
            "verbose": False,
            "adaptive_rho": True,
            **settings,
        }
        self.reset()

    def reset(self) -> None:
        self._solver = None
        self._pattern = None

    def solve(self, H, g, A, l, u, x0=None, y0=None) -> QPResult:
        import osqp

        P = sp.triu(sp.csc_matrix(H), format="csc")
        A = sp.csc_matrix(A)
        P.sort_indices()
        A.sort_indices()
        l = np.clip(l, -_BIG, _BIG)
        u = np.clip(u, -_BIG, _BIG)
        pattern = (P.shape, P.indptr.tobytes(), P.indices.tobytes(), A.shape, A.indptr.tobytes(), A.indices.tobytes())
        t0 = time.perf_counter()
        if self._solver is None or pattern != self._pattern:
            self._solver = osqp.OSQP()
            self._solver.setup(P=P, q=g, A=A, l=l, u=u, **self.settings)
            self._pattern = pattern
        else:
            self._solver.update(q=g, l=l, u=u, Px=P.data, Ax=A.data)
        if x0 is not None and y0 is not None:
            self._solver.warm_start(x=x0, y=y0)
        elif x0 is not None:
            self._solver.warm_start(x=x0)
        r = self._solver.solve(raise_error=False)  # failures are reported in the result, not raised
        dt = time.perf_counter() - t0
        status = str(r.info.status)
        ok = status in ("solved", "solved inaccurate")
        return QPResult(np.asarray(r.x), np.asarray(r.y), ok, status, int(r.info.iter), dt)


class ProxSuiteBackend(QPBackend):
    """ProxSuite's sparse ProxQP (augmented Lagrangian) with warm starts."""

    name = "proxsuite"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 10000) -> None:
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self.reset()

    def reset(self) -> None:
        self._qp = None
        self._key = None

    def solve(self, H, g, A, l, u, x0=None, y0=None) -> QPResult:
        import proxsuite

        A = sp.csr_matrix(A)
        l, u = np.asarray(l, float), np.asarray(u, float)
        eq = l == u
        # rows unbounded on both sides are no constraints at all: leave them out
        ineq = ~eq & (np.isfinite(l) | np.isfinite(u)) & ((l > -_BIG) | (u < _BIG))
        Aeq = sp.csc_matrix(A[eq])
        Cin = sp.csc_matrix(A[ineq])
        b = np.asarray(u)[eq]
        lo = np.clip(l[ineq], -1e20, 1e20)
        hi = np.clip(u[ineq], -1e20, 1e20)
        H = sp.csc_matrix(H)
        n = H.shape[0]
        key = (n, eq.tobytes(), ineq.tobytes())
        t0 = time.perf_counter()
        if self._qp is None or key != self._key:
            self._qp = proxsuite.proxqp.sparse.QP(n, int(eq.sum()), int(ineq.sum()))
            self._qp.settings.eps_abs = self.eps_abs
            self._qp.settings.eps_rel = 0.0
            self._qp.settings.max_iter = self.max_iter
            self._qp.settings.verbose = False
            self._qp.init(H, g, Aeq, b, Cin, lo, hi)
            self._key = key
        else:
            self._qp.update(H, g, Aeq, b, Cin, lo, hi)
        if x0 is not None:
            self._qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            ye = zi = None
            if y0 is not None:
                ye, zi = np.asarray(y0)[eq], np.asarray(y0)[ineq]
            self._qp.solve(np.asarray(x0, float), ye, zi)
        else:
            self._qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            self._qp.solve()
        dt = time.perf_counter() - t0
        res = self._qp.results
        y = np.zeros(A.shape[0])
        y[eq] = res.y
        y[ineq] = res.z
        status = str(res.info.status).split(".")[-1]
        ok = status == "PROXQP_SOLVED"
        return QPResult(np.asarray(res.x).copy(), y, ok, status, int(res.info.iter), dt)


QP_BACKENDS = {"osqp": OSQPBackend, "proxsuite": ProxSuiteBackend}


def make_qp(name: str | QPBackend, **options) -> QPBackend:
    """A QP backend by name (``"osqp"``, ``"proxsuite"``) or pass an instance through."""
    if isinstance(name, QPBackend):
        return name
    if name not in QP_BACKENDS:
        raise ValueError(f"unknown QP backend {name!r}; choose one of {sorted(QP_BACKENDS)}")
    return QP_BACKENDS[name](**options)


class DenseProxQP:
    """ProxSuite dense QP with warm starts: ``min 1/2 z'Hz + g'z, l <= C z <= u`` (condensed QPs).

    ``solve`` returns ``(z, y, ok, status, iterations)``; it warm-starts from ``z0`` (and ``y0``)
    when ``z0`` is given. ``backend="primal_dual"`` selects ProxSuite's PrimalDualLDLT, which
    runs no OpenMP threads (PrimalLDLT's stalled on a loaded machine: 12 ms instead of 0.3 ms).
    """

    name = "proxsuite"

    def __init__(
        self, n: int, m: int, eps_abs: float = 1e-7, max_iter: int = 300, backend: str | None = None
    ) -> None:
        import proxsuite

        dense = proxsuite.proxqp.dense
        if backend is None:
            self._qp = dense.QP(n, 0, m)
        elif backend == "primal_dual":
            self._qp = dense.QP(n, 0, m, False, dense.HessianType.Dense, dense.DenseBackend.PrimalDualLDLT)
        else:
            raise ValueError(f"unknown ProxSuite dense backend {backend!r}; use None or 'primal_dual'")
        self._qp.settings.eps_abs = eps_abs
        self._qp.settings.eps_rel = 0.0
        self._qp.settings.verbose = False
        self._qp.settings.max_iter = max_iter  # real time: a QP that needs more is a failure
        self._init = False
        self._warm = proxsuite.proxqp.InitialGuess.WARM_START
        self._none = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS

    def solve(self, H, g, C, l, u, z0=None, y0=None):
        if not self._init:
            self._qp.init(H, g, None, None, C, l, u)
            self._init = True
        else:
            self._qp.update(H, g, None, None, C, l, u)
        if z0 is not None:
            self._qp.settings.initial_guess = self._warm
            self._qp.solve(z0, None, y0)
        else:
            self._qp.settings.initial_guess = self._none
            self._qp.solve()
        r = self._qp.results
        status = str(r.info.status).split(".")[-1]
        return np.array(r.x), np.array(r.z), status == "PROXQP_SOLVED", status, int(r.info.iter)

    def reset(self) -> None:
        """Set up afresh at the next solve (after a failure)."""
        self._init = False
