"""Moving horizon estimation of states and model parameters (multiple shooting in CasADi).

Over the last ``N`` samples, with the applied controls fixed, the estimator solves the
least-squares problem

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

Two modes solve that problem:

* ``"ideal"``: IPOPT to convergence every sample;
* ``"rti"``: the real-time iteration of Kuehl, Diehl et al. (2011), *A real-time algorithm for
  moving horizon state and parameter estimation*: per sample **one** Gauss-Newton step on the
  same problem, linearised at the previous window's solution shifted by one sample. The step
  solves the QP ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0,  lb <= w + d <= ub`` (residuals
  ``r``, hard defects ``g``). One CasADi SX function of the full window, compiled to C when
  ``codegen`` is on and evaluated on preallocated buffers, returns that QP *condensed*: the
  hard defects eliminated exactly by forward substitution (as in :mod:`ocrl.ocp.rti`), which
  leaves the first state, the parameters and the soft-defect states. ProxSuite's dense ProxQP
  solves the condensed QP with the parameter bounds, warm-started.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ocrl.estimation.defaults import check_estimate, default_substeps
from ocrl.models.system import System
from ocrl.ocp.qp import DenseProxQP, QPResult

__all__ = ["MovingHorizonEstimator", "MHEResult", "MHETrajectory"]

_BIG = 1e20  # ProxSuite's infinity
#: Interval maps longer than this (in CasADi instructions) are differentiated one RK4 substep at a
#: time (see :meth:`MovingHorizonEstimator._step_sensitivities`).
CHAIN_INSTRUCTIONS = 10_000


@dataclass
class MHEResult:
    """One estimator update.

    ``iterations`` counts IPOPT iterations (``mode="ideal"``) or the QP iterations of the one
    Gauss-Newton step (``mode="rti"``); ``info`` of an RTI update holds ``qp_status``,
    ``qp_iterations`` and the times ``linearise_ms`` and ``qp_ms``.
    """

    x_hat: np.ndarray
    p_hat: np.ndarray
    success: bool
    status: str
    iterations: int
    time_ms: float
    window: int
    info: dict = field(default_factory=dict)


@dataclass
class MHETrajectory:
    """Estimates over a recorded sequence: row ``k`` is the estimate after measurement ``k``."""

    x_hat: np.ndarray  # (K+1, nx), NaN where no state estimate exists yet
    p_hat: np.ndarray  # (K+1, number of estimated parameters)
    success: np.ndarray  # (K+1,) bool
    time_ms: np.ndarray  # (K+1,)
    window: np.ndarray  # (K+1,) intervals in the window
    failures: int
    results: list[MHEResult]


def _diag(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, arr.item())
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be {n} non-negative finite numbers (a diagonal), got {value!r}")
    return arr


class _Buffered:
    """A CasADi Function evaluated in place on preallocated NumPy buffers (no conversions).

    CasADi's ordinary call converts every argument and result (measured: 50-90 ns per entry
    each way), which costs more than evaluating the compiled code itself.
    """

    def __init__(self, fn: ca.Function) -> None:
        self._fn = fn
        self._buf, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.out = np.zeros(fn.nnz_out(0))
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self.out))

    def __call__(self, *args: np.ndarray) -> np.ndarray:
        """Evaluate on flat (column-major) inputs; returns a copy of the first output's nonzeros."""
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = src
        self._eval()
        if self._buf.ret() != 0:
            raise RuntimeError(f"evaluation of {self._fn.name()} failed (return code {self._buf.ret()})")
        return self.out.copy()


class _DenseQP(DenseProxQP):
    """:class:`ocrl.ocp.qp.DenseProxQP` (PrimalDualLDLT) whose ``solve`` returns a timed ``QPResult``
    (``y``: the multipliers of the ``C`` rows); warm-started when ``x0`` is given."""

    name = "proxsuite-dense"

    def __init__(self, n: int, n_in: int, eps_abs: float = 1e-9, max_iter: int = 200) -> None:
        super().__init__(n, n_in, eps_abs=eps_abs, max_iter=max_iter, backend="primal_dual")

    def solve(self, H, f, C, l, u, x0=None, z0=None) -> QPResult:
        t0 = time.perf_counter()
        x, z, ok, status, it = super().solve(H, f, C, l, u, x0, z0)
        return QPResult(x, z, ok, status, it, time.perf_counter() - t0)


