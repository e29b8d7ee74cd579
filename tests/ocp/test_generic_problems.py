"""The generic problems for any System: what they impose, checked on the solution."""

from __future__ import annotations

import numpy as np
import pytest

from ocrl import models
from ocrl.ocp import IpoptSolver, RealTimeIteration, simulate_closed_loop, solve_multistart
from ocrl.ocp.problems import point_to_point_ocp, regulation_ocp, tracking_ocp


@pytest.fixture(scope="module")
def cart():
    return models.get_system("cart_pendulum")


def test_point_to_point_arrives_exactly_or_within_its_terminal_box(cart):
    goal = np.array([1.0, 0.0, 0.0, 0.0])
    # codegen=False: what is tested is the problem, not its compiled build (CI time)
    exact = IpoptSolver(point_to_point_ocp(cart, [0.0, 0.0, 0.0, 0.0], goal, horizon=2.0, dt=0.05, substeps=2),
                        codegen=False).solve()
    assert exact.success and np.abs(exact.x[-1] - goal).max() < 1e-7
    box = IpoptSolver(point_to_point_ocp(cart, np.zeros(4), goal, 2.0, 0.05, terminal="set", tolerance=0.1,
                                         substeps=2), codegen=False).solve()
    assert box.success and np.abs(box.x[-1] - goal).max() <= 0.1 + 1e-7
    assert box.cost < exact.cost  # a looser arrival is cheaper
    with pytest.raises(ValueError, match="terminal must be 'equality' or 'set'"):
        point_to_point_ocp(cart, np.zeros(4), goal, 2.0, 0.05, terminal="soft")


def test_regulation_holds_the_goal_and_tracking_follows_the_reference(cart):
    goal = np.array([0.5, 0.0, 0.0, 0.0])
    assert regulation_ocp(cart, np.zeros(4), 2.0, 0.05).substeps == 10  # the System's 5 ms resolution
    ocp = regulation_ocp(cart, np.zeros(4), 2.0, 0.05, goal=goal, q_weights=[10, 10, 1, 1], r_weights=[1e-3],
                         substeps=2)
    assert np.allclose(ocp.cost.x_ref, goal)
    res = simulate_closed_loop(cart, RealTimeIteration(ocp, backend="python", codegen=False), ocp.x0, 4.0, ocp.dt)
    assert res.failures == 0 and np.abs(res.x[-1] - goal).max() < 1e-2

    def ref(t):
        return np.stack([np.full_like(t, 0.5), 0 * t, 0 * t, 0 * t], axis=1)

    track = tracking_ocp(cart, ref, np.zeros(4), 2.0, 0.05, q_weights=[10, 10, 1, 1], r_weights=[1e-3], substeps=2)
    # a constant reference is the regulation problem: the same optimum
    assert solve_multistart(IpoptSolver(track, codegen=False)).cost == pytest.approx(
        solve_multistart(IpoptSolver(ocp, codegen=False)).cost, rel=1e-8)
    with pytest.raises(ValueError, match=r"q_weights needs 4 entries"):
        regulation_ocp(cart, np.zeros(4), 2.0, 0.05, q_weights=[1, 1])
    with pytest.raises(ValueError, match="goal needs 4 finite entries"):
        regulation_ocp(cart, np.zeros(4), 2.0, 0.05, goal=[0, np.nan, 0, 0])
