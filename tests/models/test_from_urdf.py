"""``from_urdf``: the System's ode and plant against Pinocchio itself, parameters against models
modified through Pinocchio's own API, and the errors a user meets."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ocrl.models import System, UnsupportedJointError, from_urdf, load_example_robot
from ocrl.models.robots import _ALIASES, example_robot_data_dir


def _aba_xdot(model, x, tau):
    nq = model.nq
    return np.concatenate([x[nq:], pin.aba(model, model.createData(), x[:nq], x[nq:], tau)])


def _ode(s: System, x, u, p) -> np.ndarray:
    return np.asarray(s.ode(x, u, p)).ravel()


def test_the_acrobots_ode_is_pinocchios_aba_with_the_urdfs_damping_and_its_plant_needs_no_casadi():
    s = from_urdf("double_pendulum", actuated=["joint2"], u_max=[5.0])
    ref = load_example_robot("double_pendulum")
    assert s.nu == 1 and s.control_names == ("tau_joint2",) and s.np == 0
    assert np.all(s.u_max == 5.0) and np.all(s.u_min == -5.0)
    # example-robot-data writes lower = upper = 0: no position limit, not a bound at 0
    assert np.all(np.isinf(s.x_min)) and np.all(np.isinf(s.x_max))
    rng = np.random.default_rng(0)
    for _ in range(25):
        x, u = rng.normal(0, 2, 4), rng.normal(0, 3, 1)
        tau = -ref.damping * x[2:] + np.array([0.0, u[0]])  # URDF damping 0.05 on both joints
        expected = _aba_xdot(ref, x, tau)
        assert np.allclose(_ode(s, x, u, s.p0), expected, rtol=1e-9, atol=1e-9)
        assert np.allclose(s.plant_rhs()(x, u, s.p0), expected, rtol=1e-12, atol=1e-12)
    s.simulate(np.zeros(4), [1.0], 0.05)
    fresh = from_urdf("double_pendulum", actuated=["joint2"], u_max=5.0)
    fresh.simulate(np.array([0.1, 0.0, 0.0, 0.0]), [1.0], 0.05)
    assert "ode" not in fresh.__dict__  # the plant ran without building the CasADi model


def test_damping_payload_and_link_mass_parameters_match_pinocchio_models_changed_by_hand():
    s = from_urdf("ur5", params=["damping:elbow_joint", "payload", "mass:wrist_2_link"], payload=0.0)
    ref = load_example_robot("ur5")
    assert s.param_names == ("damping:elbow_joint", "payload", "mass:wrist_2_link")
    jw2 = ref.getJointId("wrist_2_joint")
    assert np.allclose(s.p0, [0.0, 0.0, ref.inertias[jw2].mass])
    assert np.allclose(s.u_max, ref.effortLimit) and np.allclose(s.x_min[:6], ref.lowerPositionLimit)
    # the same changes made through Pinocchio's API
    p = np.array([0.7, 1.5, 2.0])
    mod = ref.copy()
    tool = ref.frames[ref.getFrameId("tool0")]
    mod.inertias[tool.parentJoint] = mod.inertias[tool.parentJoint] + pin.Inertia(
        p[1], np.array(tool.placement.translation), np.zeros((3, 3)))
    I0 = ref.inertias[jw2]
    mod.inertias[jw2] = pin.Inertia(p[2], np.array(I0.lever), np.array(I0.inertia) * p[2] / I0.mass)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x, u = rng.normal(0, 1, 12), rng.normal(0, 5, 6)
        tau = u.copy()
        tau[ref.joints[ref.getJointId("elbow_joint")].idx_v] -= p[0] * x[6 + 2]
        expected = _aba_xdot(mod, x, tau)
        assert np.allclose(_ode(s, x, u, p), expected, rtol=1e-9, atol=1e-9)
        assert np.allclose(s.plant_rhs()(x, u, p), expected, rtol=1e-9, atol=1e-9)
        # and the nominal values give the unchanged robot
        assert np.allclose(_ode(s, x, u, s.p0), _aba_xdot(ref, x, u), rtol=1e-9, atol=1e-9)
    # a payload adds its weight: the gravity torques at rest differ by the payload's own
    q = rng.normal(0, 1, 6)
    x = np.concatenate([q, np.zeros(6)])
    g0, g1 = (pin.computeGeneralizedGravity(m, m.createData(), q) for m in (ref, mod))
    a0 = _ode(s, x, g0, [0.0, 0.0, I0.mass])[6:]
    assert np.allclose(a0, 0, atol=1e-9)  # nominal gravity compensation holds it
    assert not np.allclose(_ode(s, x, g0, p)[6:], 0, atol=1e-3)
    assert np.allclose(_ode(s, x, g1, p)[6:], 0, atol=1e-9)  # the changed robot's gravity torques hold it


def test_sources_are_urdf_files_pinocchio_models_and_robot_names(tmp_path):
    path = example_robot_data_dir() / _ALIASES["double_pendulum"]
    a = from_urdf(path, u_max=2.0)
    b = from_urdf(pin.buildModelFromUrdf(str(path)), u_max=2.0, name="dp")
    assert a.name == "double_pendulum" and b.name == "dp" and a.nu == b.nu == 2
    with pytest.raises(ValueError, match="neither a URDF file nor an example-robot-data robot"):
        from_urdf("no_such_robot", u_max=1.0)
    with pytest.raises(ValueError, match="does not exist"):
        from_urdf(tmp_path / "missing.urdf", u_max=1.0)
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint")
    with pytest.raises(ValueError, match="could not parse URDF"):
        from_urdf(bad, u_max=1.0)
    with pytest.raises(TypeError, match="source must be"):
        from_urdf(3.0)


def test_errors_name_the_joint_the_link_or_the_parameter():
    with pytest.raises(ValueError, match=r"\['joint1', 'joint2'\] have no effort limit.*pass u_max"):
        from_urdf("double_pendulum")
    with pytest.raises(ValueError, match="unknown actuated joint 'joint3'"):
        from_urdf("double_pendulum", actuated=["joint3"], u_max=1.0)
    with pytest.raises(ValueError, match="u_max needs 1 or 2 entries"):
        from_urdf("double_pendulum", u_max=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="unknown parameter 'stiffness'"):
        from_urdf("double_pendulum", u_max=1.0, params=["stiffness"])
    with pytest.raises(ValueError, match="unknown link 'link9'"):
        from_urdf("double_pendulum", u_max=1.0, params=["mass:link9"])
    with pytest.raises(ValueError, match="unknown joint 'jointX'"):
        from_urdf("double_pendulum", u_max=1.0, params=["damping:jointX"])
    with pytest.raises(ValueError, match="needs 'payload' in params"):
        from_urdf("double_pendulum", u_max=1.0, payload=0.3)
    path = example_robot_data_dir() / _ALIASES["double_pendulum"]
    floating = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    with pytest.raises(UnsupportedJointError, match="joint 'root_joint'"):
        from_urdf(floating, u_max=1.0)


def test_parameters_declare_their_physical_bounds_and_a_mass_stays_positive():
    """damping >= 0 and payload >= 0; ``mass:<link>`` is the mass of the body that carries the link
    (UR5's ee_link is fixed to wrist_3's body: that body's merged mass), whose whole inertia scales
    with it, so at zero the dynamics are undefined (NaN): its bound is a positive floor."""
    from ocrl.models.urdf_system import MASS_FLOOR

    s = from_urdf("ur5", params=["damping:elbow_joint", "payload", "mass:ee_link"], payload=0.5)
    ref = load_example_robot("ur5")
    m_body = ref.inertias[ref.getJointId("wrist_3_joint")].mass
    assert s.p0.tolist() == pytest.approx([0.0, 0.5, m_body])
    assert s.p_min.tolist() == pytest.approx([0.0, 0.0, MASS_FLOOR * m_body]) and 0 < MASS_FLOOR < 1
    assert np.all(np.isinf(s.p_max))
    assert s.param_bounds(["mass:ee_link"]) == {"mass:ee_link": (pytest.approx(MASS_FLOOR * m_body), np.inf)}
    x, u = np.r_[np.full(6, 0.3), np.full(6, 0.1)], np.zeros(6)
    at_floor = _ode(s, x, u, [0.0, 0.0, MASS_FLOOR * m_body])
    assert np.all(np.isfinite(at_floor))
    assert not np.all(np.isfinite(_ode(s, x, u, [0.0, 0.0, 0.0])))  # why the floor is > 0
    with pytest.raises(ValueError, match="payload must be a finite mass >= 0"):
        from_urdf("ur5", params=["payload"], payload=-1.0)
