"""A user's own robot through the public API only: example-robot-data's double pendulum as an
acrobot (joint2 driven, +-2 N m) from ``from_urdf``, its swing-up OCP, and RTI NMPC on the
plant (Pinocchio's ABA) bringing it up and holding it.

At +-5 N m and the same 0.02 s sampling the swing reaches 88 rad/s (1.8 rad per sample) and the
RTI loses it (14 failed steps of 250, measured): one Gauss-Newton step per sample cannot follow
a plan that fast; sample faster for stronger motors."""

from __future__ import annotations

import numpy as np
import pytest

from ocrl.models import PlantOptions, from_urdf
from ocrl.ocp import OCP, IpoptSolver, QuadraticCost, RealTimeIteration, simulate_closed_loop, solve_multistart

pytestmark = pytest.mark.slow

HANGING = [np.pi, 0.0, 0.0, 0.0]


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


@pytest.fixture(scope="module")
def acrobot():
    s = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0])
    ocp = OCP.from_system(s, horizon=4.0, dt=0.02, x0=HANGING,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    return s, ocp


def test_the_acrobot_swings_up_in_an_ocp_and_its_plan_is_the_plants_motion(acrobot):
    s, ocp = acrobot
    sol = solve_multistart(IpoptSolver(ocp))
    xs, us = np.asarray(sol.x), np.asarray(sol.u)
    assert sol.success and np.all(np.abs(us) <= 2.0 + 1e-6)
    assert np.all(np.abs(_wrap(xs[-25:, :2])) < 1e-2)  # up for the last half second
    # every interval of the plan is what Pinocchio's plant does under its control (an accurate
    # adaptive integrator as the reference: the plan's RK4 is within its truncation error)
    exact = PlantOptions(method="DOP853", rtol=1e-10, atol=1e-10)
    err = max(
        np.abs(s.simulate(xs[k], us[k], ocp.dt, options=exact) - xs[k + 1]).max() / max(1.0, np.abs(xs[k + 1]).max())
        for k in range(ocp.N)
    )
    assert err < 1e-3  # RK4 truncation (2.2e-4 measured at +-5 N m); a wrong twin is off by O(1)


def test_rti_nmpc_brings_the_acrobot_up_and_holds_it(acrobot):
    s, ocp = acrobot
    ctrl = RealTimeIteration(ocp)
    res = simulate_closed_loop(s, ctrl, ocp.x0, 5.0, ocp.dt, cost=ocp.cost)
    x = np.asarray(res.x)
    k1 = int(round(1.0 / ocp.dt))
    assert sum(1 for k in res.failed_steps if k >= k1) / (len(res.u) - k1) < 0.05
    assert np.all(np.abs(_wrap(x[-50:, :2])) < 0.05)  # upright and held for the last second
    assert not any(res.violations["controls"].values())  # the applied torques stayed within +-2 N m
