"""Squatting Leo: the shipped URDF, Table A.1, geometry, motor model and passivity."""

import numpy as np
import pinocchio as pin
import pytest

from ocrl import models
from ocrl.models.leo_squat import URDF_PATH, LeoSquatParams, leo_squat_urdf

KT, KG, R = 6.33e-3, 212.6, 4.6  # App. A.1


def test_shipped_urdf_is_the_generated_one_and_loads_standalone():
    assert URDF_PATH.read_text() == leo_squat_urdf(LeoSquatParams())
    model = pin.buildModelFromUrdf(str(URDF_PATH))
    assert [model.names[i] for i in range(1, model.njoints)] == ["ankle", "knee", "hip", "shoulder"]


def test_table_a1_torso_plus_boom(leo):
    """Table A.1 'torso + boom': m 1.260 kg, J 8.71 g m^2, y_c 97 mm, x_c 0 mm (w.r.t. the hip)."""
    inertia = leo.pin_model.inertias[leo.pin_model.getJointId("hip")]
    assert inertia.mass == pytest.approx(1.260, abs=1e-3)
    assert inertia.inertia[1, 1] == pytest.approx(8.71e-3, rel=0.01)
    assert inertia.lever[2] == pytest.approx(0.097, abs=1e-3)
    assert abs(inertia.lever[0]) < 3e-3


def test_leg_masses_are_doubled_and_arm_is_single(leo):
    m = {leo.pin_model.names[i]: leo.pin_model.inertias[i].mass for i in range(1, leo.pin_model.njoints)}
    assert m["ankle"] == pytest.approx(2 * 0.13691)  # shank
    assert m["knee"] == pytest.approx(2 * 0.19978)  # thigh
    assert m["shoulder"] == pytest.approx(0.095)


def test_geometry_heel_toe_and_stretched_height(leo):
    q0 = np.zeros(leo.nq)
    np.testing.assert_allclose(np.array(leo.frame_position("heel")(q0)).ravel(), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.array(leo.frame_position("toe")(q0)).ravel(), [0.081, 0, 0], atol=1e-12)
    height = np.array(leo.frame_position("root")(q0)).ravel()[2]
    assert height == pytest.approx(0.04859 + 0.1085 + 0.116 + 0.24155 / 2, abs=1e-9)
    # and the symbolic kinematics agree with Pinocchio's
    data = leo.pin_model.createData()
    q = np.array([0.4, -0.9, 0.7, 0.2])
    pin.framesForwardKinematics(leo.pin_model, data, q)
    for f in ("heel", "toe", "root"):
        np.testing.assert_allclose(
            np.array(leo.frame_position(f)(q)).ravel(), data.oMf[leo.pin_model.getFrameId(f)].translation, atol=1e-12
        )


def test_squat_setpoints_are_reachable_and_holdable_within_10V(leo):
    """Poses at both setpoint heights exist, and gravity can be held there with |U| <= 10 V."""
    hfun = leo.frame_position("root")
    for h_bar in (0.28, 0.35):
        # a squat family: knee bent by -2a, ankle +a, hip +a (torso upright); find a by bisection.
        lo, hi = 0.0, 1.2
        for _ in range(60):
            a = 0.5 * (lo + hi)
            h = float(hfun([a, -2 * a, a, 0.0])[2])
            lo, hi = (a, hi) if h > h_bar else (lo, a)
        q = np.array([a, -2 * a, a, 0.0])
        assert float(hfun(q)[2]) == pytest.approx(h_bar, abs=1e-6)
        g = pin.computeGeneralizedGravity(leo.pin_model, leo.pin_model.createData(), q)
        u_hold = g / (np.array([2, 2, 2, 1]) * KT * KG / R)
        assert np.max(np.abs(u_hold)) < 10.0
        xdot = np.array(leo.ode(np.concatenate([q, np.zeros(4)]), u_hold, leo.p0)).ravel()
        np.testing.assert_allclose(xdot, 0, atol=1e-10)


