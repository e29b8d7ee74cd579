"""Leo squatting (Ch. 4.5): cost and poses against Pinocchio, RTI with path constraints against
IPOPT, and the NMPC closed loops on the ideal and the Coulomb plant (Table 4.1's motivation)."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from ocrl.ocp.problem import OCP
from ocrl.ocp.problems.squat import (
    LEO_SQUAT,
    rest_pose,
    squat_functions,
    squat_ocp,
    squat_system,
)

KT, KG, R = 6.33e-3, 212.6, 4.6  # App. A.1


@pytest.fixture(scope="module")
def leo_pd():
    return squat_system()


def _pin_quantities(system, q):
    model = system.pin_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    root = data.oMf[model.getFrameId("root")].translation
    heel = data.oMf[model.getFrameId("heel")].translation
    toe = data.oMf[model.getFrameId("toe")].translation
    com = pin.centerOfMass(model, data, q)
    return root[2], com[0], heel[0], toe[0]


def test_squat_cost_is_the_weighted_least_squares_of_pinocchio_quantities(leo_pd, rng):
    fn = squat_functions(leo_pd)
    for _ in range(5):
        q = rng.uniform([-0.5, -2.0, 0.0, -0.5], [1.0, -0.2, 2.0, 0.5])
        v = rng.normal(size=4)
        h_bar = rng.choice(LEO_SQUAT.setpoints)
        height, com_x, heel_x, toe_x = _pin_quantities(leo_pd, q)
        pose = q[0] + q[1] + q[2]
        expected = (
            (0.05 * (height - h_bar)) ** 2
            + (0.10 * (com_x - 0.5 * (heel_x + toe_x))) ** 2
            + (0.05 * (pose - 0.3)) ** 2
            + 0.003**2 * float(v[:3] @ v[:3])  # the shoulder's rate is not penalised
        )
        x = np.concatenate([q, v])
        assert float(fn["L"](x, np.zeros(3), h_bar)) == pytest.approx(expected, rel=1e-12)
        np.testing.assert_allclose(np.array(fn["support"](q)).ravel(), [toe_x - com_x, com_x - heel_x], atol=1e-14)


@pytest.mark.parametrize("height", [0.28, 0.35])
def test_rest_pose_is_an_equilibrium_at_the_setpoint_held_by_the_motors(leo_pd, height):
    x, u = rest_pose(height, leo_pd)
    q = x[:4]
    root_z, com_x, heel_x, toe_x = _pin_quantities(leo_pd, q)
    assert root_z == pytest.approx(height, abs=1e-8)
    assert heel_x <= com_x <= toe_x
    assert np.all(np.abs(u) <= 10.0)
    # gravity torques (Pinocchio) = the motors' stall torques of App. A.1 (two motors per leg
    # joint) and, at the shoulder, its PD voltage through one motor
    g = pin.computeGeneralizedGravity(leo_pd.pin_model, leo_pd.pin_model.createData(), q)
    par = leo_pd.params
    u_arm = par.arm_kp * (par.arm_ref - q[3])
    tau = np.concatenate([2 * KT * KG * u / R, [KT * KG * u_arm / R]])
    np.testing.assert_allclose(tau, g, atol=1e-7)
    # and the static terms of the cost are at their optimum on the pose family: pose = 0.3, x_c centred
    assert q[0] + q[1] + q[2] == pytest.approx(0.3, abs=1e-5)
    assert com_x == pytest.approx(0.5 * (heel_x + toe_x), abs=1e-5)


def test_plant_variants_hip_springs_delay_and_names(leo_pd):
    """``+springs`` is App. B.2's K_hip = 3.5 N m/rad unloaded at the upper setpoint's hip angle:
    from the upper rest pose the robot stays put as on the plain plant; from the lower one the
    spring pulls the hip back, by the acceleration M^-1 tau_spring that Pinocchio gives."""
    from ocrl.learning.envs.leo_squat import CONTROL_DELAY, HIP_SPRING, squat_plant
    from ocrl.models.plant import PlantOptions

    opts = squat_plant("coulomb+springs+delay")
    hip_up = rest_pose(0.35, leo_pd)[0][2]
    assert opts.spring == (("hip", HIP_SPRING, hip_up),) and opts.delay == CONTROL_DELAY == 0.013
    assert opts.coulomb == (("*", 0.2),)
    plain_rhs, sprung_rhs = leo_pd.plant_rhs(PlantOptions()), leo_pd.plant_rhs(squat_plant("ideal+springs"))
    for h, loaded in ((0.35, False), (0.28, True)):
        x, u = rest_pose(h, leo_pd)
        extra = np.asarray(sprung_rhs(x, u, leo_pd.p0)) - np.asarray(plain_rhs(x, u, leo_pd.p0))
        tau = np.zeros(4)
        tau[2] = -HIP_SPRING * (x[2] - hip_up)
        M = pin.crba(leo_pd.pin_model, leo_pd.pin_model.createData(), x[:4])
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(extra[4:], np.linalg.solve(M, tau), rtol=1e-9, atol=1e-12)
        assert np.any(np.abs(extra) > 1e-3) == loaded
    for bad, msg in (("coulomb+ice", "unknown plant variant"), ("ideal+thermal", "coulomb\\+thermal")):
        with pytest.raises(ValueError, match=msg):
            squat_plant(bad)


def test_coulomb_plant_is_integrated_accurately_where_friction_is_stiff(leo_pd):
    """Near rest ``0.2 tanh(2000 phid)`` is stiff: the plant's integrator must agree with a second
    stiff solver (LSODA, tighter tolerances) where fixed-step RK4 at 1 ms chatters."""
    from dataclasses import replace

    from ocrl.learning.envs.leo_squat import squat_plant

    x, u = rest_pose(0.30, leo_pd)
    u = u + np.array([0.1, -0.1, 0.05])  # a small push that friction holds
    opts = squat_plant("coulomb")
    ref_opts = replace(opts, method="LSODA", rtol=1e-9, atol=1e-12)
    rk4 = replace(opts, method="rk4")
    xs, xr, xk = x.copy(), x.copy(), x.copy()
    for _ in range(15):  # 0.5 s
        xs = leo_pd.simulate(xs, u, LEO_SQUAT.dt, options=opts)
        xr = leo_pd.simulate(xr, u, LEO_SQUAT.dt, options=ref_opts)
        xk = leo_pd.simulate(xk, u, LEO_SQUAT.dt, options=rk4)
    np.testing.assert_allclose(xs, xr, atol=1e-6)
    assert np.abs(xr[4:7]).max() < 1e-3  # held by friction: the rates stay below 1 mrad/s
    assert np.abs(xk[4:7] - xr[4:7]).max() > 1e-3  # RK4 does not hold it
    # in motion (a push friction does not hold) the first-order scheme stays within 1e-3 rad
    u2 = u + np.array([1.4, -1.9, 0.95])
    xs, xr = x.copy(), x.copy()
    for _ in range(15):
        xs = leo_pd.simulate(xs, u2, LEO_SQUAT.dt, options=opts)
        xr = leo_pd.simulate(xr, u2, LEO_SQUAT.dt, options=ref_opts)
    assert np.abs(xr[:3] - x[:3]).max() > 0.05  # it did move
    np.testing.assert_allclose(xs[:4], xr[:4], atol=1e-3)


def test_motor_heating_warms_by_copper_losses_and_scales_the_coulomb_friction(leo_pd):
    """``+thermal``: held still at the upper setpoint (rest voltage U, no back-EMF) each leg motor
    tends to T_amb + R_th U^2 / R with the time constant tau_th (closed form of the first-order
    model); the friction then acts as a plain Coulomb plant with c (1 + alpha (T - t_ref))."""
    from dataclasses import replace

    from ocrl.learning.envs.leo_squat import SquatEpisode, squat_plant
    from ocrl.models.heating import MotorHeating
    from ocrl.models.plant import PlantOptions

    assert SquatEpisode(leo_pd, "coulomb+thermal").heating == MotorHeating()
    heat = MotorHeating(tau_th=1.0)  # fast, so that 3 s show the exponential approach
    # on a frictionless plant the rest pose is held exactly (with the smoothed Coulomb friction
    # the fixed-step integration chatters at ~0.01 rad/s near rest)
    ep = SquatEpisode(leo_pd, PlantOptions(), heating=heat)
    assert np.all(ep.temperature == heat.t_ambient)
    x, u = rest_pose(0.35, leo_pd)
    ep.reset("upper")
    ep.x = x.copy()
    n = 90  # 3 s
    for _ in range(n):
        ep.step(u)  # held at rest: the copper losses of the stall current only
    t = n * LEO_SQUAT.dt
    t_eq = heat.t_ambient + heat.r_th * u**2 / R
    expected = t_eq + (heat.t_ambient - t_eq) * np.exp(-t / heat.tau_th)
    np.testing.assert_allclose(ep.temperature, expected, rtol=1e-9)
    np.testing.assert_allclose(ep.x, x, atol=1e-9)
    assert np.all(ep.temperature - heat.t_ambient > 0.9 * (t_eq - heat.t_ambient))
    assert np.all(ep.temperature > heat.t_ambient)
    # at 75 degC the leg joints' friction is 0.2 * 1.5 = 0.3 N m: the same step as a plain plant
    ep = SquatEpisode(leo_pd, "coulomb+thermal", heating=heat)
    ep.reset("lower", temperature=75.0)
    x0 = ep.x.copy()
    out = ep.step(np.array([1.0, -2.0, 0.5]))
    plain = replace(squat_plant("coulomb"), coulomb={"ankle": 0.3, "knee": 0.3, "hip": 0.3, "shoulder": 0.2})
    ref = leo_pd.simulate(x0, np.array([1.0, -2.0, 0.5]), LEO_SQUAT.dt, options=plain)
    np.testing.assert_allclose(out["x"], ref, atol=1e-12)
    before = ep.temperature.copy()
    ep.reset("upper")  # temperatures persist over resets
    np.testing.assert_array_equal(ep.temperature, before)
    assert np.all(before > 70.0)
    with pytest.raises(ValueError, match="no motor heating"):
        SquatEpisode(leo_pd, "coulomb").reset("upper", temperature=40.0)
    with pytest.raises(ValueError, match="positive"):
        replace(heat, tau_th=0.0)


def _double_integrator_ocp(x0):
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    ode = ca.Function("ode", [x, u, p], [ca.vertcat(x[1], u)])

    def residual(xs, us):
        return ca.vertcat(xs[0] - 1.0, 0.3 * xs[1], 0.1 * us)

    def path(xs, us):  # mixed state-control constraint: x_1 + 0.5 u <= 0.4
        return 0.4 - xs[1] - 0.5 * us

    return OCP(
        ode=ode, horizon=1.0, dt=0.1, x0=x0, stage_residual=residual, terminal_cost=None,
        path_constraints=path, u_min=[-5.0], u_max=[5.0], substeps=2,
    )


@pytest.mark.parametrize("qp", ["proxsuite", "osqp", "auto"])
def test_rti_with_path_constraints_solves_a_linear_least_squares_ocp_exactly(qp):
    """Linear dynamics, linear residuals and a linear path constraint: one Gauss-Newton QP from any
    linearisation point is the exact optimum, so RTI's first feedback from a new state must be IPOPT's
    solution for that state, with the path constraint active."""
    from ocrl.ocp.ipopt import IpoptSolver
    from ocrl.ocp.rti import RealTimeIteration

    ocp = _double_integrator_ocp([0.0, 0.0])
    rti = RealTimeIteration(ocp, qp=qp, codegen=False, init_multistart=False)
    assert rti.gauss_newton and list(rti._path_nodes) == list(range(10))  # mixed: node 0 included
    rti.reset(np.array([0.0, 0.0]))
    x_new = np.array([-0.5, 0.2])
    u0 = rti(x_new, 0.0)
    ref = IpoptSolver(ocp, tol=1e-10, codegen=False).solve(x0=x_new)
    assert ref.success
    g = 0.4 - ref.x[:-1, 1] - 0.5 * ref.u[:, 0]
    assert g.min() < 1e-6  # the constraint binds somewhere
    xs, us = rti.ms.unpack(rti.w)  # the plan after the call, already shifted by one interval
    np.testing.assert_allclose(us[:-1], ref.u[1:], atol=2e-4)
    np.testing.assert_allclose(xs[:-1], ref.x[1:], atol=2e-4)
    assert u0[0] == pytest.approx(ref.u[0, 0], abs=2e-4)
    with pytest.raises(ValueError, match="does not handle path or terminal constraints"):
        RealTimeIteration(ocp, qp="hpipm", codegen=False)


def test_squat_ocp_is_augmented_with_the_setpoint(leo_pd):
    ocp = squat_ocp(system=leo_pd)
    assert ocp.nx == 9 and ocp.nu == 3 and ocp.N == 30 and ocp.state_names[-1] == "h_bar"
    xdot = np.array(ocp.ode(np.r_[rest_pose(0.28, leo_pd)[0], 0.35], np.zeros(3), ocp.p)).ravel()
    assert xdot[-1] == 0.0
