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


def test_a_large_models_sensitivities_chained_per_substep_equal_the_whole_steps(monkeypatch):
    """Above ``CHAIN_INSTRUCTIONS`` the MHE differentiates one RK4 substep at a time; forced here
    on the acrobot, its map, Jacobians and arrival-cost update equal the inlined whole step's."""
    import ocrl.estimation.mhe as mhe_module

    s = models.from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0], params=["damping:joint2"])
    kw = dict(horizon=5, estimate=("damping:joint2",), substeps=4, mode="rti", codegen=False)
    whole = MovingHorizonEstimator(s, 0.02, **kw)
    monkeypatch.setattr(mhe_module, "CHAIN_INSTRUCTIONS", 0)
    chained = MovingHorizonEstimator(s, 0.02, **kw)
    assert chained._step.name() == whole._step.name() == "mhe_step"
    assert not chained._step.is_a("SXFunction") and whole._step.is_a("SXFunction")
    rng = np.random.default_rng(1)
    for _ in range(3):
        x, u, pe, pf = rng.normal(size=4), rng.normal(size=1), [0.1], s.p0
        for a, b in zip(chained._step(x, u, pe, pf), whole._step(x, u, pe, pf), strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)
        P = np.diag(rng.uniform(0.1, 1.0, 5))
        z = np.r_[x, pe]
        # the updated covariance agrees; its inverse's Cholesky factor is checked by what it is,
        # Lz' Lz = P^-1
        m, r = np.ones(4), np.full(4, 1e-6)  # node 1's four entries measured, variance meas_std^2
        out_c, out_w = (np.array(f(z, u, pf, P, m, r)).ravel() for f in (chained._arrival_fn, whole._arrival_fn))
        Pc, Lc = out_c[:25].reshape(5, 5, order="F"), out_c[25:].reshape(5, 5, order="F")
        Pw = out_w[:25].reshape(5, 5, order="F")
        np.testing.assert_allclose(Pc, Pw, rtol=1e-6, atol=1e-6 * np.abs(Pw).max())
        np.testing.assert_allclose(Lc.T @ Lc @ Pc, np.eye(5), atol=1e-6)
        np.testing.assert_allclose(chained._sim(x, u, pf), whole._sim(x, u, pf), rtol=1e-12, atol=1e-12)
