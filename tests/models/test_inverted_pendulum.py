"""Inverted pendulum of Ch. 5: motor model, torque bound, and the heavier 'true' pendulum."""

import numpy as np
import pytest

from ocrl import models


def closed_form(x, u, b, m=0.055, l=0.042, J=1.91e-4, K=0.0536, R=9.5, g=9.81):
    phi, phid = x
    return np.array([phid, (m * g * l * np.sin(phi) - b * phid - K**2 / R * phid + K / R * u) / J])


def test_ode_matches_closed_form(pendulum, rng):
    assert pendulum.state_names == ("phi", "phid") and pendulum.u_max.tolist() == [3.0]
    for _ in range(20):
        x, u = np.array([rng.uniform(-4, 4), rng.normal() * 10]), rng.uniform(-3, 3)
        np.testing.assert_allclose(
            np.array(pendulum.ode(x, [u], pendulum.p0)).ravel(), closed_form(x, u, 3e-6), rtol=1e-12
        )


def test_voltage_bound_prevents_a_direct_swing_up(pendulum):
    """The thesis's reason for |u| <= 3 V: the motor torque is below the gravity torque."""
    par = pendulum.params
    assert par.motor_k / par.motor_r * par.u_max < par.mass * par.g * par.length
    # Hence, from hanging, full voltage held for 2 s does not bring the pendulum up.
    x = np.array([np.pi, 0.0])
    best = np.pi
    for _ in range(40):
        x = pendulum.simulate(x, [3.0], 0.05)
        best = min(best, abs(np.angle(np.exp(1j * x[0]))))
    assert best > 1.0


def test_true_pendulum_as_added_mass_equals_a_heavier_model(pendulum, rng):
    dm, l, J = 0.035, 0.042, 1.91e-4
    heavy = models.get_system("inverted_pendulum", mass=0.090, inertia=J + dm * l**2)
    opts = models.PlantOptions(added_mass={"pendulum": dm})
    for _ in range(5):
        x, u = np.array([rng.uniform(-3, 3), rng.normal()]), [rng.uniform(-3, 3)]
        np.testing.assert_allclose(
            pendulum.simulate(x, u, 0.05, options=opts), heavy.simulate(x, u, 0.05), rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(
            np.array(heavy.ode(x, u, heavy.p0)).ravel(),
            closed_form(x, u[0], 3e-6, m=0.090, J=J + dm * l**2),
            rtol=1e-12,
        )


def test_inconsistent_inertia_is_rejected():
    with pytest.raises(ValueError, match="inertia"):
        models.get_system("inverted_pendulum", inertia=1e-5)
