"""Plant options (structural uncertainty) and input validation of ``System``."""

import numpy as np
import pytest

from ocrl import models
from ocrl.models import PlantOptions


def test_viscous_plant_option_equals_the_parametric_friction(cart):
    x, u = np.array([0.1, 2.5, 0.3, -1.0]), [10.0]
    a = cart.simulate(x, u, 0.05, p=[0.15])
    b = cart.simulate(x, u, 0.05, p=[0.0], options=PlantOptions(viscous={"pendulum": 0.15}))
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-14)


def test_coulomb_is_a_smoothed_sign(cart):
    rhs = cart.plant_rhs(PlantOptions(coulomb={"pendulum": 0.5}, coulomb_k=2000.0))
    base = cart.plant_rhs()
    x = np.array([0.0, np.pi / 2, 0.0, 1.0])  # rod horizontal: phidd is a pure torque effect
    d = rhs(x, np.zeros(1), np.zeros(1)) - base(x, np.zeros(1), np.zeros(1))
    # with the rod horizontal the coupling vanishes: phidd changes by -0.5 / (m l^2)
    assert d[3] == pytest.approx(-0.5 / (1.0 * 0.25), rel=1e-9)


def test_spring_equilibrium(pendulum):
    """A spring k(phi - phi0) balances gravity at phi_e: k (phi_e - phi0) = m g l sin(phi_e)."""
    par = pendulum.params
    k, phi_e = 0.05, 0.3
    phi0 = phi_e - par.mass * par.g * par.length * np.sin(phi_e) / k
    x = np.array([phi_e, 0.0])
    out = pendulum.simulate(x, [0.0], 0.5, p=[0.0], options=PlantOptions(spring=[("pendulum", k, phi0)]))
    np.testing.assert_allclose(out, x, atol=1e-12)


def test_delay(cart):
    x, u, up = np.array([0.0, 2.0, 0.0, 0.0]), [50.0], [-50.0]
    full = cart.simulate(x, u, 0.05, options=PlantOptions(delay=0.05), u_prev=up)
    np.testing.assert_allclose(full, cart.simulate(x, up, 0.05))
    part = cart.simulate(x, u, 0.05, options=PlantOptions(delay=0.013, substeps=40), u_prev=up)
    two = cart.simulate(
        cart.simulate(x, up, 0.013, options=PlantOptions(substeps=40)), u, 0.037, options=PlantOptions(substeps=40)
    )
    np.testing.assert_allclose(part, two, rtol=1e-12)
    with pytest.raises(ValueError, match="u_prev"):
        cart.simulate(x, u, 0.05, options=PlantOptions(delay=0.01))


def test_rk4_agrees_with_adaptive_integration(cart):
    x = np.array([0.0, 3.0, 0.0, 0.0])
    a = cart.simulate(x, [30.0], 0.05)
    b = cart.simulate(x, [30.0], 0.05, options=PlantOptions(method="DOP853", rtol=1e-12, atol=1e-12))
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_casadi_rk4_equals_numeric_rk4(cart, rng):
    """Same integrator, two independent dynamics paths: CasADi twin vs pinocchio.aba."""
    F = cart.rk4(0.05, substeps=10)
    for _ in range(5):
        x, u, mu = rng.normal(size=4), rng.uniform(-150, 150, 1), rng.uniform(0, 0.2)
        np.testing.assert_allclose(
            np.array(F(x, u, [mu])).ravel(), cart.simulate(x, u, 0.05, p=[mu]), rtol=1e-11, atol=1e-12
        )


def test_jit_ode_equals_ode(cart):
    import shutil

    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler for CasADi's JIT")
    f = cart.ode_jit()
    x, u = np.array([0.1, 0.2, 0.3, 0.4]), [5.0]
    np.testing.assert_allclose(np.array(f(x, u, [0.1])), np.array(cart.ode(x, u, [0.1])), rtol=1e-14)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda s: s.simulate(np.zeros(3), [0.0], 0.05), r"state x must have shape \(4,\)"),
        (lambda s: s.simulate(np.zeros(4), [0.0, 1.0], 0.05), r"control u must have shape \(1,\)"),
        (lambda s: s.simulate([0, np.nan, 0, 0], [0.0], 0.05), "NaN or inf"),
        (lambda s: s.simulate(np.zeros(4), [np.inf], 0.05), "NaN or inf"),
        (lambda s: s.simulate(np.zeros(4), [0.0], 0.05, p=[0.1, 0.2]), r"parameters p \('mu',\)"),
        (lambda s: s.simulate(np.zeros(4), [0.0], -1.0), "dt must be a positive"),
        (
            lambda s: s.simulate(np.zeros(4), [0.0], 0.05, options=PlantOptions(viscous={"elbow": 1.0})),
            "unknown joint 'elbow'",
        ),
        (
            lambda s: s.simulate(np.zeros(4), [0.0], 0.05, options=PlantOptions(added_mass={"elbow": 1.0})),
            "unknown body/joint 'elbow'",
        ),
        (lambda s: s.frame_position("nose"), "unknown frame 'nose'"),
    ],
)


def test_bad_input_gives_clear_errors(cart, call, match):
    with pytest.raises(ValueError, match=match):
        call(cart)


def test_bad_plant_options():
    with pytest.raises(ValueError, match="unknown integration method"):
        PlantOptions(method="euler")
    with pytest.raises(ValueError, match="delay"):
        PlantOptions(delay=-0.1)


def test_unknown_system_and_parameter():
    with pytest.raises(ValueError, match="unknown system 'cart_pendlum'.*did you mean 'cart_pendulum'"):
        models.get_system("cart_pendlum")
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['friction'\]"):
        models.get_system("cart_pendulum", friction=0.1)


def test_plant_step_equals_simulate_compiled_when_nominal(cart, rng):
    """The fast step of a nominal plant is the compiled CasADi RK4 of the model (Pinocchio's ABA
    in CasADi) and equals simulate's numeric RK4 (Pinocchio's ABA in C++); a plant with a
    structural difference falls back to simulate itself."""
    from ocrl.models.codegen import compiler_available

    step = cart.plant_step(0.05)
    for _ in range(50):
        x = rng.normal(size=4) * [0.5, 3.0, 1.0, 5.0]
        u, p = rng.uniform(-150, 150, 1), rng.uniform(0.0, 0.2, 1)
        np.testing.assert_allclose(step(x, u, p), cart.simulate(x, u, 0.05, p=p), rtol=1e-12, atol=1e-12)
    if compiler_available():
        assert any(isinstance(k, tuple) and k[0] == "plant_step" for k in cart.extras)
    for options in (PlantOptions(coulomb={"pendulum": 0.3}), PlantOptions(method="RK45")):
        slow = cart.plant_step(0.05, options)
        x, u = np.array([0.1, 2.5, 0.3, -1.0]), np.array([10.0])
        np.testing.assert_array_equal(slow(x, u, cart.p0), cart.simulate(x, u, 0.05, p=cart.p0, options=options))
    with pytest.raises(ValueError, match="delayed plant needs the previous control"):
        cart.plant_step(0.05, PlantOptions(delay=0.01))
    # a step that goes non-finite is reported as simulate reports it
    with pytest.raises(FloatingPointError, match="non-finite"):
        step(np.array([0.0, 0.0, np.inf, 0.0]), np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="dt must be a positive number"):
        cart.plant_step(0.0)
