"""Estimators take their defaults from the System they are given and say what they need: the
parameters to estimate, a prediction as fine as the controller's model (or a warning)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ocrl import models
from ocrl.estimation import AdaptiveController, ExtendedKalmanEstimator, MovingHorizonEstimator
from ocrl.ocp import RealTimeIteration
from ocrl.ocp.problems.swingup import swingup_ocp


def test_what_to_estimate_must_be_said_and_the_prediction_resolves_the_system():
    cart = models.get_system("cart_pendulum")
    for cls in (MovingHorizonEstimator, ExtendedKalmanEstimator):
        with pytest.raises(ValueError, match=r"say which parameters of cart_pendulum to estimate.*\['mu'\]"):
            cls(cart, 0.05)
        est = cls(cart, 0.05, estimate="mu")
        assert est.substeps == int(np.ceil(0.05 / cart.substep)) == 10  # the plant's own RK4 step
        assert cls(cart, 0.05, estimate=("mu",), substeps=3).substeps == 3
    with pytest.raises(ValueError, match="substeps must be >= 1"):
        MovingHorizonEstimator(cart, 0.05, estimate=("mu",), substeps=0)


def test_an_estimator_predicting_with_another_rk4_step_than_the_controller_is_warned_about():
    cart = models.get_system("cart_pendulum")
    ocp = swingup_ocp(0.0, horizon=1.0)
    ctrl = RealTimeIteration(ocp, backend="python", codegen=False)
    coarse = MovingHorizonEstimator(cart, ocp.dt, horizon=5, estimate=("mu",), substeps=2, codegen=False)
    with pytest.warns(UserWarning, match=rf"pass substeps={ocp.substeps} to the estimator"):
        AdaptiveController(ctrl, coarse)
    same = MovingHorizonEstimator(cart, ocp.dt, horizon=5, estimate=("mu",), substeps=ocp.substeps, codegen=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        AdaptiveController(ctrl, same)


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_mhe_recovers_five_times_the_acrobots_joint_damping_from_two_seconds_of_data(mode):
    """example-robot-data's double pendulum driven at joint2, its damping there a parameter of
    the model (URDF: 0.05); the plant has 0.25. Noisy full-state measurements for 2 s of a
    torque sweep."""
    s = models.from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0], params=["damping:joint2"])
    dt, true = 0.02, np.array([0.25])
    rng = np.random.default_rng(0)
    x = np.array([np.pi - 0.2, 0.3, 0.0, 0.0])
    mhe = MovingHorizonEstimator(s, dt, horizon=25, estimate=("damping:joint2",), meas_std=1e-3,
                                 prior_param_std=1.0, mode=mode)
    mhe.reset()
    u_prev = None
    for k in range(int(round(2.0 / dt)) + 1):
        r = mhe.update(x + rng.normal(0, 1e-3, 4), u_prev)
        u = np.array([1.5 * np.sin(2 * np.pi * (0.5 + 1.5 * k * dt) * k * dt)])
        x = s.simulate(x, u, dt, p=true)
        u_prev = u
    assert r.success and mhe.failures == 0
    assert abs(r.p_hat[0] - true[0]) < 0.1 * true[0]
