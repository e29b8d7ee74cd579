"""The generic compensation environment: its rewards against independent computations, the zero
action as the nominal closed loop, and an oracle that cancels the plant's extra friction."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

from ocrl.learning import CompensatedController, make_compensation_env
from ocrl.models import PlantOptions, from_urdf
from ocrl.ocp import OCP, LinearFeedback, LQRController, QuadraticCost, simulate_closed_loop


@pytest.fixture(scope="module")
def acrobot():
    s = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0])
    cost = QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1))
    ocp = OCP.from_system(s, horizon=1.0, dt=0.02, x0=[0.1, -0.2, 0.0, 0.0], cost=cost, substeps=4)
    # the URDF's upright is 0.006 rad/s^2 off equilibrium (its links' centres of mass are off-axis)
    lqr = LQRController(s, np.diag([10.0, 10.0, 0.1, 0.1]), [[0.01]], 0.02, check_equilibrium=False)
    return s, ocp, lqr


def test_zero_compensation_is_the_nominal_closed_loop_and_the_rewards_are_the_tasks(acrobot):
    s, ocp, lqr = acrobot
    plant = PlantOptions(viscous={"joint2": 0.2})
    ref = simulate_closed_loop(s, lqr, ocp.x0, ocp.horizon, ocp.dt, plant_options=plant)
    for mode in ("cal", "mpml"):
        env = make_compensation_env(s, ocp, lqr, mode, plant=plant)
        check_env(env, skip_render_check=True)
        env.reset(seed=0)
        for k in range(len(ref.u)):
            _, reward, term, trunc, info = env.step(np.zeros(1))
            np.testing.assert_allclose(info["x"], ref.x[k + 1], atol=1e-12)
            dx = ref.x[k + 1]
            L = dx @ ocp.cost.W @ dx + ref.u[k] @ ocp.cost.V @ ref.u[k]
            assert info["L"] == pytest.approx(L * ocp.dt, rel=1e-10)
            if mode == "cal":
                assert reward == pytest.approx(-L * ocp.dt, rel=1e-10)
            else:  # the model's prediction from the previous state under the nominal control
                pred = s.simulate(ref.x[k], ref.u[k], ocp.dt)
                assert reward == pytest.approx(-np.linalg.norm(ref.x[k + 1][:2] - pred[:2]), rel=1e-9, abs=1e-15)
        assert trunc and not term


def test_an_oracle_cancelling_the_plants_extra_spring_leaves_almost_no_model_plant_mismatch(acrobot):
    """The plant has a torsion spring -k q2 at the driven joint that the model lacks; the
    compensation k q2 (held over each sample) puts it back to the model's behaviour."""
    s, ocp, lqr = acrobot
    b = 0.5
    plant = PlantOptions(spring=[("joint2", b, 0.0)])
    env = make_compensation_env(s, ocp, lqr, "mpml", plant=plant, u_rl_max=1.0)

    def episode(policy):
        obs, _ = env.reset(seed=0)
        total = 0.0
        for _ in range(env.max_steps):
            obs, r, *_ = env.step(policy(obs))
            total += r
        return total

    zero = episode(lambda obs: np.zeros(1))
    oracle = episode(lambda obs: np.array([b * obs[1]]))  # the spring's torque -k q2, added back
    assert zero < 0 and oracle > 0.05 * zero  # rewards are -mismatch: the oracle's is 20x smaller
    # the same oracle as a controller beside the nominal one: the plant then follows the model's loop
    ctrl = env.policy_controller(lambda obs: np.array([b * obs[1]]))
    comp = simulate_closed_loop(s, ctrl, ocp.x0, 1.0, ocp.dt, plant_options=plant)
    ideal = simulate_closed_loop(s, lqr, ocp.x0, 1.0, ocp.dt)
    frozen = simulate_closed_loop(s, lqr, ocp.x0, 1.0, ocp.dt, plant_options=plant)
    # (a looser match: the per-sample residual accumulates over the loop, and the total control saturates)
    assert np.abs(comp.x - ideal.x).max() < 0.2 * np.abs(frozen.x - ideal.x).max()


def test_defaults_come_from_the_controller_and_bad_input_is_named(acrobot):
    s, ocp, lqr = acrobot
    env = make_compensation_env(s, ocp, lqr, "cal")
    np.testing.assert_allclose(env.u_rl_max, [2.0])  # half the range of +-2 N m
    c = CompensatedController(lqr, lambda obs: np.ones(1))
    assert c.nu == 1 and c.u_max[0] == 2.0 and c.u_rl_max[0] == 2.0
    with pytest.raises(ValueError, match='mode="rl" has no nominal controller'):
        make_compensation_env(s, ocp, lqr, "rl")
    with pytest.raises(ValueError, match="mismatch_states must be state indices in 0..3"):
        make_compensation_env(s, ocp, lqr, "mpml", mismatch_states=[4])
    with pytest.raises(ValueError, match="mode must be one of"):
        make_compensation_env(s, ocp, lqr, "dpg")
    rl = make_compensation_env(s, ocp, None, "rl")
    rl.reset(seed=0)
    assert rl.step(np.array([0.5]))[4]["u"][0] == pytest.approx(1.0)  # u = u_rl alone
    with pytest.raises(ValueError, match="finite control bounds|infinite control bounds"):
        CompensatedController(LinearFeedback(np.zeros((1, 4))), lambda obs: np.zeros(1))
