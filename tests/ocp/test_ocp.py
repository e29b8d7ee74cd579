"""Optimal control: multiple shooting, IPOPT and Gauss-Newton SQP against independent references."""

import casadi as ca
import control
import numpy as np
import pytest

from ocrl import models
from ocrl.ocp.cost import QuadraticCost, trajectory_cost
from ocrl.ocp.guesses import interpolation_guess, structured_guesses
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.problem import OCP
from ocrl.ocp.problems.swingup import hanging_cost, solve_swingup, swingup_ocp
from ocrl.ocp.sqp import SQPSolver
from ocrl.ocp.transcription import MultipleShooting

# ---------------------------------------------------------------------------- LQ vs python-control


def _lq_problem(N=30, dt=0.1):
    """Damped double integrator: its exact discrete LQR solution is the OCP's optimum."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    ode = ca.Function("ode", [x, u, p], [ca.vertcat(x[1], -0.3 * x[1] + u[0])])
    W, V = np.diag([1.0, 0.5]), np.array([[0.2]])
    ocp0 = OCP(ode=ode, horizon=N * dt, dt=dt, x0=[1.0, -0.5], cost=QuadraticCost(W, V), terminal_cost=None)
    ms = MultipleShooting(ocp0)
    Fj = ca.Function("Fj", [x, u], [ca.jacobian(ms.F(x, u, []), ca.vertcat(x, u))])
    AB = np.array(Fj(np.zeros(2), np.zeros(1)))
    Ad, Bd = AB[:, :2], AB[:, 2:]
    K, P, _ = control.dlqr(Ad, Bd, W * dt, V * dt)
    Pdm = ca.DM(P)
    ocp = ocp0.replace(terminal_cost=lambda xN: ca.bilin(Pdm, xN, xN))
    return ocp, K, P


@pytest.mark.parametrize("solver", ["ipopt", "sqp-osqp", "sqp-proxsuite"])
def test_lq_problem_matches_python_control_lqr(solver):
    ocp, K, P = _lq_problem()
    s = IpoptSolver(ocp, codegen=False) if solver == "ipopt" else SQPSolver(ocp, qp=solver.split("-")[1], codegen=False)
    sol = s.solve()
    assert sol.success
    # With the Riccati terminal cost the finite-horizon optimum is the infinite-horizon LQR law.
    np.testing.assert_allclose(sol.u, -(K @ sol.x[:-1].T).T, atol=1e-6)
    assert sol.cost == pytest.approx(float(ocp.x0 @ P @ ocp.x0), rel=1e-7)
    if solver != "ipopt":
        assert sol.iterations <= 2  # Gauss-Newton is exact on LQ problems: one step, one check


def test_lq_kkt_conditions_hold_at_the_ipopt_solution():
    ocp, _, _ = _lq_problem(N=10)
    s = IpoptSolver(ocp, codegen=False)
    sol = s.solve()
    nlp = s.ms.nlp
    grad = ca.Function("grad", [nlp["x"], nlp["p"]], [ca.gradient(nlp["f"], nlp["x"]), ca.jacobian(nlp["g"], nlp["x"])])
    gf, Jg = (np.array(a) for a in grad(sol.w, []))
    stationarity = gf.ravel() + Jg.T @ sol.lam_g + sol.lam_x
    assert np.max(np.abs(stationarity)) < 1e-7


def test_codegen_gives_the_same_solution():
    ocp, _, _ = _lq_problem(N=8)
    a = IpoptSolver(ocp, codegen=False).solve()
    b = IpoptSolver(ocp, codegen=True).solve()
    assert b.info["codegen"] is True
    np.testing.assert_allclose(a.w, b.w, atol=1e-10)

# ---------------------------------------------------------------------------- the swing-up


@pytest.fixture(scope="module")
def swingup():
    return solve_swingup(0.0)


def test_default_swingup_reaches_upright_rest_and_reports_the_winning_guess(swingup):
    sol = swingup
    assert sol.success and sol.status == "Solve_Succeeded"
    assert np.max(np.abs(sol.x[-1])) < 0.02
    assert np.all(np.abs(sol.x[:, 0]) <= 2.4 + 1e-9) and np.all(np.abs(sol.u) <= 150 + 1e-9)
    ms = sol.info["multistart"]
    assert set(ms) == {"rest", "interp_0.5", "interp_1"}
    assert ms["rest"]["cost"] > 30  # the "barely move" local optimum ...
    assert sol.cost < 20 and sol.info["guess"] != "rest"  # ... is not what the default call returns


def test_swingup_regret_of_hanging_matches_the_thesis(swingup):
    # the thesis (Ch. 3.4): hanging still has regret 11.73 at mu = 0 (with the released code's weights)
    assert swingup.info["regret_hanging"] == pytest.approx(11.73, rel=0.03)
    assert swingup.info["hanging_cost"] == pytest.approx(np.pi**2 * 0.05 * (1 - 0.99**101) / 0.01, rel=1e-12)


def test_objective_is_the_trajectory_cost(swingup):
    ocp = swingup_ocp(0.0)
    assert swingup.cost == pytest.approx(trajectory_cost(swingup.x, swingup.u, ocp.cost, 0.99, 0.05), rel=1e-12)


def test_resimulating_the_controls_on_the_plant_reproduces_the_states(swingup):
    """The plant (pinocchio.aba, finer RK4) reproduces every interval of the multiple-shooting solution.

    Open loop over the whole horizon the upright balance is unstable (growth ~e^{4.6 t}), so
    integration differences of 1e-7 reach centimetres after a few seconds; hence each interval
    is checked from the solution's own node, and the full open-loop rollout over the swing.
    """
    cart = models.get_system("cart_pendulum")
    step = np.array([cart.simulate(x, u, 0.05, p=[0.0]) for x, u in zip(swingup.x[:-1], swingup.u, strict=True)])
    np.testing.assert_allclose(step, swingup.x[1:], atol=1e-6)
    x = [swingup.x[0]]
    for u in swingup.u[:30]:  # the first 1.5 s: the swing itself
        x.append(cart.simulate(x[-1], u, 0.05, p=[0.0]))
    np.testing.assert_allclose(np.array(x), swingup.x[:31], atol=1e-4)


@pytest.mark.slow
def test_sqp_result_is_independent_of_the_qp_backend(swingup):
    ocp = swingup_ocp(0.0)
    sols = {}
    for qp in ("proxsuite", "osqp"):
        s = SQPSolver(ocp, qp=qp, codegen=False, tol=1e-7, max_iter=400)
        sols[qp] = s.solve(guess=interpolation_guess(s.ms, 0.5))
        assert sols[qp].success, sols[qp].status
    assert sols["osqp"].cost == pytest.approx(sols["proxsuite"].cost, rel=1e-7)
    np.testing.assert_allclose(sols["osqp"].x, sols["proxsuite"].x, atol=1e-4)
    # and the SQP finds IPOPT's optimum
    assert sols["osqp"].cost == pytest.approx(swingup.cost, rel=1e-7)
    np.testing.assert_allclose(sols["osqp"].u, swingup.u, atol=1e-2)


def test_friction_makes_the_swingup_costlier():
    costs = [solve_swingup(mu).cost for mu in (0.0, 0.1, 0.2)]
    assert costs[0] < costs[1] < costs[2]


def test_cvodes_reference_agrees_with_rk4(swingup):
    """CVODES (tolerance 1e-6, the thesis's) refines the RK4 optimum: nearly the same cost and controls."""
    ocp = swingup_ocp(0.0, integrator="cvodes")
    sol = IpoptSolver(ocp, warm_start=True, max_iter=50).solve(guess=swingup)
    assert sol.success, sol.status
    assert sol.cost == pytest.approx(swingup.cost, rel=1e-5)
    np.testing.assert_allclose(sol.u, swingup.u, atol=0.5)


def test_shift_and_guesses():
    ocp = swingup_ocp(0.0)
    ms = MultipleShooting(ocp)
    x, u = interpolation_guess(ms, 0.5)
    assert x[0, 1] == pytest.approx(np.pi) and np.allclose(x[ms.N // 2 + 1 :], 0)
    w = ms.pack(x, u)
    np.testing.assert_allclose(ms.unpack(w)[0], x)
    xs, us = ms.unpack(ms.shift(w))
    np.testing.assert_allclose(xs[:-1], x[1:])
    np.testing.assert_allclose(xs[-1], np.array(ms.F(x[-1], u[-1], ocp.p)).ravel())
    assert set(structured_guesses(ms)) == {"rest", "interp_0.5", "interp_1"}
    assert hanging_cost(ocp) > 31

# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "change, match",
    [
        ({"horizon": -1.0}, "horizon must be a positive"),
        ({"dt": float("nan")}, "dt must be a positive"),
        ({"horizon": 5.01}, "whole number of samples"),
        ({"x0": [0, np.nan, 0, 0]}, "x0 contains NaN"),
        ({"x0": [3.0, np.pi, 0, 0]}, r"infeasible problem: x0 violates the state bounds at \['s'\]"),
        ({"x0": [0, 1]}, "x0 must have 4 entries"),
        ({"u_min": [200.0]}, "infeasible control bounds"),
        ({"gamma": 1.5}, "discount gamma"),
        ({"integrator": "euler"}, "integrator must be one of"),
        ({"p": [0.1, 0.2]}, "p must have 1 entries"),
    ],
)


def test_bad_ocp_input(change, match):
    with pytest.raises(ValueError, match=match):
        swingup_ocp(0.0).replace(**change)


def test_bad_solver_input():
    with pytest.raises(ValueError, match="unknown QP backend 'cplex'"):
        SQPSolver(swingup_ocp(0.0), qp="cplex", codegen=False)
    with pytest.raises(ValueError, match="friction mu"):
        swingup_ocp(-0.1)
    s = IpoptSolver(swingup_ocp(0.0), codegen=False)
    with pytest.raises(ValueError, match="x0 contains NaN"):
        s.solve(x0=[0, np.nan, 0, 0])