class MovingHorizonEstimator:
    """MHE of the state and chosen parameters of a :class:`ocrl.models.System`.

    Parameters
    ----------
    system : System
        The model (its ``rk4`` interval map is the prediction model).
    dt : float
        Sampling time of the measurements and controls.
    horizon : int
        Window length ``N`` in samples (``N + 1`` measurements).
    estimate : sequence of str
        Names of the parameters to estimate (e.g. ``("mu",)``; required); the others stay at
        ``p_init``.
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
    substeps : int, optional
        RK4 substeps per sample of the prediction model (default: the system's resolution,
        ``ceil(dt / system.substep)``). A prediction coarser than the controller's or the
        plant's model biases the parameters it estimates; :class:`AdaptiveController` warns when
        it differs from its controller's.
    mode : {"ideal", "rti"}
        ``"ideal"`` solves every window to convergence with IPOPT. ``"rti"`` takes one
        Gauss-Newton step per sample (see Notes).
    max_iter : int
        IPOPT iteration cap of ``mode="ideal"``.
    param_walk_std : float or array_like
        Random-walk standard deviation of the parameters per sample in the arrival-cost update
        (how fast old information about ``p`` is forgotten).
    codegen : bool or "auto"
        Compile the full-window NLP (``"ideal"``; the shorter windows of the first samples use
        CasADi's virtual machine) or the Gauss-Newton linearisation (``"rti"``) to C, cached on
        disk (see :mod:`ocrl.models.codegen`).
    qp_max_iter : int
        ProxSuite iteration cap of one RTI step; a QP that needs more is a failure.

    Notes
    -----
    ``mode="rti"`` (Kuehl, Diehl et al. 2011): the decision variables ``w = [x_0..x_N; p]``
    are linearised at the previous sample's solution shifted by one node, whose new last node
    is the model simulated from the previous last estimate with the applied control. The same
    residuals as the ideal mode (measurements weighted by ``1/meas_std``, the arrival cost
    ``Lz (z_0 - zbar)`` with ``Lz' Lz = P^-1``, the defects weighted by ``1/process_std``
    where it is positive) and the hard defects (where it is zero) define one QP for the full
    step ``d``: ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0,  lb <= w + d <= ub``. It is solved
    condensed (see :meth:`_build_gn`): ``d = t + T v`` satisfies the linearised hard defects
    for every ``v = [dx_0; dp; soft parts of dx_1..N]``, and ProxSuite's dense QP in ``v``
    (5 variables for the cart-pendulum with exact dynamics) has the bounds on ``dp``. It is
    warm-started with a zero step and the previous bound multipliers. The step is taken in
    full, as in the real-time iteration; ``iterations`` reports the QP's iterations.

    While the window grows (fewer than ``N + 1`` measurements) the same full-window function
    is used with the nodes after the last measurement *padded*: their measurement weights are
    zero and they only follow the (linearised) model, so they cost nothing and the step of the
    measured part is exactly the Gauss-Newton step of the shorter window. So every sample,
    from the first on, costs one function evaluation and one QP of fixed size.

    A failed QP (or a non-finite linearisation or step) keeps the previous estimate, counts in
    ``failures`` and returns ``success=False`` with the status; the shifted linearisation
    point is kept as the next guess and, once the window is full, the arrival cost is moved
    forward at it so that the prior stays one sample behind the window.
    """

    def __init__(
        self,
        system: System,
        dt: float,
        horizon: int = 20,
        estimate=None,
        measure: str = "state",
        meas_std=1e-3,
        process_std=0.0,
        prior_state_std=0.1,
        prior_param_std=0.1,
        p_bounds: dict | None = None,
        p_init=None,
        substeps: int | None = None,
        mode: str = "ideal",
        max_iter: int = 100,
        param_walk_std=1e-3,
        codegen: bool | str = "auto",
        qp_max_iter: int = 200,
    ) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 sample, got {horizon!r}")
        if measure not in ("state", "positions"):
            raise ValueError(f"measure must be 'state' or 'positions', got {measure!r}")
        if mode not in ("ideal", "rti"):
            raise ValueError(f"mode must be 'ideal' or 'rti', got {mode!r}")
        estimate = check_estimate(system, estimate)
        substeps = default_substeps(system, dt, substeps)
        self.substeps = substeps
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
        self._p_init = self.p_full.copy()
        self.mode = mode
        self.max_iter = int(max_iter)
        self.qp_max_iter = int(qp_max_iter)
        self.param_walk_std = _diag(param_walk_std, len(self.idx), "param_walk_std")
        from ocrl.models.codegen import codegen_enabled

        self.codegen = codegen_enabled(codegen)
        self._F = system.rk4(self.dt, substeps)
        self._step = self._step_sensitivities()
        npe = len(self.idx)
        self._H = np.eye(nx + npe)[: self.ny]
        self._Qz = np.diag(np.concatenate([np.maximum(self.process_std, 1e-6), self.param_walk_std]) ** 2)
        self._R = np.diag(self.meas_std**2)
        # the arrival cost's EKF update and its weight Lz (Lz' Lz = P^-1) as one function: the
        # update in SX on the augmented map's Jacobian dz+/dz (z = [x; p_est]), which the
        # interval's sensitivities give
        nz = nx + npe
        Ps, A = ca.SX.sym("P", nz, nz), ca.SX.sym("A", nz, nz)
        Pm = A @ Ps @ A.T + self._Qz
        S = self._H @ Pm @ self._H.T + self._R
        K = ca.solve(S, self._H @ Pm).T
        # Joseph's form: symmetric and positive by construction, and it does not lose the small
        # updated covariance to the cancellation of (I - K H) Pm (measured: 5 % on the acrobot)
        IKH = ca.DM.eye(nz) - K @ self._H
        Pn = IKH @ Pm @ IKH.T + K @ self._R @ K.T
        Pn = 0.5 * (Pn + Pn.T) + 1e-15 * ca.DM.eye(nz)
        Pinv = ca.inv(Pn)
        Lz = ca.chol(0.5 * (Pinv + Pinv.T))  # upper triangular
        out = ca.vertcat(ca.vec(ca.densify(Pn)), ca.vec(ca.densify(Lz)))
        update = ca.Function("mhe_ekf_update", [A, Ps], [out])
        z, u = ca.MX.sym("z", nz), ca.MX.sym("u", system.nu)
        pf, Pm_ = ca.MX.sym("pf", system.np), ca.MX.sym("P", nz, nz)
        _, Ax, Ap = self._step(z[:nx], u, z[nx:], pf)
        Az = ca.vertcat(ca.horzcat(Ax, Ap), ca.horzcat(ca.DM.zeros(npe, nx), ca.DM.eye(npe)))
        self._arrival_fn = ca.Function("mhe_arrival", [z, u, pf, Pm_], [update(Az, Pm_)])
        self._arrival = _Buffered(self._arrival_fn)
        self._Lz_of: np.ndarray | None = None  # the P_arrival whose weight _Lz is
        self._solvers: dict[int, ca.Function] = {}
        if mode == "rti":
            self._build_gn()
        self.reset()

    def _step_sensitivities(self) -> ca.Function:
        """``(x, u, p_est, p_fixed) -> (x+, dx+/dx, dx+/dp_est)`` of one sample.

        A small interval map is one SX function with its Jacobians. A large one (more than
        :data:`CHAIN_INSTRUCTIONS` instructions, a 6-DoF arm's RK4 with several substeps) is one
        RK4 substep and its Jacobians in SX, chained in MX (``A = A_s ... A_1``, ``B = A_s (...
        B_1) + B_s``): the generated code holds the substep once (a UR5's arrival-cost update was
        94 MB of C with the whole RK4 step in SX).
        """
        sys_, nx, npe = self.system, self.system.nx, len(self.idx)
        xs, us, pes, pfs = (ca.SX.sym("x", nx), ca.SX.sym("u", sys_.nu), ca.SX.sym("pe", npe),
                            ca.SX.sym("pfix", sys_.np))
        p = self._with_estimates(pfs, pes)
        if self.substeps == 1 or self._F.n_instructions() <= CHAIN_INSTRUCTIONS:
            fs = self._F(xs, us, p)
            return ca.Function("mhe_step", [xs, us, pes, pfs],
                               [fs, ca.densify(ca.jacobian(fs, xs)), ca.densify(ca.jacobian(fs, pes))])
        from ocrl.models.system import chain_substeps, rk4_steps

        x1 = rk4_steps(sys_.ode, xs, us, p, self.dt / self.substeps, 1)
        sub = ca.Function("mhe_substep", [xs, us, pes, pfs],
                          [x1, ca.densify(ca.jacobian(x1, xs)), ca.densify(ca.jacobian(x1, pes))],
                          ["x", "u", "pe", "pfix"], ["x1", "A", "B"])
        return chain_substeps(sub, self.substeps, "mhe_step")

    def _with_estimates(self, pfix, pe):
        """The full parameter vector (symbolic): ``pfix`` with the estimated entries ``pe`` in place."""
        entries = [pfix[i] for i in range(self.system.np)]
        for j, i in enumerate(self.idx):
            entries[i] = pe[j]
        return ca.vertcat(*entries)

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
        # RTI: linearisation point (nodes, parameters), its window and the QP multipliers
        self._X: np.ndarray | None = None
        self._pe = self.p_hat.copy()
        self._X_n = -1
        self._z_qp: np.ndarray | None = None
        if self.mode == "rti":
            self._qp.reset()

    def _check_y(self, y) -> np.ndarray:
        arr = np.asarray(y, float).reshape(-1)
        if arr.shape != (self.ny,):
            raise ValueError(f"measurement y must have {self.ny} entries ({self.measure}), got shape {np.shape(y)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"measurement y contains NaN or inf: {arr}")
        return arr

    def _arrival_weight(self) -> np.ndarray:
        """Upper-triangular ``Lz`` with ``Lz' Lz = P_arrival^-1`` (kept with the update that made it)."""
        if self._Lz_of is not self.P_arrival:
            Pinv = np.linalg.inv(self.P_arrival)
            self._Lz = np.linalg.cholesky(0.5 * (Pinv + Pinv.T)).T
            self._Lz_of = self.P_arrival
        return self._Lz

    def _move_arrival_cost(self, x0: np.ndarray, x1: np.ndarray) -> None:
        """Slide the prior to node 1: EKF prediction from node 0 and correction with ``y_1`` (one
        compiled call: the covariance and the new weight ``Lz``)."""
        pf = self.p_full.copy()
        pf[self.idx] = self.p_hat
        nz = len(self.P_arrival)
        out = self._arrival(np.concatenate([x0, self.p_hat]), self.us[0], pf, self.P_arrival.ravel())
        self.P_arrival = out[: nz * nz].reshape(nz, nz)  # symmetric: column-major is row-major
        self._Lz = out[nz * nz :].reshape(nz, nz).T  # column-major
        self._Lz_of = self.P_arrival
        self.x_prior, self.p_prior = x1.copy(), self.p_hat.copy()

    # ------------------------------------------------------------------ ideal: IPOPT per window length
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
        p = self._with_estimates(pfix, pe)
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
        if n == self.N and self.codegen:
            from ocrl.models.codegen import compile_nlpsol

            self._solvers[n] = compile_nlpsol(f"mhe_{n}", "ipopt", nlp, opts, tag="mhe")
        else:
            self._solvers[n] = ca.nlpsol(f"mhe_{n}", "ipopt", nlp, opts)
        return self._solvers[n]

    def _update_ideal(self, n: int) -> MHEResult:
        solver = self._solver(n)
        nx = self.system.nx
        Y = np.array(self.ys).T
        U = np.array(self.us).T if n > 0 else np.zeros((self.system.nu, 1))
        Lz = self._arrival_weight()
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
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w)))
        if ok:
            X = w[: nx * (n + 1)].reshape(n + 1, nx)
            self.x_hat, self.p_hat = X[-1].copy(), w[nx * (n + 1) :].copy()
            self._w, self._w_n = w, n
            if len(self.ys) == self.N + 1:
                self._move_arrival_cost(X[0], X[1])
        else:
            self.failures += 1  # keep the previous estimate, counted
        return MHEResult(
            x_hat=None if self.x_hat is None else self.x_hat.copy(),
            p_hat=self.p_hat.copy(),
            success=ok,
            status=str(st.get("return_status", "unknown")),
            iterations=int(st.get("iter_count", -1)),
            time_ms=dt_ms,
            window=n,
        )

    # ------------------------------------------------------------------ rti: one Gauss-Newton step
    def _build_gn(self) -> None:
        """The Gauss-Newton QP of the full window, condensed, as one SX function.

        Residuals ``r(w)`` (measurements, arrival cost, soft defects) and hard defects ``g(w)``
        of ``w = [vec(X); p_est]``, with their Jacobians ``J`` and ``G``, define the QP
        ``min 1/2 ||r + J d||^2  s.t.  g + G d = 0``. Forward substitution of the linearised
        hard defects, ``dx_{k+1}[hard] = g_k + dg_k/dx_k dx_k + dg_k/dp dp``, gives every ``d``
        that satisfies them as ``d = t + T v`` with ``v = [dx_0; dp; dx_1..N[soft]]``; the
        function returns the condensed ``Hc = (JT)'(JT)``, ``fc = (JT)'(r + Jt)`` and ``T``,
        ``t``. The inputs ``prm = [vec(Y); vec(U); vec(Wy); ws; zbar; vec(Lz); p_full]`` hold
        the measurement weights ``Wy`` (``1/meas_std``, zero on padded nodes) and soft-defect
        weights ``ws`` (``1/process_std``), so one compiled library serves all noise levels.
        """
        sys_, N, ny = self.system, self.N, self.ny
        nx, nu, npe = sys_.nx, sys_.nu, len(self.idx)
        nz = nx + npe
        soft = np.nonzero(self.process_std > 0)[0].tolist()
        # one interval, its map and its sensitivities as a small SX function; the window in MX
        # calls it (a whole-window SX graph inlines the model N times: for a double pendulum
        # 9 MB of C and minutes of compilation)
        step = self._step
        X, pe = ca.MX.sym("X", nx, N + 1), ca.MX.sym("pe", npe)
        Y, U, Wy = ca.MX.sym("Y", ny, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("Wy", ny, N + 1)
        ws = ca.MX.sym("ws", len(soft))
        zbar, Lz, pfix = ca.MX.sym("zbar", nz), ca.MX.sym("Lz", nz, nz), ca.MX.sym("pfix", sys_.np)
        Fk, Ak, Bk = step.map(N)(X[:, :N], U, ca.repmat(pe, 1, N), ca.repmat(pfix, 1, N))
        defect = Fk - X[:, 1:]
        h = X if self.measure == "state" else X[: sys_.nq, :]
        r = [ca.vec(Wy * (Y - h)), ca.mtimes(Lz, ca.vertcat(X[:, 0], pe) - zbar)]
        if soft:
            r.append(ca.vec(ca.mtimes(ca.diag(ws), defect[soft, :])))
        r = ca.vertcat(*r)
        w = ca.vertcat(ca.vec(X), pe)
        J = ca.jacobian(r, w)
        # condensing: the step of every node from v by the linearised hard defects
        nv = nz + N * len(soft)
        v = ca.MX.sym("v", nv)
        dp, dX = v[nx:nz], [v[:nx]]
        for k in range(N):
            A_k, B_k = Ak[:, k * nx : (k + 1) * nx], Bk[:, k * npe : (k + 1) * npe]
            pred = defect[:, k] + ca.mtimes(A_k, dX[-1]) + ca.mtimes(B_k, dp)
            comps = ca.vertsplit(pred)
            for j, i in enumerate(soft):
                comps[i] = v[nz + k * len(soft) + j]
            dX.append(ca.vertcat(*comps))
        d = ca.vertcat(*dX, dp)
        T = ca.densify(ca.jacobian(d, v))
        t = ca.densify(ca.substitute(d, v, ca.DM.zeros(nv)))
        JT = ca.mtimes(J, T)
        Hc, fc = ca.densify(ca.mtimes(JT.T, JT)), ca.densify(ca.mtimes(JT.T, r + ca.mtimes(J, t)))
        parts = [ca.vec(Y), ca.vec(U), ca.vec(Wy), ws, zbar, ca.vec(Lz), pfix]
        fn = ca.Function("mhe_gn", [w, ca.vertcat(*parts)], [ca.vertcat(ca.vec(Hc), fc, ca.vec(T), t)])
        if self.substeps > 1 and self._F.n_instructions() > CHAIN_INSTRUCTIONS:
            x, u, pf = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("pf", sys_.np)
            one = sys_.rk4(self.dt / self.substeps, 1)  # one substep, called substeps times
            xk = x
            for _ in range(self.substeps):
                xk = one(xk, u, pf)
            sim = ca.Function("mhe_sim", [x, u, pf], [xk])
        else:
            x, u, pf = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("pf", sys_.np)
            sim = ca.Function("mhe_sim", [x, u, pf], [self._F(x, u, pf)])
        if self.codegen:
            from ocrl.models.codegen import compile_functions

            fn, sim, arrival = compile_functions([fn, sim, self._arrival_fn], tag="mhe_gn")
            self._arrival = _Buffered(arrival)
        self._gn, self._sim = _Buffered(fn), _Buffered(sim)
        # the parameter vector, filled in place through views of its parts
        self._prm = np.zeros(sum(a.numel() for a in parts))
        cuts = np.cumsum([a.numel() for a in parts])[:-1]
        pY, pU, pW, pws, self._prm_zbar, pL, self._prm_pfix = np.split(self._prm, cuts)
        self._prm_Y, self._prm_U, self._prm_W = pY.reshape(N + 1, ny), pU.reshape(N, nu), pW.reshape(N + 1, ny)
        self._prm_LzT = pL.reshape(nz, nz)  # vec(Lz) is column-major: the rows of this view are Lz's columns
        pws[:] = 1.0 / self.process_std[soft]
        nw = nx * (N + 1) + npe
        self._gn_sizes = np.cumsum([nv * nv, nv, nw * nv])
        self._nv, self._nw = nv, nw
        self._C = np.zeros((npe, nv))
        self._C[:, nx:nz] = np.eye(npe)
        self._qp_scale = float(np.min(self.meas_std)) ** 2  # measurement residuals of order 1
        self._qp = _DenseQP(nv, npe, max_iter=self.qp_max_iter)

    def _predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        pf = self.p_full.copy()
        pf[self.idx] = self._pe
        return self._sim(x, u, pf)

    def _shift(self, n: int, u_prev: np.ndarray | None) -> None:
        """Linearisation point of window ``n``: the previous solution shifted (or grown) by one node.

        The new last node is the model simulated from the previous last node with the applied
        control; the padded nodes after it (growing window) are copies of it.
        """
        if self._X is None:  # first sample (or lost): the measurements, the prior elsewhere
            X = np.tile(self.x_prior, (self.N + 1, 1))
            X[: n + 1, : self.ny] = self.ys
            X[n + 1 :] = X[n]
        elif self._X_n == self.N:  # sliding window
            X = np.vstack([self._X[1:], self._predict(self._X[-1], u_prev)])
        else:  # growing window
            X = self._X.copy()
            X[n] = self._predict(X[n - 1], u_prev)
            X[n + 1 :] = X[n]
        self._X, self._X_n = X, n

    def _gn_parameters(self, n: int) -> np.ndarray:
        """The function's parameters for window ``n`` (zero data and weights on padded nodes)."""
        self._prm_Y[: n + 1] = self.ys
        self._prm_Y[n + 1 :] = 0.0
        if n > 0:
            self._prm_U[:n] = self.us
        self._prm_U[n:] = 0.0
        self._prm_W[: n + 1] = 1.0 / self.meas_std
        self._prm_W[n + 1 :] = 0.0
        self._prm_LzT[:] = self._arrival_weight().T
        self._prm_zbar[: self.system.nx] = self.x_prior
        self._prm_zbar[self.system.nx :] = self.p_prior
        self._prm_pfix[:] = self.p_full
        return self._prm

    def _gn_step(self, w: np.ndarray, prm: np.ndarray) -> tuple[np.ndarray | None, QPResult | None, str, float]:
        """One Gauss-Newton step ``d`` (None when it failed), the QP result, status, linearisation ms."""
        t0 = time.perf_counter()
        flat = self._gn(w, prm)
        lin_ms = 1e3 * (time.perf_counter() - t0)
        if not np.all(np.isfinite(flat)):
            return None, None, "nonfinite_linearisation", lin_ms
        Hc, fc, T, t = np.split(flat, self._gn_sizes)
        nv, s = self._nv, self._qp_scale
        pe = w[-len(self.idx) :]
        lo = np.clip(self.p_lo - pe, -_BIG, _BIG)
        hi = np.clip(self.p_hi - pe, -_BIG, _BIG)
        x0 = None if self._z_qp is None else np.zeros(nv)
        res = self._qp.solve(s * Hc.reshape(nv, nv), s * fc, self._C, lo, hi, x0, self._z_qp)
        if not res.success:
            return None, res, f"qp_failed:{res.status}", lin_ms
        d = t + T.reshape(nv, self._nw).T @ res.x
        if not np.all(np.isfinite(d)):
            return None, res, "nonfinite_step", lin_ms
        return d, res, "solved", lin_ms

    def _update_rti(self, n: int, u_prev: np.ndarray | None) -> MHEResult:
        t0 = time.perf_counter()
        nx = self.system.nx
        self._shift(n, u_prev)
        w = np.concatenate([self._X.ravel(), self._pe])
        d, res, status, lin_ms = self._gn_step(w, self._gn_parameters(n))
        ok = d is not None
        if ok:
            w = w + d
            self._X = w[: -len(self.idx)].reshape(self.N + 1, nx)
            self._pe = w[-len(self.idx) :].copy()
            self._z_qp = res.y
            self.x_hat, self.p_hat = self._X[n].copy(), self._pe.copy()
        else:
            self.failures += 1  # keep the previous estimate, counted; the shifted point stays the guess
            self._qp.reset()
            self._z_qp = None
            if not np.all(np.isfinite(self._X)):
                self._X = None  # lost: start again from the measurements at the next sample
        if n == self.N and self._X is not None:
            self._move_arrival_cost(self._X[0], self._X[1])
        return MHEResult(
            x_hat=None if self.x_hat is None else self.x_hat.copy(),
            p_hat=self.p_hat.copy(),
            success=ok,
            status=status,
            iterations=-1 if res is None else res.iterations,
            time_ms=1e3 * (time.perf_counter() - t0),
            window=n,
            info={
                "qp_status": None if res is None else res.status,
                "qp_iterations": -1 if res is None else res.iterations,
                "linearise_ms": lin_ms,
                "qp_ms": 0.0 if res is None else 1e3 * res.time_s,
            },
        )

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
            u_prev = self.system.check_control(u_prev)
            self.us.append(u_prev)
        self.ys.append(y)
        n = len(self.ys) - 1
        if self.x_prior is None:
            x0 = np.zeros(self.system.nx)
            x0[: self.ny] = y
            self.x_prior = x0
        result = self._update_ideal(n) if self.mode == "ideal" else self._update_rti(n, u_prev)
        self.p_full[self.idx] = self.p_hat
        return result

    def estimate_batch(self, ys, us, x0=None, p0=None) -> MHETrajectory:
        """Run the estimator afresh over a recorded sequence.

        Parameters
        ----------
        ys : array_like, shape (K+1, ny)
            The measurements; ``ys[k+1]`` was taken after ``us[k]`` was applied.
        us : array_like, shape (K, nu)
            The applied controls (shape ``(K,)`` is accepted for one input).
        x0 : array_like, optional
            Arrival-cost prior of the first state (default: the first measurement, see :meth:`reset`).
        p0 : array_like, optional
            Full parameter vector to start from (default: the constructor's ``p_init``, not the
            current estimate, so that every call gives the same result on the same data).

        Returns
        -------
        MHETrajectory
            The estimate after every measurement, with the per-sample results.

        Raises
        ------
        ValueError
            When the shapes do not match or the window is longer than the data.
        """
        ys, us = self._check_batch(ys, us)
        self.reset(x0, self._p_init if p0 is None else p0)
        results = [self.update(ys[0])]
        for k in range(len(us)):
            results.append(self.update(ys[k + 1], us[k]))
        nan = np.full(self.system.nx, np.nan)
        return MHETrajectory(
            x_hat=np.array([nan if r.x_hat is None else r.x_hat for r in results]),
            p_hat=np.array([r.p_hat for r in results]),
            success=np.array([r.success for r in results]),
            time_ms=np.array([r.time_ms for r in results]),
            window=np.array([r.window for r in results]),
            failures=self.failures,
            results=results,
        )

    def _check_batch(self, ys, us) -> tuple[np.ndarray, np.ndarray]:
        ys, us = np.asarray(ys, float), np.asarray(us, float)
        nu = self.system.nu
        if us.ndim == 1 and nu == 1:
            us = us[:, None]
        if ys.ndim != 2 or ys.shape[1] != self.ny or len(ys) < 1:
            raise ValueError(f"ys must have shape (K+1, {self.ny}) ({self.measure} measurements), got shape {ys.shape}")
        K = len(ys) - 1
        if us.shape != (K, nu):
            raise ValueError(f"us must have shape (K, nu) = ({K}, {nu}) for ys of shape {ys.shape}, got {us.shape}")
        if self.N > K:
            raise ValueError(f"horizon N={self.N} samples is longer than the data (K={K} samples)")
        return ys, us

    @property
    def p(self) -> np.ndarray:
        """The full parameter vector with the current estimates in place."""
        return self.p_full.copy()
