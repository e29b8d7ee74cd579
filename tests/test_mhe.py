"""Moving horizon estimation of the cart-pendulum friction (issue 5, first part)."""

import numpy as np
import pytest

import models
from estimation.mhe import MovingHorizonEstimator
from ocp.swingup import solve_swingup


@pytest.fixture(scope="module")
def cart():
    return models.get_system("cart_pendulum")


def _run(cart, mu, measure="state", steps=30, seed=0, std=1e-3, noise=None):
    """Drive the true plant with the OC swing-up controls (rich excitation) and estimate mu."""
    rng = np.random.default_rng(seed)
    noise = std if noise is None else noise
    oc = solve_swingup(mu)
    est = MovingHorizonEstimator(
        cart, 0.05, horizon=20, estimate=("mu",), measure=measure, meas_std=std, p_init=[0.1], prior_param_std=1.0
    )
    ny = 4 if measure == "state" else 2
    x = oc.x[0].copy()
    r = est.update(x[:ny] + rng.normal(0, noise, ny))
    for k in range(steps):
        x = cart.simulate(x, oc.u[k], 0.05, p=[mu])
        r = est.update(x[:ny] + rng.normal(0, noise, ny), oc.u[k])
    return est, r, x


@pytest.mark.parametrize("mu", [0.0, 0.1, 0.2])
@pytest.mark.parametrize("measure", ["state", "positions"])
def test_mhe_estimate_converges_to_the_true_friction(cart, mu, measure):
    est, r, x = _run(cart, mu, measure)
    assert r.success and est.failures == 0
    assert abs(r.p_hat[0] - mu) <= max(0.1 * mu, 0.005)  # the bar
    assert r.p_hat[0] >= -1e-8  # the bound mu >= 0 holds
    assert np.max(np.abs(r.x_hat - x)) < 0.02  # and the state estimate tracks the plant
    assert r.window == 20


@pytest.mark.parametrize("mu", [0.05, 0.15])
def test_mhe_converges_without_measurement_noise(cart, mu):
    _, r, _ = _run(cart, mu, noise=0.0)
    assert abs(r.p_hat[0] - mu) <= max(0.1 * mu, 0.005)


def test_window_grows_then_slides(cart):
    est = MovingHorizonEstimator(cart, 0.05, horizon=3, estimate=("mu",))
    x = np.array([0.0, 3.0, 0.0, 0.0])
    windows = [est.update(x).window]
    for _ in range(5):
        x = cart.simulate(x, [10.0], 0.05)
        windows.append(est.update(x, [10.0]).window)
    assert windows == [0, 1, 2, 3, 3, 3]


def test_bad_input_is_named(cart):
    with pytest.raises(ValueError, match=r"has no parameter\(s\) \['kappa'\]"):
        MovingHorizonEstimator(cart, 0.05, estimate=("kappa",))
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        MovingHorizonEstimator(cart, 0.05, horizon=0)
    est = MovingHorizonEstimator(cart, 0.05, measure="positions")
    with pytest.raises(ValueError, match=r"measurement y must have 2 entries \(positions\)"):
        est.update(np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        est.update([0.0, np.nan])
    est.update([0.0, 3.0])
    with pytest.raises(ValueError, match="needs u_prev"):
        est.update([0.0, 3.0])
