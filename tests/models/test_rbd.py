"""The CasADi twin against Pinocchio's own algorithms (rnea, crba, aba, ABA derivatives, COM)."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from ocrl import models
from ocrl.models.check import model_twin_errors, twin_errors
from ocrl.models.robots import list_example_robots, load_example_robot

TOL = 1e-9


@pytest.mark.parametrize("name", models.list_systems())
def test_twin_matches_pinocchio_on_every_system(name):
    errs = twin_errors(models.get_system(name), n_samples=25, seed=7)
    assert set(errs) == {"rnea", "crba", "aba", "aba_dq", "aba_dv", "com", "ode"}
    assert max(errs.values()) < TOL, errs


@pytest.mark.parametrize("arm", ["pd", "fixed"])
def test_twin_matches_on_leo_variants(arm):
    errs = twin_errors(models.get_system("leo_squat", arm=arm), n_samples=10, seed=3)
    assert max(errs.values()) < TOL, errs


@pytest.mark.parametrize("robot", ["double_pendulum", "ur5"])
def test_twin_matches_on_example_robot_data(robot):
    model = load_example_robot(robot)
    assert model.nv >= 2
    errs = model_twin_errors(model, n_samples=25, seed=11)
    assert max(errs.values()) < TOL, errs


def test_mass_matrix_is_symmetric_positive_definite(leo, rng):
    q = ca.SX.sym("q", leo.nq)
    M = ca.Function("M", [q], [leo.rbd.crba(q)])
    for _ in range(10):
        Mq = np.array(M(rng.uniform(-1, 1, leo.nq)))
        np.testing.assert_allclose(Mq, Mq.T, atol=1e-15)
        assert np.linalg.eigvalsh(Mq).min() > 0


def test_rnea_inverts_aba(leo, rng):
    """Independent of Pinocchio: the twin's RNEA applied to the twin's ABA gives back tau."""
    q, v, t = (ca.SX.sym(n, leo.nv) for n in "qvt")
    f = ca.Function("f", [q, v, t], [leo.rbd.rnea(q, v, leo.rbd.aba(q, v, t))])
    for _ in range(5):
        tau = rng.normal(size=leo.nv)
        out = np.array(f(rng.uniform(-1, 1, leo.nq), rng.normal(size=leo.nv), tau)).ravel()
        np.testing.assert_allclose(out, tau, atol=1e-10)


def test_unsupported_joint_is_named():
    model = pin.Model()
    model.addJoint(0, pin.JointModelRUBX(), pin.SE3.Identity(), "wheel")
    with pytest.raises(models.UnsupportedJointError, match="JointModelRUBX"):
        models.SymbolicRigidBody(model)


def test_unknown_example_robot_is_named():
    assert "double_pendulum" in list_example_robots()
    with pytest.raises(ValueError, match="unknown example-robot-data robot 'nosuchbot'"):
        load_example_robot("nosuchbot")


def test_twin_includes_armature_like_pinocchio():
    """Rotor inertia (``model.armature``, used by the walking Leo's locked joints) enters the
    twin's RNEA, CRBA and ABA as in Pinocchio's."""
    from ocrl.models.leo_walk import build_leo_walk

    s = build_leo_walk(locked=("knee_left", "ankle_right"))
    assert sorted(np.flatnonzero(s.pin_model.armature)) == [4, 8]
    errs = twin_errors(s, n_samples=8, seed=2)
    assert max(errs.values()) < TOL, errs
