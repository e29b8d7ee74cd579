"""Walking Leo: model geometry against the squat model, dynamics against Pinocchio, conservation
laws without motors and contacts, and a PD-held standing pose."""

import numpy as np
import pinocchio as pin
import pytest

from ocrl import models
from ocrl.models.contact import CompliantContact
from ocrl.models.leo_walk import (
    LEO_WALK_CONTACTS,
    WALK_URDF_PATH,
    LeoWalkParams,
    LeoWalkSimulator,
    leo_walk_urdf,
)

K_MOTOR, R = 6.33e-3 * 212.6, 4.6  # App. A.1


@pytest.fixture(scope="module")
def sim():
    return LeoWalkSimulator()


@pytest.fixture(scope="module")
def passive():
    """No motors, no ground: a free-flying passive mechanism, integrated accurately (RK4)."""
    return LeoWalkSimulator(LeoWalkParams(motors=False), contact=None, substep=0.0005, method="rk4")


def test_shipped_urdf_is_the_generated_one():
    assert WALK_URDF_PATH.read_text() == leo_walk_urdf(LeoWalkParams())
    walk = models.get_system("leo_walk")
    assert walk.nq == 10 and walk.nu == 7
    assert walk.joint_names[3:] == [
        "hip_left",
        "knee_left",
        "ankle_left",
        "hip_right",
        "knee_right",
        "ankle_right",
        "shoulder",
    ]


def test_same_bodies_and_joint_signs_as_the_squat_model(sim):
    """With a foot flat at the origin, the walking model's leg chain (hip -> knee -> ankle, inverted)
    puts the heel, toe and root point where the squat model (ankle -> knee -> hip) does, for the
    same joint angles."""
    squat = models.get_system("leo_squat")
    walk = sim.system
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, k, h = rng.uniform(-0.5, 0.5), rng.uniform(-1.5, -0.1), rng.uniform(-0.3, 1.0)
        qs = np.array([a, k, h, 0.0])
        q = np.zeros(walk.nq)
        q[2] = a + k + h  # torso pitch = foot pitch (0) + ankle + knee + hip
        q[3:6] = q[6:9] = (h, k, a)
        heel_w = np.asarray(walk.frame_position("heel_left")(q)).ravel()
        for frame in ("toe", "root"):
            ps = np.asarray(squat.frame_position(frame)(qs)).ravel()  # squat: heel at the origin
            pw = np.asarray(walk.frame_position(frame if frame == "root" else "toe_left")(q)).ravel() - heel_w
            np.testing.assert_allclose(pw, ps, atol=1e-12)
        # and the foot is level
        toe_w = np.asarray(walk.frame_position("toe_left")(q)).ravel()
        assert toe_w[2] == pytest.approx(heel_w[2], abs=1e-12)
    # single legs: the squat model's doubled masses halved
    mw = {walk.pin_model.names[i]: walk.pin_model.inertias[i].mass for i in range(1, walk.pin_model.njoints)}
    assert mw["knee_left"] == pytest.approx(0.13691) and mw["hip_left"] == pytest.approx(0.19978)
    assert mw["base_pitch"] == pytest.approx(1.260, abs=1e-3)  # Table A.1 torso + boom


