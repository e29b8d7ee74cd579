"""Kalman-filter baselines (filterpy) on the state augmented with the estimated parameters.

Their ``update`` has the MHE's interface (:meth:`~ocrl.estimation.MovingHorizonEstimator.update`):
NaN/inf entries of ``y`` or ``False`` entries of ``mask`` are missing; a sample without a valid
entry is a prediction alone, a partial one updates with the rows of ``H`` and ``R`` of its valid
entries; the result says which (:data:`~ocrl.estimation.mhe.MEASUREMENT_STATUS`) and has the NIS
of the update. The parameter estimates are kept inside the bounds (the System's declared ones by
default) by projection after every step. There is no gate: these are the plain baselines.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ocrl.estimation.defaults import check_estimate, default_substeps, estimate_bounds
from ocrl.estimation.mhe import MHEResult, _diag, check_measurement, measurement_status
from ocrl.models.system import System

__all__ = ["ExtendedKalmanEstimator", "UnscentedKalmanEstimator"]


class _EKF(ExtendedKalmanFilter):
    """filterpy's EKF with a nonlinear prediction ``x+ = f(x, u)`` (filterpy predicts linearly)."""

    def __init__(self, dim_x: int, dim_z: int, f) -> None:
        super().__init__(dim_x, dim_z)
        self._f = f
        self._u = None

    def predict_x(self, u=0):  # noqa: D401 - filterpy's hook
        z_next, F = self._f(self.x, self._u)
        self.F = np.array(F)
        self.x = np.array(z_next).reshape(-1)


class ExtendedKalmanEstimator:
    """EKF of ``[x; p_estimated]`` with a random-walk parameter model; same ``update`` API as MHE.

    The prediction and its Jacobian come from the system's CasADi RK4 interval map (built once)
    with ``substeps`` steps per sample (default: the system's resolution, ``ceil(dt /
    system.substep)``). ``estimate`` (required) names the parameters to estimate; the other
    arguments are as for :class:`~ocrl.estimation.MovingHorizonEstimator` (``p_bounds``: the
    System's declared bounds by default, the given entries win), plus ``param_std`` (the
    parameters' random walk per sample) and ``process_std``. ``covariance`` is the filter's
    covariance of ``[x_hat; p_hat]``.
    """

    def __init__(
        self,
        system: System,
        dt: float,
        estimate=None,
        measure: str = "state",
        meas_std=1e-3,
        process_std=1e-4,
        param_std=1e-3,
        prior_state_std=0.1,
        prior_param_std=0.1,
        p_init=None,
        substeps: int | None = None,
        p_bounds: dict | None = None,
    ) -> None:
        estimate = check_estimate(system, estimate)
        substeps = default_substeps(system, dt, substeps)
        self.substeps = substeps
        if measure not in ("state", "positions"):
            raise ValueError(f"measure must be 'state' or 'positions', got {measure!r}")
        self.system, self.dt, self.measure = system, float(dt), measure
        self.idx = [system.param_names.index(n) for n in estimate]
        nx, npe = system.nx, len(self.idx)
        self.ny = nx if measure == "state" else system.nq
        self.p_full = system.p0.copy() if p_init is None else system.check_params(p_init).copy()
        self._p_init = self.p_full.copy()
        self.p_lo, self.p_hi = estimate_bounds(system, estimate, p_bounds, self.p_full, self.idx)
        F = system.rk4(self.dt, substeps)
        z, u = ca.SX.sym("z", nx + npe), ca.SX.sym("u", system.nu)
        entries = [ca.SX(v) for v in self.p_full]
        for j, i in enumerate(self.idx):
            entries[i] = z[nx + j]
        f = ca.vertcat(F(z[:nx], u, ca.vertcat(*entries)), z[nx:])
        self._fz = ca.Function("ekf_f", [z, u], [f, ca.jacobian(f, z)])
        self.H = np.eye(nx + npe)[: self.ny]
        self.R = np.diag(_diag(meas_std, self.ny, "meas_std") ** 2)
        self.Q = np.diag(
            np.concatenate([_diag(process_std, nx, "process_std"), _diag(param_std, npe, "param_std")]) ** 2
        )
        self.P0 = np.diag(
            np.concatenate(
                [_diag(prior_state_std, nx, "prior_state_std"), _diag(prior_param_std, npe, "prior_param_std")]
            )
            ** 2
        )
        self.reset()

    def _make_filter(self):
        return _EKF(self.system.nx + len(self.idx), self.ny, self._fz)

    def _predict(self, u: np.ndarray) -> None:
        self.kf._u = u
        self.kf.predict()

    def _correct(self, y: np.ndarray, idx: np.ndarray) -> None:
        """Update with the entries ``idx`` of ``y``: the rows of ``H`` and ``R`` of those entries."""
        H, R = self.H[idx], self.R[np.ix_(idx, idx)]
        self.kf.update(y[idx], HJacobian=lambda _x: H, Hx=lambda x: H @ x, R=R)

    def reset(self, x0=None, p0=None) -> None:
        """Start again from the prior (state ``x0``: the first measurement by default; parameters
        ``p0``: by default the constructor's ``p_init``, not the last run's estimate)."""
        self.kf = self._make_filter()
        self.kf.P = self.P0.copy()
        self.kf.Q, self.kf.R = self.Q, self.R
        self._x0 = None if x0 is None else self.system.check_state(x0)
        self._started = False
        self.p_full = (self._p_init if p0 is None else self.system.check_params(p0)).copy()
        self.p_hat = self.p_full[self.idx].copy()
        self.failures = 0

    def update(self, y, u_prev=None, mask=None) -> MHEResult:
        """Predict with ``u_prev`` (skipped for the first measurement), then correct with the valid
        entries of ``y`` (NaN/inf or ``mask`` False: missing; none valid: no correction).

        Returns an :class:`~ocrl.estimation.MHEResult` with ``measurement`` and ``nis`` (of the
        correction, with as many degrees of freedom as entries used). Before any valid entry
        (and without a prior ``x0``) there is nothing to start from: ``x_hat`` is None,
        ``status`` ``"not_started"``. Wrong types and shapes raise ``TypeError`` / ``ValueError``.
        """
        y, valid = check_measurement(y, mask, self.ny, self.measure)
        nx = self.system.nx
        t0 = time.perf_counter()
        idx = np.flatnonzero(valid)
        if not self._started:
            if idx.size == 0 and self._x0 is None:
                return MHEResult(None, self.p_hat.copy(), True, "not_started", 0, 0.0, -1, measurement="missing")
            x0 = np.zeros(nx) if self._x0 is None else self._x0.copy()
            if self._x0 is None:
                x0[: self.ny] = y
            self.kf.x = np.concatenate([x0, self.p_hat])
            self._started = True
            predicted = self._x0 is not None  # the prior is the measurement itself: no innovation
        else:
            if u_prev is None:
                raise ValueError("update() needs u_prev, the control applied since the previous measurement")
            self._predict(self.system.check_control(u_prev))
            self._project()
            predicted = True
        nis, dof = float("nan"), 0
        if idx.size:
            self._correct(y, idx)
            self._project()
            if predicted:
                r = np.asarray(self.kf.y, float).reshape(-1)
                nis, dof = float(r @ np.linalg.solve(np.asarray(self.kf.S, float), r)), int(idx.size)
        dt_ms = 1e3 * (time.perf_counter() - t0)
        ok = bool(np.all(np.isfinite(self.kf.x)))
        if not ok:
            self.failures += 1
        self.p_hat = self.kf.x[nx:].copy()
        self.p_full[self.idx] = self.p_hat
        return MHEResult(self.kf.x[:nx].copy(), self.p_hat.copy(), ok, "ok" if ok else "nonfinite", 1, dt_ms, 1,
                         measurement=measurement_status(valid, valid), nis=nis, nis_dof=dof)

    def _project(self) -> None:
        """Keep the parameter estimates inside their bounds (the mean only; the covariance stays)."""
        nx = self.system.nx
        x = np.array(self.kf.x, float)
        x[nx:] = np.clip(x[nx:], self.p_lo, self.p_hi)
        self.kf.x = x

    @property
    def covariance(self) -> np.ndarray:
        """The filter's covariance of ``[x_hat; p_hat]`` (a copy)."""
        return np.array(self.kf.P, float)

    @property
    def x_hat(self) -> np.ndarray:
        return self.kf.x[: self.system.nx].copy()

    @property
    def p(self) -> np.ndarray:
        return self.p_full.copy()


