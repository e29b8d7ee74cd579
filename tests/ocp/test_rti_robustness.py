"""The real-time iteration off the nominal case: plants whose friction or damping the model gets
wrong, tight state bounds, non-finite data and deadlines. A failed step must be handled (the
shifted previous plan's control) and counted, never raised."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from support import double_pendulum

from ocrl import models
from ocrl.estimation import AdaptiveController, MovingHorizonEstimator
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp
from ocrl.ocp.rti import RTIStatus

DT = 0.05


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


def _late_failures(res, after_s: float = 1.0) -> float:
    """Share of the failed steps after the first ``after_s`` seconds."""
    k0 = int(round(after_s / DT))
    return sum(1 for k in res.failed_steps if k >= k0) / (len(res.u) - k0)


def _cart_ocp(s_max: float, as_path_constraint: bool = False) -> OCP:
    base = swingup_ocp(0.0, horizon=3.0)  # the frozen model: no pendulum friction
    if as_path_constraint:
        return base.replace(path_constraints=lambda x, u: ca.vertcat(s_max - x[0], s_max + x[0]))
    x_min, x_max = base.x_min.copy(), base.x_max.copy()
    x_min[0], x_max[0] = -s_max, s_max
    return base.replace(x_min=x_min, x_max=x_max)


def _swing(ctrl, mu: float = 0.1, duration: float = 6.0):
    cart = models.get_system("cart_pendulum")
    return simulate_closed_loop(cart, ctrl, SWINGUP.x0, duration, DT, p_true=[mu], cost=SWINGUP.cost,
                                gamma=SWINGUP.gamma)


@pytest.mark.parametrize("as_path_constraint", [False, True], ids=["state_bound", "path_constraint"])
def test_a_one_metre_track_is_kept_under_friction_and_the_pendulum_swings_up(as_path_constraint):
    res = _swing(RealTimeIteration(_cart_ocp(1.0, as_path_constraint)))
    x = np.asarray(res.x)
    assert res.failures == 0 and not any(st.get("soft") for st in res.stats)
    assert np.max(np.abs(x[:, 0])) <= 1.0 + 1e-6
    assert np.all(np.abs(_wrap(x[-20:, 1])) < 0.05)  # up, and held for the last second


def test_half_a_metre_under_friction_violates_only_by_the_reported_slack_where_the_hard_qp_fails():
    """The frozen model's plan rides the bound; the plant (friction 0.1) does not follow it. Where
    the hard QP is infeasible the slack QP answers and reports its violation; the cart passes the
    bound by that much and no more (measured: 3.6 cm, the minimum the model allows: larger slack
    weights give the same), and the pendulum still swings up."""
    res = _swing(RealTimeIteration(_cart_ocp(0.5), soft_state_bounds="fallback"))
    x = np.asarray(res.x)
    over = np.max(np.abs(x[:, 0])) - 0.5
    reported = max(st.get("slack_max", 0.0) for st in res.stats)
    soft = [k for k, st in enumerate(res.stats) if st.get("soft")]
    assert _late_failures(res) < 0.05 and soft  # the slack QP answered where the hard one failed
    assert over > 0 and abs(over - reported) < 2e-3
    assert np.all(np.abs(_wrap(x[-20:, 1])) < 0.05)
    # with the friction estimated on line the plan is right and the bound holds
    cart = models.get_system("cart_pendulum")
    mhe = MovingHorizonEstimator(cart, DT, horizon=20, estimate=("mu",), meas_std=1e-3, prior_param_std=1.0,
                                 mode="rti")
    res = _swing(AdaptiveController(RealTimeIteration(_cart_ocp(0.5)), mhe))
    assert res.failures == 0 and np.max(np.abs(np.asarray(res.x)[:, 0])) <= 0.5 + 1e-3


@pytest.fixture(scope="module")
def double_pendulum_ocp():
    s = double_pendulum(actuated=("joint1", "joint2"), u_max=2.0, damping=0.05)
    ocp = OCP.from_system(s, horizon=3.0, dt=DT, x0=[np.pi, 0.0, 0.0, 0.0], gamma=1.0,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(2)))
    return s, ocp


@pytest.mark.parametrize("adaptive", [False, True], ids=["frozen", "mhe"])
def test_double_pendulum_swings_up_and_holds_with_twice_the_models_damping(double_pendulum_ocp, adaptive):
    s, ocp = double_pendulum_ocp
    ctrl = RealTimeIteration(ocp, qp_tol=1e-6)
    if adaptive:
        # the estimator predicts at the plant's resolution (10 RK4 steps per sample; the controller
        # takes 5): at the controller's, the damping absorbs the integration error (measured 0.088
        # for the plant's 0.1 with the filtered arrival update, 0.093 with the smoothed one)
        mhe = MovingHorizonEstimator(s, DT, horizon=20, estimate=("damping",), meas_std=1e-3, prior_param_std=1.0,
                                     mode="rti")
        with pytest.warns(UserWarning, match="integrates with RK4 steps"):
            ctrl = AdaptiveController(ctrl, mhe)
    res = simulate_closed_loop(s, ctrl, ocp.x0, 6.0, DT, p_true=[0.1], cost=ocp.cost)
    x = np.asarray(res.x)
    assert _late_failures(res) < 0.05
    assert np.all(np.abs(_wrap(x[-20:, :2])) < 0.1)  # upright and held for the last second
    assert res.outcome["settled"]
    if adaptive:
        assert abs(res.stats[-1]["p_hat"][0] - 0.1) < 1e-3


def test_nonfinite_qp_data_is_a_counted_failure_and_the_controller_recovers():
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0))
    assert ctrl.backend == "kernel"
    ctrl.reset(SWINGUP.x0)
    x = SWINGUP.x0.copy()
    cart = models.get_system("cart_pendulum")
    seen = []
    for k in range(8):
        if k == 2:
            ctrl._kernel.set_parameters([np.nan])  # a corrupted estimate reaches the model unchecked
        if k == 3:
            ctrl.set_parameters([0.0])
        u = ctrl(x, k * DT)
        assert np.all(np.isfinite(u))
        seen.append(ctrl.stats["rti_status"])
        x = cart.simulate(x, u, DT)
    assert seen[3] is RTIStatus.NONFINITE_DATA and ctrl.failures >= 1  # the QP prepared with NaN
    assert seen[-1] is RTIStatus.SOLVED  # and afterwards it solves again


def test_a_feedback_deadline_stops_the_qp_applies_the_shifted_plan_and_counts_the_miss():
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0), deadline_ms=1e-4)  # a single iteration fits
    cart = models.get_system("cart_pendulum")
    res = simulate_closed_loop(cart, ctrl, SWINGUP.x0, 1.0, DT, p_true=[0.0])
    misses = [k for k, st in enumerate(res.stats) if st["deadline_miss"]]
    assert misses and res.deadline_misses == len(misses) == ctrl.deadline_misses
    assert all(res.stats[k]["rti_status"] is RTIStatus.DEADLINE for k in misses)
    assert all(res.stats[k]["qp_iterations"] <= 1 for k in misses)
    assert set(misses) <= set(res.failed_steps)
    with pytest.raises(ValueError, match="deadline_ms must be a positive"):
        RealTimeIteration(swingup_ocp(0.0, horizon=3.0), deadline_ms=0.0)


def test_every_status_is_a_documented_member_of_the_enum():
    res = _swing(RealTimeIteration(_cart_ocp(0.5)))
    for st in res.stats:
        assert isinstance(st["rti_status"], RTIStatus)
        assert st["status"] == ("solved" if st["success"] else f"qp_failed:{st['qp_status']}")
    assert {s.value for s in RTIStatus} >= {"solved", "max_iter", "deadline", "nonfinite_data", "step_rejected"}
    for member in RTIStatus:
        assert f"``{member.name}``" in RTIStatus.__doc__


@pytest.fixture(scope="module")
def acrobot_ocp():
    s = double_pendulum(actuated=("joint2",), u_max=2.0, damping=0.05)
    ocp = OCP.from_system(s, horizon=4.0, dt=0.02, x0=[np.pi, 0.0, 0.0, 0.0], gamma=1.0,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    return s, ocp


@pytest.mark.slow
def test_acrobot_with_twice_the_models_damping_keeps_solving_and_comes_to_rest_at_an_equilibrium(acrobot_ocp):
    """The acrobot (joint2 driven, +-2 N m) whose plant has twice the model's joint damping. Its
    driven joint is damping-dominated (time constant ~0.01 s), so the plan's swing is lost within a
    few samples; the shifted plan's linearisation then predicts divergence (its QP step is
    rejected, sample after sample) unless the failed step's plan is restored by the model's
    rollout from the measured state. With that, every QP after the first second solves. The
    closed loop does not swing up: with damping 0.1 neither does the optimal control of the true
    model (measured: multistart IPOPT and a damping homotopy end at a tilted hold), and the
    converged NMPC (IdealNMPC) comes to the same rest as RTI. Checked here against Pinocchio: the
    final state is an equilibrium of the plant (no gravity torque on the passive joint, the drive
    holding joint2's)."""
    import pinocchio as pin

    s, ocp = acrobot_ocp
    dt = ocp.dt
    k0 = int(round(1.0 / dt))
    keep = simulate_closed_loop(s, RealTimeIteration(ocp, on_failure="keep"), ocp.x0, 2.0, dt, p_true=[0.1],
                                cost=ocp.cost)
    assert sum(1 for k in keep.failed_steps if k >= k0) / (len(keep.u) - k0) > 0.5  # the plan is lost
    ctrl = RealTimeIteration(ocp)
    res = simulate_closed_loop(s, ctrl, ocp.x0, 4.0, dt, p_true=[0.1], cost=ocp.cost)
    assert sum(1 for k in res.failed_steps if k >= k0) / (len(res.u) - k0) < 0.05
    assert ctrl.restorations == res.restorations == sum(1 for st in res.stats if st["restored"]) >= 1
    x, u = np.asarray(res.x)[-1], np.asarray(res.u)[-1]
    assert np.all(np.abs(x[2:]) < 1e-3)  # at rest
    tau_g = pin.computeGeneralizedGravity(s.pin_model, s.pin_model.createData(), x[:2])
    assert abs(tau_g[0]) < 1e-3 and abs(u[0] - tau_g[1]) < 1e-3
    assert np.max(np.abs(_wrap(x[:2]))) > 1.0  # and it is not upright: see the docstring