def test_contact_dynamics_match_pinocchio(sim):
    """The ODE with contact equals Pinocchio's ABA with the contact forces mapped through
    Pinocchio's frame Jacobians, at random states with the feet in the ground."""
    s = sim.system
    model, data = s.pin_model, s.pin_model.createData()
    rng = np.random.default_rng(1)
    tau_c_fun = sim.contact_torque()
    for _ in range(5):
        x = sim.standing_state(hip=rng.uniform(0, 0.6), knee=rng.uniform(-1.0, -0.2))
        x[1] -= rng.uniform(0.001, 0.003)  # pressed into the ground
        x[10:] = rng.normal(0, 0.05, s.nv)
        q, v = x[: s.nq], x[s.nq :]
        u = rng.uniform(-5, 5, s.nu)
        _, F = tau_c_fun(q, v)
        F = np.asarray(F)
        assert np.all(F[1] >= 0) and F[1].min() > 0  # all four points pushed
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        tau_c = np.zeros(s.nv)
        for i, name in enumerate(LEO_WALK_CONTACTS):
            J = pin.getFrameJacobian(model, data, model.getFrameId(name), pin.LOCAL_WORLD_ALIGNED)[:3]
            tau_c += J.T @ np.array([F[0, i], 0.0, F[1, i]])
        w = v[3:]
        tau = np.concatenate([np.zeros(3), K_MOTOR * (u - K_MOTOR * w) / R])
        a_pin = pin.aba(model, data, q, v, tau + tau_c)
        xdot, power, torque = sim.ode(x, u, s.p0)
        np.testing.assert_allclose(np.asarray(xdot).ravel()[s.nq :], a_pin, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(np.asarray(power).ravel(), u * (u - K_MOTOR * w) / R, rtol=1e-12)


def _free_flight(sim, T=1.0):
    rng = np.random.default_rng(2)
    x = sim.standing_state()
    x[1] = 1.0
    x[10:] = rng.normal(0, 2.0, sim.system.nv)
    xs = [x]
    for _ in range(int(round(T / sim.dt))):
        x, _ = sim.step(x, np.zeros(sim.system.nu))
        xs.append(x)
    return np.array(xs)


def test_energy_and_momentum_without_motors_friction_and_contacts(passive):
    """Free flight of the passive robot: mechanical energy (Pinocchio's) is conserved, the centre
    of mass moves on the ballistic parabola (horizontal velocity constant, vertical -g).
    The default (first-order) integrator is checked for convergence below."""
    sim = passive
    s = sim.system
    xs = _free_flight(sim)
    E = np.array([s.energy(x) for x in xs])
    assert np.abs(E - E[0]).max() < 1e-7 * abs(E[0])
    model, data = s.pin_model, s.pin_model.createData()
    com, vcom = [], []
    for x in xs:
        pin.centerOfMass(model, data, x[: s.nq], x[s.nq :])
        com.append(data.com[0].copy())
        vcom.append(data.vcom[0].copy())
    t = np.arange(len(xs)) * sim.dt
    com, vcom = np.array(com), np.array(vcom)
    np.testing.assert_allclose(vcom[:, 0], vcom[0, 0], atol=1e-7)
    np.testing.assert_allclose(vcom[:, 2], vcom[0, 2] - 9.81 * t, atol=1e-7)
    np.testing.assert_allclose(com[:, 2], com[0, 2] + vcom[0, 2] * t - 0.5 * 9.81 * t**2, atol=1e-7)


def test_semi_implicit_energy_error_shrinks_with_the_step():
    """The default integrator is first order: quartering the step cuts the energy error."""
    errs = []
    for sub in (0.001, 0.00025):
        sim = LeoWalkSimulator(LeoWalkParams(motors=False), contact=None, substep=sub)
        xs = _free_flight(sim, T=0.6)
        E = np.array([sim.system.energy(x) for x in xs])
        errs.append(np.abs(E - E[0]).max())
    assert errs[1] < 0.5 * errs[0]


def test_standing_with_pd_voltages_is_stable(sim):
    """From a perturbed standing pose, a joint PD (voltage = 60 V/rad x error) brings Leo to rest
    on both feet; each joint's static error is its load torque over the loop's stiffness
    60 V/rad x K / R (the motor's stall torque per volt)."""
    kp = 60.0
    x = sim.standing_state(hip=0.3, knee=-0.6)
    q_ref = x[3:10].copy()
    rng = np.random.default_rng(3)
    x[3:10] += rng.normal(0, 0.03, 7)
    x[13:20] += rng.normal(0, 0.3, 7)
    x[1] += 0.005  # dropped from 5 mm
    for _ in range(int(6.0 / sim.dt)):
        x, info = sim.step(x, kp * (q_ref - x[3:10]))
    assert np.abs(x[10:]).max() < 2e-2
    assert abs(x[2]) < 0.05  # torso upright
    assert abs(x[0]) < 0.01  # feet did not slide away
    z = sim.contact_points(x[:10])[:, 1]
    assert np.all(z < 0) and np.all(z > -1e-3)  # all four points loaded, sub-millimetre penetration
    np.testing.assert_allclose(x[3:10] - q_ref, -info["torque"] / (kp * K_MOTOR / R), atol=2e-3)
    # the robot's weight is carried by the contact: total normal force = m g
    _, F = sim.contact_torque()(x[:10], x[10:])
    mass = sum(i.mass for i in sim.system.pin_model.inertias)
    assert float(np.sum(np.asarray(F)[1])) == pytest.approx(mass * 9.81, rel=0.02)


def test_bad_input_is_named(sim):
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros(5), np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        sim.step(np.full(20, np.nan), np.zeros(7))
    with pytest.raises(ValueError, match="method"):
        LeoWalkSimulator(method="euler")
    with pytest.raises(ValueError, match="slip_velocity"):
        CompliantContact(slip_velocity=0.0)
    with pytest.raises(ValueError, match="torso_mass_scale"):
        LeoWalkParams(torso_mass_scale=-1)


# ---------------------------------------------------------------------- the gymnasium environment


@pytest.fixture(scope="module")
def walk_env():
    from ocrl.learning.envs.leo_walk import LeoWalkEnv

    return LeoWalkEnv(state="symmetric", seed=0, simulator=LeoWalkSimulator(dt=0.03))


def test_env_passes_the_gymnasium_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import ocrl.learning  # noqa: F401 - registers the environments

    env = gym.make("ocrl/LeoWalk-v0", state="full").unwrapped
    check_env(env, skip_render_check=True)


def test_env_reward_is_the_sum_of_its_terms(walk_env):
    """+300 per metre of hip travel, -1.5 per step, -2 per joule of positive electrical work, -75 on a fall."""
    env = walk_env
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    fell = False
    for _ in range(200):
        x_prev = env.x.copy()
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        expected = 300 * (info["x"][0] - x_prev[0]) - 1.5 - 2 * info["work"].sum() - (75 if term else 0)
        assert r == pytest.approx(expected, abs=1e-9)
        assert np.all(info["work"] >= 0)
        if term:
            fell = True
            assert info["fell"] and env.fallen()
            break
        assert not env.fallen(info["x"])
    assert fell  # random voltages make Leo fall within 6 s


def test_ch2_reward_pays_the_swing_ankle_lead():
    """The authors' Ch. 2 reward: 300 per metre of swing-ankle lead gained (continuous over a leg
    swap), -1 per step, -3 per joule of the hips' and knees' work, -125 on a fall."""
    from ocrl.learning.envs.leo_walk import LeoWalkEnv

    env = LeoWalkEnv(state="symmetric", reward="ch2", seed=0, simulator=LeoWalkSimulator(dt=0.03))
    env.reset(seed=3)
    rng = np.random.default_rng(5)
    swaps = 0
    for _ in range(300):
        lead0 = env.swing_lead()
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        if info["swapped"]:
            swaps += 1
            lead1 = -env.swing_lead()  # the lead in the old stance assignment
        else:
            lead1 = env.swing_lead()
        work = info["work"][[0, 1, 3, 4]].sum()
        assert r == pytest.approx(300 * (lead1 - lead0) - 1 - 3 * work - (125 if term else 0), abs=1e-9)
        if term or trunc:
            env.reset()
    assert swaps > 0


def test_symmetric_observation_follows_the_stance_leg(walk_env):
    """The symmetric state lists the stance leg first; with the legs' states exchanged and the
    stance leg flipped, it is the same vector."""
    env = walk_env
    env.reset(seed=2)
    x = env.x.copy()
    x[3:6], x[6:9] = np.array([0.1, -0.2, 0.3]), np.array([0.5, -0.9, 0.0])
    x[13:16], x[16:19] = np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0])
    env.x, env.stance = x, "left"
    left = env._obs()
    xs = x.copy()
    xs[3:6], xs[6:9], xs[13:16], xs[16:19] = x[6:9], x[3:6], x[16:19], x[13:16]
    env.x, env.stance = xs, "right"
    np.testing.assert_allclose(env._obs(), left)
    np.testing.assert_allclose(left[:5], [x[2], 0.1, 0.5, -0.2, -0.9])
    # the action goes to (stance hip, swing hip, swing knee) of the current stance leg
    u = env._voltages(np.array([0.5, -0.5, 1.0]))
    assert (u[3], u[0], u[1]) == pytest.approx((0.5 * 10.7, -0.5 * 10.7, 10.7))


def test_env_rejects_bad_actions_and_options(walk_env):
    from ocrl.learning.envs.leo_walk import LeoWalkEnv

    walk_env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        walk_env.step(np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        walk_env.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="state"):
        LeoWalkEnv(state="reduced")
