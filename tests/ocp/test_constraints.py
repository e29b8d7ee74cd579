"""Terminal and path constraints of an OCP, checked against the analytic minimum-energy control of
a double integrator (RK4 with a held control is exact for it) and with both NLP solvers."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ocrl.ocp import OCP, IpoptSolver, QuadraticCost, RealTimeIteration, SQPSolver

DT, N = 0.1, 20


def _double_integrator_ode() -> ca.Function:
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    return ca.Function("ode", [x, u, p], [ca.vertcat(x[1], u)])


def _energy_ocp(**kw) -> OCP:
    return OCP(ode=_double_integrator_ode(), horizon=N * DT, dt=DT, x0=[0.0, 0.0], terminal_cost=None,
               cost=QuadraticCost(np.zeros((2, 2)), np.eye(1)), substeps=1, **kw)


def _min_energy_controls(x0, goal) -> np.ndarray:
    """argmin sum dt u_k^2 s.t. x_N = goal, for x_{k+1} = A x_k + B u_k (exact discretisation)."""
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([[DT**2 / 2], [DT]])
    G = np.hstack([np.linalg.matrix_power(A, N - 1 - k) @ B for k in range(N)])
    return G.T @ np.linalg.solve(G @ G.T, goal - np.linalg.matrix_power(A, N) @ x0)


@pytest.mark.parametrize("solver", [IpoptSolver, SQPSolver])
def test_a_terminal_equality_gives_the_analytic_minimum_energy_control(solver):
    goal = np.array([1.0, 0.0])
    sol = solver(_energy_ocp(terminal_equality=lambda x: x - ca.DM(goal))).solve()
    assert np.allclose(np.asarray(sol.x)[-1], goal, atol=1e-7)
    assert np.allclose(np.asarray(sol.u).ravel(), _min_energy_controls(np.zeros(2), goal), atol=1e-5)


def test_a_terminal_set_binds_only_where_the_unconstrained_plan_leaves_it():
    # reach s >= 1 (an inequality, as a list of expressions) and stop: the optimum is on its border
    sol = IpoptSolver(_energy_ocp(terminal_constraints=lambda x: [x[0] - 1.0],
                                  terminal_equality=lambda x: x[1])).solve()
    assert np.allclose(np.asarray(sol.x)[-1], [1.0, 0.0], atol=1e-7)
    assert np.allclose(np.asarray(sol.u).ravel(), _min_energy_controls(np.zeros(2), np.array([1.0, 0.0])),
                       atol=1e-5)
    # s >= -1 is slack at the (zero-control) optimum from rest
    sol = IpoptSolver(_energy_ocp(terminal_constraints=lambda x: ca.vertcat(x[0] + 1.0))).solve()
    assert np.allclose(np.asarray(sol.u), 0.0, atol=1e-7)


def test_path_constraints_at_the_last_node_only_when_asked():
    # pulled towards s = 1 by the stage cost, bounded by s <= 0.5 on the path
    base = dict(cost=QuadraticCost(np.diag([10.0, 0.0]), 0.01 * np.eye(1), x_ref=[1.0, 0.0]),
                terminal_cost=lambda x: 100 * (x[0] - 1.0) ** 2)
    path = [lambda x, u: [0.5 - x[0]]]  # a Python list is accepted
    kw = dict(ode=_double_integrator_ode(), horizon=N * DT, dt=DT, x0=[0.0, 0.0], substeps=1, **base)
    free = IpoptSolver(OCP(path_constraints=path[0], **kw)).solve()
    held = IpoptSolver(OCP(path_constraints=path[0], path_at_terminal=True, **kw)).solve()
    xs_free, xs_held = np.asarray(free.x), np.asarray(held.x)
    assert np.all(xs_free[:-1, 0] <= 0.5 + 1e-7) and xs_free[-1, 0] > 0.5 + 1e-3  # x_N was free
    assert np.all(xs_held[:, 0] <= 0.5 + 1e-7)


@pytest.mark.parametrize("backend", ["kernel", "python"])
def test_rti_imposes_the_terminal_equality_every_sample_as_the_analytic_minimum_energy_control(backend):
    """Linear dynamics, quadratic cost, linear terminal rows: one RTI step is the exact QP, so every
    sample's control is the minimum-energy control from that sample's state (the goal always
    N samples ahead), and the terminal set with an inactive row changes nothing. On the compiled
    kernel (the rows on stage N-1 with the last interval substituted) and on the NumPy path."""
    goal = np.array([1.0, 0.0])
    for extra in ({}, {"terminal_constraints": lambda x: [x[0] + 5.0]}):
        rti = RealTimeIteration(_energy_ocp(terminal_equality=lambda x: x - ca.DM(goal), **extra), backend=backend)
        assert rti.backend == backend
        A, B = np.array([[1.0, DT], [0.0, 1.0]]), np.array([DT**2 / 2, DT])
        x = np.zeros(2)
        rti.reset(x)
        for k in range(5):
            u = rti(x, k * DT)
            assert rti.stats["success"]
            assert u[0] == pytest.approx(_min_energy_controls(x, goal)[0], abs=1e-7)
            x = A @ x + B * u[0]


def test_constraint_functions_are_checked_and_rti_says_what_it_does_not_take():
    with pytest.raises(ValueError, match="path_at_terminal=True needs path_constraints"):
        _energy_ocp(path_at_terminal=True)
    with pytest.raises(ValueError, match="terminal_equality must be a callable"):
        _energy_ocp(terminal_equality=[1.0, 0.0])
    with pytest.raises(ValueError, match="returned an empty sequence"):
        IpoptSolver(_energy_ocp(terminal_constraints=lambda x: []))
    assert RealTimeIteration(_energy_ocp(terminal_equality=lambda x: x), backend="kernel").backend == "kernel"
    with pytest.raises(ValueError, match="does not handle path or terminal constraints"):
        RealTimeIteration(_energy_ocp(terminal_equality=lambda x: x), qp="hpipm", backend="python")
    with pytest.raises(ValueError, match="soft_terminal needs the compiled kernel"):
        RealTimeIteration(_energy_ocp(terminal_equality=lambda x: x), soft_terminal=True, backend="python")


def test_a_large_models_nlp_is_not_compiled_by_default_and_the_log_says_why(caplog):
    """A UR5's exact-Hessian NLP did not generate and compile within 15 minutes: with
    ``codegen="auto"`` it is solved uncompiled, and a warning says so."""
    import logging

    from ocrl.models import from_urdf
    from ocrl.ocp.ipopt import CODEGEN_MAX_INSTRUCTIONS

    ur5 = from_urdf("ur5", params=["payload"])
    ocp = OCP.from_system(ur5, horizon=0.2, dt=0.05, x0=np.zeros(12), substeps=2,
                          cost=QuadraticCost(np.eye(12), 1e-3 * np.eye(6)))
    with caplog.at_level(logging.WARNING, logger="ocrl.ocp.ipopt"):
        solver = IpoptSolver(ocp)
    assert not solver.codegen and "not compiling the IPOPT NLP" in caplog.text
    assert f"(> {CODEGEN_MAX_INSTRUCTIONS})" in caplog.text
    assert solver.solve().success  # and it solves


def test_the_rollout_is_the_exact_discretisation_of_the_double_integrator():
    """``MultipleShooting.rollout`` (the accumulated interval map RTI restores failed plans with)
    against ``x_{k+1} = A x_k + B u_k``, exact for RK4 with a held control."""
    from ocrl.ocp import MultipleShooting

    ms = MultipleShooting(_energy_ocp())
    u = np.sin(np.arange(N))[:, None]
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([DT**2 / 2, DT])
    x, expected = np.array([0.3, -0.2]), []
    for k in range(N):
        expected.append(x)
        x = A @ x + B * u[k, 0]
    expected.append(x)
    assert np.allclose(ms.rollout([0.3, -0.2], u), np.array(expected), rtol=0, atol=1e-12)
