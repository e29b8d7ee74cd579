"""Adaptive control: an estimator feeding its parameter estimate to a controller (thesis's *-adapt)."""

from __future__ import annotations

import time
import warnings

import numpy as np

from ocrl.ocp.controller import ControllerBase

__all__ = ["AdaptiveController"]


class AdaptiveController(ControllerBase):
    """``estimator -> controller (parameters from the estimate) -> plant``, as one controller.

    Parameters
    ----------
    controller : RealTimeIteration or IdealNMPC (anything with ``set_parameters(p)``)
    estimator : MovingHorizonEstimator or ExtendedKalmanEstimator
        Called with the measurement (the state handed to this controller) and the previous control.
    use_state_estimate : bool
        Control on the estimator's state (needed for position-only measurements) instead of the
        measured state.

    Notes
    -----
    A measurement with NaN or inf entries goes to the estimator as it is: it predicts without the
    missing entries (or rejects a measurement its innovation gate refuses), and the controller acts
    on the estimate in place of what the estimator could not use. ``stats["measurement"]`` says
    which (``"ok"``, ``"missing"``, ``"partial"``, ``"rejected"``; see
    :data:`ocrl.ocp.controller.MEASUREMENT_STATUS`).

    ``stats`` hold the inner controller's (its status, ``restored``, ``deadline_miss`` and solver
    keys) with the estimator's added: ``p_hat`` (list), ``estimator_ms``, ``estimator_success``,
    ``estimator_status`` and ``nis`` when the estimator reports one. The phase times are the
    loop's: ``feedback_ms`` is the estimator's update plus the inner controller's feedback (the
    time from the measurement to the control), ``preparation_ms`` the inner controller's
    preparation; ``controller_feedback_ms`` keeps the inner feedback alone. An estimator failure
    keeps the previous estimate and is reported (``estimator_success``).
    """

    handles_missing = True

    def __init__(self, controller, estimator, use_state_estimate: bool = False) -> None:
        super().__init__(controller.nu, None, controller.u_min, controller.u_max)
        if not hasattr(controller, "set_parameters"):
            raise TypeError(f"{type(controller).__name__} has no set_parameters(p): it cannot be made adaptive")
        self.controller, self.estimator = controller, estimator
        self.use_state_estimate = use_state_estimate
        _warn_on_integrator_mismatch(controller, estimator)
        self._u_prev = None

    @property
    def ocp(self):
        """The inner controller's problem (its bounds are what the closed loop checks), or None."""
        return getattr(self.controller, "ocp", None)

    def _reset(self, x0) -> None:
        self.estimator.reset()
        self._u_prev = None
        self.controller.set_parameters(self.estimator.p)
        self.controller.reset(x0)

    def _compute(self, y: np.ndarray, t: float) -> np.ndarray:
        t0, c0 = time.perf_counter(), time.process_time()
        r = self.estimator.update(y, self._u_prev)
        est_ms, est_cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)
        self.controller.set_parameters(self.estimator.p)
        measurement = getattr(r, "measurement", "ok")
        x = y
        if r.x_hat is not None:
            if self.use_state_estimate or measurement == "rejected":
                x = np.asarray(r.x_hat, float)
            elif measurement != "ok":  # the estimate where the measurement had nothing
                x = np.where(np.isfinite(y), y, r.x_hat)
        u = self.controller(x, t)
        st = dict(self.controller.stats)
        if measurement == "ok" and st.get("measurement", "ok") != "ok":
            measurement = st["measurement"]  # the estimator had no state yet: the controller filled in
        extra = {k: v for k, v in st.items() if k not in ("status", "success", "iterations") and not k.endswith("_ms")}
        extra.update(
            measurement=measurement,
            p_hat=r.p_hat.tolist(),
            estimator_ms=est_ms,
            estimator_success=r.success,
            estimator_status=getattr(r, "status", "ok"),
            controller_feedback_ms=st.get("feedback_ms", 0.0),
            controller_preparation_ms=st.get("preparation_ms", 0.0),
        )
        if getattr(r, "nis", None) is not None:
            extra["nis"] = float(r.nis)
        self.set_status(st.get("status", "ok"), bool(st.get("success", True)), int(st.get("iterations", 0)), **extra)
        self.set_phase_times(
            feedback_ms=est_ms + float(st.get("feedback_ms", 0.0)),
            feedback_cpu_ms=est_cpu + float(st.get("feedback_cpu_ms", 0.0)),
            preparation_ms=float(st.get("preparation_ms", 0.0)),
            preparation_cpu_ms=float(st.get("preparation_cpu_ms", 0.0)),
        )
        self._u_prev = np.asarray(u, float).copy()
        return u


def _warn_on_integrator_mismatch(controller, estimator) -> None:
    """Warn when the estimator predicts with another RK4 step than the controller's model: the
    parameters it estimates then absorb the integration error (a bias of tens of percent seen
    on a damping estimate with 2 substeps against the model's 5)."""
    ocp = getattr(controller, "ocp", None)
    est_steps = getattr(estimator, "substeps", None)
    if ocp is None or est_steps is None or getattr(ocp, "integrator", "rk4") != "rk4":
        return
    h_ctrl, h_est = ocp.dt / ocp.substeps, estimator.dt / est_steps
    if abs(h_ctrl - h_est) > 1e-9 * max(h_ctrl, h_est):
        warnings.warn(
            f"the estimator integrates with RK4 steps of {h_est:.4g} s ({est_steps} per {estimator.dt:g} s), the "
            f"controller's model with {h_ctrl:.4g} s ({ocp.substeps} per {ocp.dt:g} s): the estimated parameters "
            f"absorb the difference; pass substeps={int(round(estimator.dt / h_ctrl))} to the estimator",
            stacklevel=3,
        )
