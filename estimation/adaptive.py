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
    ``stats`` adds ``mu_hat``-style entries ``p_hat`` (list), ``estimator_ms`` and the inner
    controller's phase times as ``controller_feedback_ms`` / ``controller_preparation_ms``. An
    estimator failure keeps the previous estimate and is reported (``estimator_success``).
    """

    def __init__(self, controller, estimator, use_state_estimate: bool = False) -> None:
        super().__init__(controller.nu, None, controller.u_min, controller.u_max)
        if not hasattr(controller, "set_parameters"):
            raise TypeError(f"{type(controller).__name__} has no set_parameters(p): it cannot be made adaptive")
        self.controller, self.estimator = controller, estimator
        self.use_state_estimate = use_state_estimate
        _warn_on_integrator_mismatch(controller, estimator)
        self._u_prev = None

    def _reset(self, x0) -> None:
        self.estimator.reset()
        self._u_prev = None
        self.controller.set_parameters(self.estimator.p)
        self.controller.reset(x0)

    def _compute(self, y: np.ndarray, t: float) -> np.ndarray:
        t0 = time.perf_counter()
        r = self.estimator.update(y, self._u_prev)
        est_ms = 1e3 * (time.perf_counter() - t0)
        self.controller.set_parameters(self.estimator.p)
        x = r.x_hat if (self.use_state_estimate and r.x_hat is not None) else y
        u = self.controller(x, t)
        st = self.controller.stats
        self.set_status(
            st.get("status", "ok"),
            bool(st.get("success", True)),
            int(st.get("iterations", 0)),
            p_hat=r.p_hat.tolist(),
            estimator_ms=est_ms,
            estimator_success=r.success,
            controller_feedback_ms=st.get("feedback_ms", 0.0),
            controller_preparation_ms=st.get("preparation_ms", 0.0),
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
