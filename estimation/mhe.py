"""Moving horizon estimation of states and model parameters (multiple shooting in CasADi).

Over the last ``N`` samples, with the applied controls fixed, the estimator solves

``min  ||x_0 - xbar||^2_{Px} + ||p - pbar||^2_{Pp} + sum_i ||y_i - h(x_i)||^2_{R^-1}
       + sum_i ||x_{i+1} - F(x_i, u_i, p)||^2_{Q^-1}``

subject to bounds on the estimated parameters (friction ``mu >= 0``). The first two terms are
the arrival cost, a Gaussian prior on ``z_0 = [x_0; p]`` with a full covariance. Once the
window slides, the prior is moved forward with an extended-Kalman step (Rao, Rawlings & Lee
2003): mean = this window's estimate of its second node and of ``p``; covariance = the EKF
prediction from node 0 (process noise plus a parameter random walk ``param_walk_std``) and its
correction with the measurement of node 1. Without that, information about ``p`` gathered
during excitation is forgotten and the estimate drifts while the system rests. Process noise
may be zero for exact dynamics (then the defects are hard constraints). Measurements are the
full state or the positions only.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from models.system import System

__all__ = ["MovingHorizonEstimator", "MHEResult"]


@dataclass
class MHEResult:
    """One estimator update."""

    x_hat: np.ndarray
    p_hat: np.ndarray
    success: bool
    status: str
    iterations: int
    time_ms: float
    window: int
    info: dict = field(default_factory=dict)


def _diag(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, arr.item())
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be {n} non-negative finite numbers (a diagonal), got {value!r}")
    return arr


class MovingHorizonEstimator:
    """MHE of the state and chosen parameters of a :class:`models.System`.

    Parameters
    ----------
    system : System
        The model (its ``rk4`` interval map is the prediction model).
    dt : float
        Sampling time of the measurements and controls.
    horizon : int
        Window length ``N`` in samples (``N + 1`` measurements).
    estimate : sequence of str
        Names of the parameters to estimate (e.g. ``("mu",)``); the others stay at ``p_fixed``.
    measure : {"state", "positions"}
        What ``y`` contains: the full state or ``q`` only.
    meas_std : float or array_like
        Standard deviation of the measurement noise (per measured entry).
    process_std : float or array_like
        Standard deviation of the process noise per state; 0 makes the dynamics exact.
    prior_state_std, prior_param_std : float or array_like
        Standard deviations of the arrival cost on the first state and the parameters.
    p_bounds : dict name -> (lo, hi), optional
        Bounds of the estimated parameters (default ``(0, inf)``: frictions and masses are >= 0).
    p_init : array_like, optional
        Initial parameter guess (default: ``system.p0``).
    substeps : int
        RK4 substeps per sample of the prediction model.
    param_walk_std : float or array_like
        Random-walk standard deviation of the parameters per sample in the arrival-cost update
        (how fast old information about ``p`` is forgotten).
    codegen : bool or "auto"
        Compile the full-window NLP to C (cached on disk, see :mod:`ocp.codegen`); the shorter
        windows of the first samples use CasADi's virtual machine.
    mode : {"ideal", "rti"}
        ``"ideal"`` solves every window to convergence. ``"rti"`` is, for now, a cheap stand-in:
        three warm-started IPOPT iterations per sample (not yet the one-Gauss-Newton-step scheme).
    """

    def __init__(
        self,
        system: System,
        dt: float,
        horizon: int = 20,
        estimate=("mu",),
        measure: str = "state",
        meas_std=1e-3,
        process_std=0.0,
        prior_state_std=0.1,
        prior_param_std=0.1,
        p_bounds: dict | None = None,
        p_init=None,
        substeps: int = 2,
        mode: str = "ideal",
        max_iter: int = 100,
        param_walk_std=1e-3,
        codegen: bool | str = "auto",
    ) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 sample, got {horizon!r}")
        if measure not in ("state", "positions"):
            raise ValueError(f"measure must be 'state' or 'positions', got {measure!r}")
        if mode not in ("ideal", "rti"):
            raise ValueError(f"mode must be 'ideal' or 'rti', got {mode!r}")
        unknown = [n for n in estimate if n not in system.param_names]
        if unknown:
            raise ValueError(
                f"{system.name} has no parameter(s) {unknown} to estimate; "
                f"its parameters are {list(system.param_names)}"
            )
        if len(estimate) == 0:
            raise ValueError("estimate at least one parameter (or use a state observer)")
        self.system = system
        self.dt = float(dt)
        self.N = int(horizon)
        self.estimate = tuple(estimate)
        self.idx = [system.param_names.index(n) for n in estimate]
        self.measure = measure
        nx, nq = system.nx, system.nq
        self.ny = nx if measure == "state" else nq
        self.meas_std = _diag(meas_std, self.ny, "meas_std")
        if np.any(self.meas_std <= 0):
            raise ValueError("meas_std must be positive")
        self.process_std = _diag(process_std, nx, "process_std")
        self.prior_state_std = _diag(prior_state_std, nx, "prior_state_std")
        self.prior_param_std = _diag(prior_param_std, len(self.idx), "prior_param_std")
        bounds = p_bounds or {}
        self.p_lo = np.array([bounds.get(n, (0.0, np.inf))[0] for n in estimate], float)
        self.p_hi = np.array([bounds.get(n, (0.0, np.inf))[1] for n in estimate], float)
        self.p_full = system.p0.copy() if p_init is None else system.check_params(p_init).copy()
        self.mode = mode
        self.max_iter = int(max_iter) if mode == "ideal" else 3
        self.param_walk_std = _diag(param_walk_std, len(self.idx), "param_walk_std")
        from ocp.codegen import codegen_enabled

        self.codegen = codegen_enabled(codegen)
        self._F = system.rk4(self.dt, substeps)
        # augmented map z = [x; p_est] -> (z+, dz+/dz) for the arrival-cost update
        npe = len(self.idx)
        z, u = ca.SX.sym("z", nx + npe), ca.SX.sym("u", system.nu)
        pf = ca.SX.sym("pf", system.np)
        ent = [pf[i] for i in range(system.np)]
        for j, i in enumerate(self.idx):
            ent[i] = z[nx + j]
        fz = ca.vertcat(self._F(z[:nx], u, ca.vertcat(*ent)), z[nx:])
        self._fz = ca.Function("mhe_fz", [z, u, pf], [ca.jacobian(fz, z)])
        self._H = np.eye(nx + npe)[: self.ny]
        self._Qz = np.diag(np.concatenate([np.maximum(self.process_std, 1e-6), self.param_walk_std]) ** 2)
        self._R = np.diag(self.meas_std**2)
        self._solvers: dict[int, ca.Function] = {}
        self.reset()

    # ------------------------------------------------------------------ data
    def reset(self, x0=None, p0=None) -> None:
        """Forget the data; set the arrival-cost prior (``x0``: first measured state by default)."""
        self.ys: deque = deque(maxlen=self.N + 1)
        self.us: deque = deque(maxlen=self.N)
        if p0 is not None:
            self.p_full = self.system.check_params(p0).copy()
        self.p_hat = self.p_full[self.idx].copy()
        self.p_prior = self.p_hat.copy()
        self.x_prior = None if x0 is None else self.system.check_state(x0).copy()
        self.x_hat = self.x_prior
        self.P_arrival = np.diag(np.concatenate([self.prior_state_std, np.maximum(self.prior_param_std, 1e-12)]) ** 2)
        self._w = None
        self.failures = 0

    def _check_y(self, y) -> np.ndarray:
        arr = np.asarray(y, float).reshape(-1)
        if arr.shape != (self.ny,):
            raise ValueError(f"measurement y must have {self.ny} entries ({self.measure}), got shape {np.shape(y)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"measurement y contains NaN or inf: {arr}")
        return arr

    # ------------------------------------------------------------------ solver per window length
    def _solver(self, n: int) -> ca.Function:
        if n in self._solvers:
            return self._solvers[n]
        sys_, nx = self.system, self.system.nx
        npe, npf = len(self.idx), self.system.np
        X = ca.MX.sym("X", nx, n + 1)
        pe = ca.MX.sym("pe", npe)
        Y = ca.MX.sym("Y", self.ny, n + 1)
        U = ca.MX.sym("U", sys_.nu, max(n, 1))
        xbar, pbar = ca.MX.sym("xbar", nx), ca.MX.sym("pbar", npe)
        Lz = ca.MX.sym("Lz", nx + npe, nx + npe)  # arrival cost ||Lz (z0 - zbar)||^2, Lz'Lz = P^-1
        pfix = ca.MX.sym("pfix", npf)
        entries = [pfix[i] for i in range(npf)]
        for j, i in enumerate(self.idx):
            entries[i] = pe[j]
        p = ca.vertcat(*entries)
        h = X if self.measure == "state" else X[: sys_.nq, :]
        r_y = (Y - h) / ca.DM(self.meas_std)
        J = ca.sumsqr(r_y)
        J += ca.sumsqr(ca.mtimes(Lz, ca.vertcat(X[:, 0], pe) - ca.vertcat(xbar, pbar)))
        g = []
        if n > 0:
            Xn = self._F.map(n)(X[:, :-1], U[:, :n], ca.repmat(p, 1, n))
            defect = Xn - X[:, 1:]
            soft = self.process_std > 0
            if np.any(soft):
                J += ca.sumsqr(defect[np.nonzero(soft)[0].tolist(), :] / ca.DM(self.process_std[soft]))
            hard = np.nonzero(~soft)[0].tolist()
            if hard:
                g.append(ca.vec(defect[hard, :]))
        w = ca.vertcat(ca.vec(X), pe)
        prm = ca.vertcat(ca.vec(Y), ca.vec(U), xbar, pbar, ca.vec(Lz), pfix)
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g) if g else ca.MX(0, 1), "p": prm}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": self.max_iter,
            "error_on_fail": False,
        }
        if self.mode == "rti":
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4})
        if n == self.N and self.codegen:
            from ocp.codegen import compile_nlpsol

            self._solvers[n] = compile_nlpsol(f"mhe_{n}", "ipopt", nlp, opts, tag="mhe")
        else:
            self._solvers[n] = ca.nlpsol(f"mhe_{n}", "ipopt", nlp, opts)
        return self._solvers[n]

    # ------------------------------------------------------------------ update
    def update(self, y, u_prev=None) -> MHEResult:
        """Add the measurement ``y`` (taken after ``u_prev`` was applied) and re-estimate.

        The first call needs no control; every later call needs the control applied since the
        previous measurement.
        """
        y = self._check_y(y)
        if self.ys:
            if u_prev is None:
                raise ValueError("update() needs u_prev, the control applied since the previous measurement")
            self.us.append(self.system.check_control(u_prev))
        self.ys.append(y)
        n = len(self.ys) - 1
        if self.x_prior is None:
            x0 = np.zeros(self.system.nx)
            x0[: self.ny] = y
            self.x_prior = x0
        solver = self._solver(n)
        nx = self.system.nx
        Y = np.array(self.ys).T
        U = np.array(self.us).T if n > 0 else np.zeros((self.system.nu, 1))
        Pinv = np.linalg.inv(self.P_arrival)
        Lz = np.linalg.cholesky(0.5 * (Pinv + Pinv.T)).T  # upper: Lz' Lz = P^-1
        prm = np.concatenate([Y.T.ravel(), U.T.ravel(), self.x_prior, self.p_prior, Lz.ravel(order="F"), self.p_full])
        # initial guess: the previous window's estimate shifted, else the prior propagated
        if self._w is not None and self._w_n == n:
            Xg = self._w[: nx * (n + 1)].reshape(n + 1, nx)
            Xg = np.vstack([Xg[1:], Xg[-1:]]) if len(self.ys) == self.N + 1 else Xg
        else:
            Xg = np.tile(self.x_prior, (n + 1, 1))
            Xg[:, : self.ny] = Y.T
        w0 = np.concatenate([Xg.ravel(), self.p_hat])
        lbw = np.concatenate([np.full(nx * (n + 1), -np.inf), self.p_lo])
        ubw = np.concatenate([np.full(nx * (n + 1), np.inf), self.p_hi])
        ng = solver.size_in("lbg")[0]
        t0 = time.perf_counter()
        r = solver(x0=w0, p=prm, lbx=lbw, ubx=ubw, lbg=np.zeros(ng), ubg=np.zeros(ng))
        dt_ms = 1e3 * (time.perf_counter() - t0)
        st = solver.stats()
        w = np.array(r["x"]).ravel()
        ok = bool(st.get("success", False)) or (self.mode == "rti" and np.all(np.isfinite(w)))
        if ok and np.all(np.isfinite(w)):
            X = w[: nx * (n + 1)].reshape(n + 1, nx)
            self.x_hat, self.p_hat = X[-1].copy(), w[nx * (n + 1) :].copy()
            self._w, self._w_n = w, n
            if len(self.ys) == self.N + 1:
                # arrival cost moves forward by one EKF step from node 0 to node 1
                pf = self.p_full.copy()
                pf[self.idx] = self.p_hat
                A = np.array(self._fz(np.concatenate([X[0], self.p_hat]), self.us[0], pf))
                Pm = A @ self.P_arrival @ A.T + self._Qz
                S = self._H @ Pm @ self._H.T + self._R
                K = np.linalg.solve(S, self._H @ Pm).T
                P = (np.eye(len(Pm)) - K @ self._H) @ Pm
                self.P_arrival = 0.5 * (P + P.T) + 1e-15 * np.eye(len(P))
                self.x_prior, self.p_prior = X[1].copy(), self.p_hat.copy()
        else:
            self.failures += 1  # keep the previous estimate, counted
        self.p_full[self.idx] = self.p_hat
        return MHEResult(
            x_hat=None if self.x_hat is None else self.x_hat.copy(),
            p_hat=self.p_hat.copy(),
            success=ok,
            status=str(st.get("return_status", "unknown")),
            iterations=int(st.get("iter_count", -1)),
            time_ms=dt_ms,
            window=n,
        )

    @property
    def p(self) -> np.ndarray:
        """The full parameter vector with the current estimates in place."""
        return self.p_full.copy()