def test_motor_model_of_appendix_a1(leo, rng):
    for _ in range(5):
        q, v, u = rng.uniform(-0.5, 0.5, 4), rng.normal(size=4), rng.uniform(-10, 10, 4)
        n = np.array([2, 2, 2, 1])
        tau = n * KT * KG * (u - KT * KG * v) / R
        ref = pin.aba(leo.pin_model, leo.pin_model.createData(), q, v, tau)
        np.testing.assert_allclose(np.array(leo.ode(np.concatenate([q, v]), u, [0.0])).ravel()[4:], ref, rtol=1e-12)


def test_passive_robot_loses_energy_through_back_emf(leo):
    x = np.array([0.3, -0.6, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    energies = [leo.energy(x)]
    for _ in range(30):
        x = leo.simulate(x, np.zeros(4), 0.0333)
        energies.append(leo.energy(x))
    assert np.all(np.diff(energies) < 1e-9)
    assert energies[-1] < energies[0] - 0.05


def test_coulomb_friction_plant_option(leo, rng):
    """Realistic plant of Ch. 4.5.1: -0.2 tanh(2000 phid) in all joints, i.e. M^-1 tau_fr more acceleration."""
    rhs_fr = leo.plant_rhs(models.PlantOptions(coulomb=0.2))
    rhs = leo.plant_rhs()
    data = leo.pin_model.createData()
    for _ in range(5):
        x, u = np.concatenate([rng.uniform(-0.5, 0.5, 4), rng.normal(size=4) * 0.01]), rng.uniform(-10, 10, 4)
        Minv = pin.computeMinverse(leo.pin_model, data, x[:4])
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        expected = Minv @ (-0.2 * np.tanh(2000 * x[4:]))
        np.testing.assert_allclose(rhs_fr(x, u, leo.p0)[4:] - rhs(x, u, leo.p0)[4:], expected, rtol=1e-9, atol=1e-9)


def test_power_balance_with_coulomb_friction(leo):
    """dE/dt = sum(tau_nc * phid): energy lost equals the work of back-EMF and friction (stiff, LSODA)."""
    opts = models.PlantOptions(coulomb=0.2, method="LSODA", rtol=1e-10, atol=1e-12)
    n = np.array([2, 2, 2, 1])
    x = np.array([0.3, -0.6, 0.3, 0.0, 1.0, -1.0, 1.0, 0.5])
    e0, work, dt = leo.energy(x), 0.0, 2e-4

    def power(x):
        v = x[4:]
        return float(np.sum((-n * (KT * KG) ** 2 / R * v - 0.2 * np.tanh(2000 * v)) * v))

    for _ in range(100):
        xn = leo.simulate(x, np.zeros(4), dt, options=opts)
        work += 0.5 * dt * (power(x) + power(xn))
        x = xn
    assert work < -0.005  # the balance below is not trivially 0 = 0
    assert leo.energy(x) - e0 == pytest.approx(work, rel=1e-3)


def test_arm_modes():
    pd = models.get_system("leo_squat", arm="pd")
    assert pd.nu == 3 and pd.nx == 8 and pd.control_names == ("U_ankle", "U_knee", "U_hip")
    x = np.array([0.3, -0.6, 0.3, 0.4, 0, 0, 0, 0])
    # the PD drives the shoulder back towards its reference (0)
    for _ in range(30):
        x = pd.simulate(
            x,
            pd.check_control(
                pin.computeGeneralizedGravity(pd.pin_model, pd.pin_model.createData(), x[:4])[:3] / (2 * KT * KG / R)
            ),
            0.0333,
        )
    assert abs(x[3]) < 0.4
    fixed = models.get_system("leo_squat", arm="fixed")
    assert fixed.nx == 6 and fixed.nu == 3
    with pytest.raises(ValueError, match="arm must be"):
        models.get_system("leo_squat", arm="waving")
