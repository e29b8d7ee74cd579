"""Adaptive control: an estimator feeding its parameter estimate to a controller (thesis's *-adapt)."""

from __future__ import annotations

import time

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