class UnscentedKalmanEstimator(ExtendedKalmanEstimator):
    """UKF (filterpy, Merwe scaled sigma points) of ``[x; p_estimated]``; same API as the EKF.

    The sigma points are propagated through the same CasADi RK4 interval map; the estimated
    parameters follow a random walk.
    """

    def __init__(self, *args, alpha: float = 1e-3, beta: float = 2.0, kappa: float = 0.0, **kwargs) -> None:
        self._sigma = (alpha, beta, kappa)
        self._fz_only = None
        super().__init__(*args, **kwargs)

    def _make_filter(self):
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        n = self.system.nx + len(self.idx)
        if self._fz_only is None:  # the prediction alone (no Jacobian) for the sigma points
            z, u = ca.SX.sym("z", n), ca.SX.sym("u", self.system.nu)
            self._fz_only = ca.Function("ukf_f", [z, u], [self._fz(z, u)[0]])
        alpha, beta, kappa = self._sigma
        pts = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
        H = self.H
        self._u = np.zeros(self.system.nu)
        return UnscentedKalmanFilter(
            dim_x=n,
            dim_z=self.ny,
            dt=self.dt,
            points=pts,
            fx=lambda zz, dt: np.array(self._fz_only(zz, self._u)).ravel(),
            hx=lambda zz: H @ zz,
        )

    def _predict(self, u: np.ndarray) -> None:
        self._u = u
        self.kf.predict()

    def _correct(self, y: np.ndarray, idx: np.ndarray) -> None:
        H, R = self.H[idx], self.R[np.ix_(idx, idx)]
        self.kf.update(y[idx], R=R, hx=lambda zz: H @ zz)
