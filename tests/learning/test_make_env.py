"""``make_env`` for any System and OCP: gymnasium's own checker, the plant's physics, the OCP's
objective as the return, bounds and horizon."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ocrl.learning.envs import make_env
from ocrl.models import PlantOptions, from_urdf, get_system
from ocrl.ocp import OCP, QuadraticCost, trajectory_cost
from ocrl.ocp.problems.swingup import swingup_ocp


@pytest.fixture(scope="module")
def acrobot():
    s = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0], params=["damping:joint2"])
    ocp = OCP.from_system(s, horizon=1.0, dt=0.02, x0=[np.pi, 0.0, 0.0, 0.0], gamma=0.99,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    return s, ocp


def test_the_environment_passes_gymnasiums_checker(acrobot):
    s, ocp = acrobot
    check_env(make_env(s, ocp, p_plant=[0.25], init_noise=0.01), skip_render_check=True)
    cart = get_system("cart_pendulum")
    check_env(make_env(cart, swingup_ocp(0.0, horizon=2.0), plant=PlantOptions(coulomb={"pendulum": 0.05})),
              skip_render_check=True)


def test_its_steps_are_the_plants_and_its_return_is_minus_the_ocp_objective(acrobot):
    s, ocp = acrobot
    env = make_env(s, ocp, p_plant=[0.25])
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    x, xs, us, rewards = ocp.x0.copy(), [ocp.x0.copy()], [], []
    for _ in range(env.max_steps):
        a = rng.uniform(-1, 1, 1)
        obs, r, terminated, truncated, info = env.step(a)
        u = 2.0 * a  # the bounds are +-2 N m
        x = s.simulate(x, u, ocp.dt, p=[0.25])  # five times the URDF's damping at joint2
        assert np.allclose(info["x"], x, rtol=0, atol=0) and np.allclose(info["u"], u)
        xs.append(x)
        us.append(u)
        rewards.append(r)
    assert truncated and not terminated and len(rewards) == ocp.N  # the OCP's horizon
    ret = sum(ocp.gamma**k * r for k, r in enumerate(rewards))
    # the task's trajectory cost (3.6) less its last term, L(x_K, u_ref) (an episode's last state
    # has no step of its own)
    K, dxK = len(us), xs[-1] - ocp.cost.x_ref
    expected = trajectory_cost(np.array(xs), np.array(us), ocp.cost, ocp.gamma, ocp.dt)
    expected -= ocp.gamma**K * ocp.dt * float(dxK @ ocp.cost.W @ dxK)
    assert ret == pytest.approx(-expected, rel=1e-10)


def test_leaving_the_state_bounds_terminates_with_the_penalty():
    cart = get_system("cart_pendulum")
    ocp = swingup_ocp(0.0, horizon=2.0)
    env = make_env(cart, ocp, bound_penalty=50.0)
    env.reset(seed=0)
    for _ in range(200):
        obs, r, terminated, truncated, info = env.step([1.0])  # full force, one way
        if terminated:
            break
    assert terminated and info["violated"] and abs(info["x"][0]) > ocp.x_max[0]
    assert r == pytest.approx(-info["cost"] - 50.0)
    with pytest.raises(ValueError, match="control bounds must be finite"):
        make_env(cart, ocp.replace(u_min=-np.inf))
    with pytest.raises(ValueError, match="the problem is for nx=4"):
        make_env(from_urdf("ur5"), ocp)
