"""Cart-pendulum: textbook equations, conservation of energy, friction, the issue's one-liner."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ocrl import models
from ocrl.models.cart_pendulum import CartPendulumParams, closed_form_ode


def test_issue_one_liner_prints_the_ode():
    out = subprocess.run(
        [sys.executable, "-c", "from ocrl import models; s = models.get_system('cart_pendulum', mu=0.1); print(s.ode)"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "ode:(x[4],u,p)->(xdot[4])" in out.stdout


def test_spec_numbers(cart):
    par = cart.params
    assert (par.m_cart, par.m_pend, par.length, par.g, par.kappa) == (10.0, 1.0, 0.5, 9.81, 1.0)
    assert cart.state_names == ("s", "phi", "sd", "phid")
    assert cart.param_names == ("mu",) and cart.p0.tolist() == [0.0]
    assert cart.u_min.tolist() == [-150.0] and cart.u_max.tolist() == [150.0]
    assert cart.x_min[0] == -2.4 and cart.x_max[0] == 2.4
    assert models.get_system("cart_pendulum", mu=0.1).p0.tolist() == [0.1]


@pytest.mark.parametrize("mu", [0.0, 0.05, 0.2])
def test_ode_matches_closed_form(cart, rng, mu):
    for _ in range(20):
        x = np.concatenate([rng.uniform(-2, 2, 1), rng.uniform(-np.pi, np.pi, 1), rng.normal(size=2) * 3])
        u = rng.uniform(-150, 150, 1)
        ref = closed_form_ode(x, u, mu)
        np.testing.assert_allclose(np.array(cart.ode(x, u, [mu])).ravel(), ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cart.plant_rhs()(x, u, np.array([mu])), ref, rtol=1e-12, atol=1e-12)


def test_simulate_matches_adaptive_integration_of_closed_form(cart):
    x0 = np.array([0.0, np.pi - 0.3, 0.1, 0.0])
    u, mu, dt = np.array([20.0]), 0.1, 0.05
    x = x0.copy()
    for _ in range(20):
        x = cart.simulate(x, u, dt, p=[mu])
    ref = solve_ivp(lambda t, y: closed_form_ode(y, u, mu), (0, 20 * dt), x0, rtol=1e-11, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(x, ref, atol=1e-7)


def test_energy_is_conserved_without_friction_and_force(cart):
    x = np.array([0.0, 2.0, 0.0, 0.0])
    e0 = cart.energy(x)
    for _ in range(200):  # 10 s
        x = cart.simulate(x, [0.0], 0.05)
    assert abs(cart.energy(x) - e0) < 1e-6 * max(1.0, abs(e0))


def test_friction_dissipates_at_the_rate_mu_phid_squared(cart):
    """dE/dt = F sd - kappa mu phid^2; with F = 0 the energy falls by the integral of mu phid^2."""
    mu, dt = 0.2, 0.001
    x = np.array([0.0, 2.0, 0.0, 3.0])
    e0, dissipated = cart.energy(x), 0.0
    for _ in range(1000):
        xn = cart.simulate(x, [0.0], dt, p=[mu])
        dissipated += dt * mu * 0.5 * (x[3] ** 2 + xn[3] ** 2)
        x = xn
    assert dissipated > 0.1
    assert cart.energy(x) == pytest.approx(e0 - dissipated, abs=2e-4)


def test_hanging_is_an_equilibrium_and_upright_is_not(cart):
    hang = np.array([0.0, np.pi, 0.0, 0.0])
    np.testing.assert_allclose(cart.simulate(hang, [0.0], 1.0), hang, atol=1e-12)
    up = np.array([0.0, 1e-3, 0.0, 0.0])
    assert cart.simulate(up, [0.0], 1.0)[1] > 1e-2  # unstable: the small tilt grows


def test_params_dataclass_is_the_source_of_truth():
    s = models.get_system("cart_pendulum", m_pend=2.0, length=0.3)
    x, u = np.array([0, 0.4, 0, 1.0]), np.array([5.0])
    ref = closed_form_ode(x, u, 0.0, CartPendulumParams(m_pend=2.0, length=0.3))
    np.testing.assert_allclose(np.array(s.ode(x, u, [0.0])).ravel(), ref, rtol=1e-12)


def test_the_friction_is_declared_non_negative_and_bounds_are_validated():
    cart = models.get_system("cart_pendulum")
    assert cart.p_min.tolist() == [0.0] and cart.p_max.tolist() == [np.inf]
    assert cart.param_bounds() == {"mu": (0.0, np.inf)}
    assert "param_bounds={'mu': (0.0, inf)}" in repr(cart)
    with pytest.raises(ValueError, match=r"\['mu'\] have p0 \[-0.1\] outside their bounds"):
        models.get_system("cart_pendulum", mu=-0.1)
    with pytest.raises(ValueError, match="p_min must have 1 entries"):
        replace(cart, p_min=[0.0, 0.0])
    with pytest.raises(ValueError, match="p_max must have 1 entries .* without NaN"):
        replace(cart, p_max=[np.nan])
    with pytest.raises(ValueError, match="no parameter"):
        cart.param_bounds(["kappa"])
    free = replace(cart, p_min=None)  # undeclared: no bound
    assert free.param_bounds() == {"mu": (-np.inf, np.inf)} and "param_bounds={}" in repr(free)
