"""Adaptive NMPC (estimator -> controller) and the EKF baseline (issue 5)."""

import numpy as np
import pytest

from ocrl import models
from ocrl.estimation.kalman import ExtendedKalmanEstimator
from ocrl.estimation.mhe import MovingHorizonEstimator
from ocrl.ocp.problems.swingup import solve_swingup


def test_mhe_is_no_worse_than_the_ekf_on_the_same_noisy_data():
    cart = models.get_system("cart_pendulum")
    errs = {"mhe": [], "ekf": []}
    for mu, seed in ((0.05, 0), (0.1, 1), (0.2, 2)):
        oc = solve_swingup(mu)
        rng = np.random.default_rng(seed)
        x, xs = oc.x[0].copy(), [oc.x[0].copy()]
        for k in range(30):
            x = cart.simulate(x, oc.u[k], 0.05, p=[mu])
            xs.append(x)
        ys = [xk + rng.normal(0, 1e-3, 4) for xk in xs]
        for name, est in (
            (
                "mhe",
                MovingHorizonEstimator(
                    cart,
                    0.05,
                    horizon=20,
                    estimate=("mu",),
                    substeps=2,
                    meas_std=1e-3,
                    prior_param_std=1.0,
                    p_init=[0.0],
                ),
            ),
            (
                "ekf",
                ExtendedKalmanEstimator(
                    cart, 0.05, estimate=("mu",), substeps=2, meas_std=1e-3, param_std=3e-3, p_init=[0.0]
                ),
            ),
        ):
            r = est.update(ys[0])
            for k in range(30):
                r = est.update(ys[k + 1], oc.u[k])
            errs[name].append(abs(r.p_hat[0] - mu))
    assert np.mean(errs["mhe"]) <= np.mean(errs["ekf"])
    assert max(errs["ekf"]) < 0.02  # the baseline itself works


def test_ekf_bad_input():
    cart = models.get_system("cart_pendulum")
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['m'\]"):
        ExtendedKalmanEstimator(cart, 0.05, estimate=("m",))
    est = ExtendedKalmanEstimator(cart, 0.05, estimate=("mu",))
    est.update(np.zeros(4))
    with pytest.raises(ValueError, match="needs u_prev"):
        est.update(np.zeros(4))
