"""NMPC closed loops: ideal NMPC and RTI against the OC solution, robustness, failure handling."""

import numpy as np
import pytest

from ocrl import models
from ocrl.ocp.closed_loop import simulate_closed_loop
from ocrl.ocp.controller import Controller
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp
from ocrl.ocp.rti import RealTimeIteration


def test_rti_follows_the_controller_protocol_and_reports_phases():
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0))
    assert isinstance(ctrl, Controller)
    ctrl.reset(SWINGUP.x0)
    u = ctrl(SWINGUP.x0, 0.0)
    assert u.shape == (1,) and ctrl.stats["success"]
    assert {"feedback_ms", "preparation_ms", "qp_iterations", "status"} <= set(ctrl.stats)


def test_qp_failure_falls_back_to_the_shifted_plan_and_is_counted(monkeypatch):
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0))
    real_feedback = ctrl._feedback
    calls = {"n": 0}

    def flaky(dx0):
        calls["n"] += 1
        if calls["n"] in (5, 6):
            return False, "injected_failure", 0  # the QP "failed": no step is taken
        return real_feedback(dx0)

    monkeypatch.setattr(ctrl, "_feedback", flaky)
    cart = models.get_system("cart_pendulum")
    planned = {}

    class Spy:
        """Records the plan's next control just before the failing calls."""

        def __init__(self, inner):
            self.inner = inner

        def reset(self, x0):
            self.inner.reset(x0)

        def __call__(self, x, t):
            k = int(round(t / 0.05))
            if k in (4, 5):
                planned[k] = self.inner.w[4:5].copy()
            return self.inner(x, t)

        @property
        def stats(self):
            return self.inner.stats

    res = simulate_closed_loop(cart, Spy(ctrl), SWINGUP.x0, 1.0, 0.05, p_true=[0.0])
    assert res.failures == 2 and res.failed_steps == [4, 5]
    assert res.stats[4]["status"].startswith("qp_failed:injected_failure")
    np.testing.assert_allclose(res.u[4], planned[4])  # the shifted previous plan's control


def test_lqr_terminal_cost_is_the_riccati_cost_to_go():
    import casadi as ca
    import control

    from ocrl.ocp.lqr import discretize, linearize

    ocp = swingup_ocp(0.0, horizon=1.0, terminal="lqr")
    cart = models.get_system("cart_pendulum")
    Ad, Bd = discretize(*linearize(cart, np.zeros(4), np.zeros(1)), 0.05)
    _, P, _ = control.dlqr(Ad, Bd, SWINGUP.W * 0.05, SWINGUP.V * 0.05)
    x = np.array([0.1, -0.2, 0.3, 0.05])
    assert float(ocp.terminal(ca.DM(x))) == pytest.approx(float(x @ P @ x), rel=1e-9)
    # and a short-horizon RTI with it still balances from a tilt
    out = simulate_closed_loop(cart, RealTimeIteration(ocp), np.array([0.0, 0.3, 0.0, 0.0]), 3.0, 0.05)
    assert np.max(np.abs(out.x[-1])) < 0.05 and out.failures == 0


def test_dense_osqp_reports_data_it_refuses_as_a_failed_solve_instead_of_raising():
    """OSQP raises on a non-convex Hessian (the RTI's condensed GN Hessian can look so when badly
    conditioned): the RTI's backend returns a failed, NaN solve so the shifted-plan fallback runs."""
    from ocrl.ocp.rti import _DenseOSQP

    qp = _DenseOSQP(2, 2)
    z, y, ok, status, _ = qp.solve(np.diag([1.0, -1.0]), np.zeros(2), np.eye(2), -np.ones(2), np.ones(2))
    assert not ok and status.startswith("osqp_error") and np.all(np.isnan(z))
    z, _, ok, status, _ = qp.solve(np.eye(2), np.ones(2), np.eye(2), -np.ones(2), np.ones(2))  # recovers
    assert ok and status == "solved"
    np.testing.assert_allclose(z, [-1.0, -1.0], atol=1e-5)
