"""Time-varying references: along the horizon and from sample to sample, in every solver, checked
against the analytic least-squares solution of a linear tracking problem."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ocrl import models
from ocrl.learning.envs import make_env
from ocrl.ocp import (
    OCP,
    IdealNMPC,
    IpoptSolver,
    QuadraticCost,
    RealTimeIteration,
    SQPSolver,
    simulate_closed_loop,
    trajectory_cost,
)

DT, N, W, V = 0.1, 20, 4.0, 0.05


def _integrator_ocp(**kw) -> OCP:
    x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p", 0)
    ode = ca.Function("ode", [x, u, p], [u])  # x' = u: RK4 with a held control is exact
    return OCP(ode=ode, horizon=N * DT, dt=DT, x0=[0.3], cost=QuadraticCost([[W]], [[V]]),
               reference=lambda t: np.sin(2.0 * t)[:, None], **kw)


def _analytic_controls(x0: float, t0: float) -> np.ndarray:
    """min sum_k dt (W (x_k - r_k)^2 + V u_k^2) + dt W (x_N - r_N)^2, x_k = x0 + dt sum_{j<k} u_j,
    as one linear least-squares problem in u."""
    r = np.sin(2.0 * (t0 + DT * np.arange(N + 1)))
    L = DT * np.tril(np.ones((N + 1, N)), -1)  # x = x0 + L u
    A = np.vstack([np.sqrt(DT * W) * L, np.sqrt(DT * V) * np.eye(N)])
    b = np.concatenate([np.sqrt(DT * W) * (r - x0), np.zeros(N)])
    return np.linalg.lstsq(A, b, rcond=None)[0]


@pytest.mark.parametrize("t0", [0.0, 0.7])
def test_ipopt_and_sqp_solve_the_tracking_problem_as_the_analytic_least_squares(t0):
    ocp = _integrator_ocp()
    for solver in (IpoptSolver(ocp), SQPSolver(ocp)):
        sol = solver.solve(t0=t0)
        assert sol.success
        np.testing.assert_allclose(sol.u[:, 0], _analytic_controls(0.3, t0), atol=1e-6)


@pytest.mark.parametrize("backend", ["kernel", "python"])
def test_rti_reads_the_reference_at_each_samples_time(backend):
    """Linear dynamics and a quadratic cost: one RTI step is the exact optimum, so every control
    of the closed loop is the analytic solution from that sample's state and time."""
    ocp = _integrator_ocp()
    rti = RealTimeIteration(ocp, backend=backend)
    inmpc = IdealNMPC(ocp)
    x = np.array([0.3])
    rti.reset(x)
    inmpc.reset(x)
    for k in range(6):
        u_ref = _analytic_controls(float(x[0]), k * DT)[0]
        assert rti(x, k * DT)[0] == pytest.approx(u_ref, abs=1e-6)
        assert inmpc(x, k * DT)[0] == pytest.approx(u_ref, abs=1e-6)
        x = x + DT * u_ref


def test_a_constant_reference_is_the_fixed_one_and_the_closed_loop_scores_against_the_moving_one():
    cart = models.get_system("cart_pendulum")
    cost = QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), [[1e-3]], x_ref=[0.2, 0.0, 0.0, 0.0])
    fixed = OCP.from_system(cart, horizon=1.0, dt=0.05, x0=np.zeros(4), cost=cost)
    moving = fixed.replace(reference=lambda t: np.tile([0.2, 0.0, 0.0, 0.0], (len(t), 1)))
    assert IpoptSolver(moving).solve().cost == pytest.approx(IpoptSolver(fixed).solve().cost, rel=1e-9)

    def ref(t):
        return np.stack([0.5 * np.sin(t), 0 * t, 0.5 * np.cos(t), 0 * t], axis=1)

    track = fixed.replace(reference=ref, path_constraints=lambda x, u: [0.16 - x[2] ** 2])  # |cart speed| <= 0.4
    runs = [simulate_closed_loop(cart, RealTimeIteration(track, backend=b), track.x0, 3.0, track.dt, cost=cost,
                                 reference=ref) for b in ("kernel", "python")]
    assert runs[0].failures == runs[1].failures == 0
    np.testing.assert_allclose(runs[0].x, runs[1].x, atol=1e-5)
    assert np.abs(runs[0].x[:, 2]).max() < 0.4 + 1e-3  # the path constraint holds where the reference is faster
    assert runs[0].cost == pytest.approx(trajectory_cost(runs[0].x, runs[0].u, cost, 1.0, track.dt,
                                                         x_ref=ref(runs[0].t)), rel=1e-12)


def test_bad_references_are_named():
    with pytest.raises(ValueError, match=r"reference\(t\) for 21 times must return shape \(21, 1\)"):
        _integrator_ocp().replace(reference=lambda t: np.zeros((len(t), 3)))
    with pytest.raises(ValueError, match="NaN or inf"):
        _integrator_ocp().replace(reference=lambda t: np.full((len(t), 1), np.nan))
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    with pytest.raises(ValueError, match="needs cost=QuadraticCost"):
        OCP(ode=ca.Function("f", [x, u, ca.SX.sym("p", 0)], [u]), horizon=1.0, dt=0.1, x0=[0.0],
            stage_cost=lambda x, u: x**2, terminal_cost=None, reference=lambda t: t[:, None])


def test_the_environment_rewards_and_shows_the_moving_reference():
    cart = models.get_system("cart_pendulum")
    cost = QuadraticCost(np.diag([1.0, 1.0, 0.0, 0.0]), [[0.0]])
    track = OCP.from_system(cart, horizon=0.5, dt=0.05, x0=np.zeros(4), cost=cost,
                            reference=lambda t: np.stack([t, 0 * t, 0 * t, 0 * t], axis=1))
    env = make_env(cart, track)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, np.zeros(8))
    rewards = [env.step(np.zeros(1))[1] for _ in range(3)]
    # at rest at s = 0 with the reference s_ref = t: the stage cost is t^2 dt
    np.testing.assert_allclose(rewards, [-(k * 0.05) ** 2 * 0.05 for k in range(3)], atol=1e-12)
    assert env.observe(np.zeros(4))[4] == pytest.approx(3 * 0.05)
