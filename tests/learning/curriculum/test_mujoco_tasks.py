"""Ch. 6 MuJoCo task families: rewards, falls, time-out and relabelling against independent checks.

The reference values here are computed by the tests themselves from the simulator state
(``env.unwrapped.data``/``model``) and the thesis thresholds, not from the module's tables.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ocrl.learning.curriculum.mujoco_tasks import (
    MUJOCO_SYSTEMS,
    Ch6LocomotionWrapper,
    make_mujoco_task,
    reward_difference,
)

#: Thesis Tables 6.2/6.3 (and our documented choices), written out independently of the module.
THESIS = {
    "hopper": {"n": 3, "fall_h": 0.60, "fall_p": 1.5, "near_h": 0.80, "near_p": 1.0, "contact": {"thigh_geom"}},
    "walker2d": {
        "n": 6,
        "fall_h": 0.60,
        "fall_p": 1.5,
        "near_h": 0.80,
        "near_p": 1.0,
        "contact": {"thigh_geom", "thigh_left_geom"},
    },
    "halfcheetah": {
        "n": 6,
        "fall_h": None,
        "fall_p": 1.0,
        "near_h": None,
        "near_p": None,
        "contact": {"bthigh", "bshin", "fthigh", "fshin"},
    },
}


def floor_contacts(base) -> set[str]:
    """Names of the geoms touching the floor at the current qpos (full mj_forward on a copy)."""
    model = base.model
    data = mujoco.MjData(model)
    data.qpos[:] = base.data.qpos
    mujoco.mj_forward(model, data)
    names = set()
    for c in data.contact[: data.ncon]:
        g1, g2 = model.geom(c.geom1).name, model.geom(c.geom2).name
        if g1 == "floor":
            names.add(g2)
        elif g2 == "floor":
            names.add(g1)
    return names


def expected(system: str, base, action: np.ndarray) -> dict:
    """Ch. 6 reward terms of the state in ``base.data`` reached with ``action``."""
    t = THESIS[system]
    model, data = base.model, base.data
    n = t["n"]
    assert model.nu == n
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    # planar models: qpos = [rootx, rootz, rooty, actuated hinge joints...]
    height, pitch = qpos[1], qpos[2]
    q, qd = qpos[3:], qvel[3:]
    rng_lo, rng_hi = model.jnt_range[3:, 0], model.jnt_range[3:, 1]
    n_lim = int(np.sum((q <= rng_lo + 0.01) | (q >= rng_hi - 0.01)))
    fell = abs(pitch) >= t["fall_p"] or bool(floor_contacts(base) & t["contact"])
    if t["fall_h"] is not None:
        fell = fell or height <= t["fall_h"]
    near = t["near_h"] is not None and (height <= t["near_h"] or abs(pitch) >= t["near_p"])
    u = np.asarray(action, dtype=np.float64)
    base_part = -2.0 / n * (u @ qd) - 0.1 / n * (u @ u) - 0.2 * n_lim
    balance = base_part - 5.0 * near - 75.0 * fell
    sdot = qvel[0]
    return {
        "balance": balance,
        "walk": balance + 3.0 * sdot - 1.5,
        "base": base_part,
        "fell": bool(fell),
        "near": bool(near),
        "n_lim": n_lim,
        "sdot": sdot,
    }


def _at_rest_with(system, qpos_set):
    """A balancing env reset, then put at rest with the given qpos entries; plus a zero action."""
    env = make_mujoco_task(system, "balance", seed=0)
    env.reset()
    base = env.unwrapped
    qpos = base.data.qpos.copy()
    for k, v in qpos_set.items():
        qpos[k] = v
    base.set_state(qpos, np.zeros(base.model.nv))
    return env, base, np.zeros(env.action_space.shape, dtype=np.float32)


@pytest.mark.parametrize("task", ["balance", "walk"])
@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
def test_reward_matches_formula(system, task):
    env = make_mujoco_task(system, task, seed=3)
    env.reset()
    rng = np.random.default_rng(0)
    events = {"fell": 0, "near": 0, "n_lim": 0}
    for _ in range(300):
        a = rng.uniform(-1.0, 1.0, size=env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        base = env.unwrapped
        np.testing.assert_array_equal(base.data.ctrl, a)  # the action is the torque command applied
        exp = expected(system, base, a)
        assert abs(exp["sdot"]) < 10.0  # below gymnasium's observation clip, so obs and qvel agree
        assert r == pytest.approx(exp[task], abs=1e-10)
        assert info["reward_balance"] == pytest.approx(exp["balance"], abs=1e-10)
        assert info["forward_velocity"] == pytest.approx(exp["sdot"], abs=1e-12)
        assert term is exp["fell"] and info["fell"] is exp["fell"]
        assert info["near_fall"] is exp["near"]
        assert info["n_lim"] == exp["n_lim"]
        assert not trunc
        events["fell"] += exp["fell"]
        events["near"] += exp["near"]
        events["n_lim"] += exp["n_lim"] > 0
        if term:
            env.reset()
    assert events["fell"] > 0 and events["n_lim"] > 0  # the indicator terms were exercised
    if system != "halfcheetah":
        assert events["near"] > 0


@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
def test_walk_minus_balance_is_reward_difference(system):
    envs = {task: make_mujoco_task(system, task) for task in ("balance", "walk")}
    rng = np.random.default_rng(1)
    obs_l, act_l, next_l, diff_l = [], [], [], []
    obs = {task: env.reset(seed=11)[0] for task, env in envs.items()}
    for _ in range(120):
        a = rng.uniform(-1.0, 1.0, size=envs["walk"].action_space.shape).astype(np.float32)
        out = {task: env.step(a) for task, env in envs.items()}
        np.testing.assert_array_equal(out["walk"][0], out["balance"][0])  # same trajectory
        obs_l.append(obs["walk"])
        act_l.append(a)
        next_l.append(out["walk"][0])
        diff_l.append(out["walk"][1] - out["balance"][1])
        obs = {task: o[0] for task, o in out.items()}
        if out["walk"][2]:
            obs = {task: env.reset()[0] for task, env in envs.items()}
    batch = reward_difference(system, np.array(obs_l), np.array(act_l), np.array(next_l))
    assert batch.shape == (len(diff_l),)
    np.testing.assert_allclose(batch, np.array(diff_l), rtol=0, atol=1e-12)
    assert np.ptp(batch) > 0.1  # a non-trivial velocity profile
    # one transition gives a scalar
    assert reward_difference(system, obs_l[0], act_l[0], next_l[0]) == pytest.approx(diff_l[0], abs=1e-12)


@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
def test_initial_state_is_not_a_fall(system):
    t = THESIS[system]
    env = make_mujoco_task(system, "walk")
    for seed in range(5):
        _, info = env.reset(seed=seed)
        qpos = env.unwrapped.data.qpos
        if system != "halfcheetah":
            assert qpos[1] == pytest.approx(1.25, abs=0.01)  # torso starts upright at 1.25 m
            assert qpos[1] > t["near_h"]
        assert abs(qpos[2]) < (t["near_p"] or t["fall_p"])
        assert not (floor_contacts(env.unwrapped) & t["contact"])
        assert info["fell"] is False and info["near_fall"] is False


@pytest.mark.parametrize(
    ("system", "qpos_set"),
    [
        ("hopper", {1: 0.45}),
        ("hopper", {2: 1.6}),
        ("walker2d", {1: 0.45}),
        ("walker2d", {2: -1.6}),
        ("halfcheetah", {1: 0.5, 2: 1.2}),
        ("halfcheetah", {1: 0.5, 2: -1.2}),
    ],
)


def test_fall_terminates_with_penalty(system, qpos_set):
    env, base, a = _at_rest_with(system, qpos_set)
    _, r, term, trunc, info = env.step(a)
    exp = expected(system, base, a)
    assert exp["fell"]  # independently in X_a after the step
    assert term and info["fell"] and not trunc
    assert r == pytest.approx(exp["base"] - 5.0 * exp["near"] - 75.0, abs=1e-10)
    assert info["near_fall"] is (system != "halfcheetah")


@pytest.mark.parametrize(("system", "qpos_set"), [("hopper", {1: 0.65}), ("walker2d", {2: 1.2})])
def test_near_fall_is_penalised_not_terminal(system, qpos_set):
    env, base, a = _at_rest_with(system, qpos_set)
    _, r, term, _, info = env.step(a)
    exp = expected(system, base, a)
    assert not term and not info["fell"] and info["near_fall"]
    assert r == pytest.approx(exp["base"] - 5.0, abs=1e-10)


def test_halfcheetah_shin_or_thigh_contact_is_a_fall():
    env = make_mujoco_task("halfcheetah", "walk", seed=5)
    env.reset()
    rng = np.random.default_rng(5)
    contact_falls = 0
    for _ in range(10_000):  # a cap: stops at the second upright contact fall (~3000 steps at 0.05 s)
        _, _, term, _, _ = env.step(rng.uniform(-1, 1, size=6).astype(np.float32))
        if term:
            base = env.unwrapped
            upright = abs(base.data.qpos[2]) < 1.0
            touching = floor_contacts(base) & THESIS["halfcheetah"]["contact"]
            assert touching or not upright
            if upright:
                contact_falls += 1
                if contact_falls >= 2:
                    break
            env.reset()
    assert contact_falls >= 2


@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
@pytest.mark.parametrize("native", [False, True])
def test_timeout_is_16_5_seconds_truncation(system, native):
    """Roboschool's control period by default (1000-step episodes, as the thesis's), gymnasium's on request."""
    kw = {"control_dt": None} if native else {}
    env = make_mujoco_task(system, "balance", seed=0, reset_noise_scale=0.0, **kw)
    env.unwrapped.model.opt.gravity[:] = 0.0  # nothing moves: the episode must end by time-out
    env.reset()
    dt = env.unwrapped.dt
    assert dt == pytest.approx({"hopper": 0.008, "walker2d": 0.008, "halfcheetah": 0.05}[system] if native else 0.0165)
    expected_steps = round(16.5 / dt)
    assert expected_steps == ({"hopper": 2062, "walker2d": 2062, "halfcheetah": 330}[system] if native else 1000)
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    steps, trunc = 0, False
    while not trunc and steps < expected_steps + 5:
        _, _, term, trunc, _ = env.step(a)
        steps += 1
        assert not term
    assert trunc and steps == expected_steps
    assert env.unwrapped.data.time == pytest.approx(expected_steps * dt, abs=1e-9)
    assert 16.5 - dt < env.unwrapped.data.time <= 16.5 + 1e-9
    env.reset()  # the step counter restarts
    _, _, _, trunc, _ = env.step(a)
    assert not trunc


@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
def test_check_env(system):
    env = make_mujoco_task(system, "walk")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*Box observation space m.*")  # gymnasium's own unbounded obs
        check_env(env, skip_render_check=True)


def test_seed_makes_first_reset_reproducible():
    o1, _ = make_mujoco_task("hopper", "walk", seed=7).reset()
    o2, _ = make_mujoco_task("hopper", "walk", seed=7).reset()
    o3, _ = make_mujoco_task("hopper", "walk", seed=8).reset()
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1, o3)


def test_bad_names_raise():
    with pytest.raises(ValueError, match="hopper, halfcheetah, walker2d"):
        make_mujoco_task("ant", "walk")
    with pytest.raises(ValueError, match="balance, walk"):
        make_mujoco_task("hopper", "run")
    with pytest.raises(ValueError, match="hopper, halfcheetah, walker2d"):
        reward_difference("ant", np.zeros((2, 11)), np.zeros((2, 3)), np.zeros((2, 11)))
    with pytest.raises(ValueError, match="last dimension 11"):
        reward_difference("hopper", np.zeros((2, 17)), np.zeros((2, 6)), np.zeros((2, 17)))
    env = gym.make("Hopper-v5")
    with pytest.raises(ValueError, match="balance, walk"):
        Ch6LocomotionWrapper(env, "hopper", task="run")
    with pytest.raises(ValueError, match="not the MuJoCo model of walker2d"):
        Ch6LocomotionWrapper(env, "walker2d")
    with pytest.raises(ValueError, match="default layout"):
        Ch6LocomotionWrapper(gym.make("Hopper-v5", exclude_current_positions_from_observation=False), "hopper")


def test_control_dt_is_checked():
    with pytest.raises(ValueError, match="control_dt must be in"):
        make_mujoco_task("hopper", "walk", control_dt=0.0)
    with pytest.raises(ValueError, match="not both"):
        make_mujoco_task("hopper", "walk", frame_skip=2)


@pytest.mark.parametrize("system", MUJOCO_SYSTEMS)
def test_roboschool_timestep_is_stable_under_random_actions(system):
    """At 0.0165 s / 4 substeps: no MuJoCo warning, finite states, through falls and resets."""
    env = make_mujoco_task(system, "walk", seed=1)
    env.reset()
    rng = np.random.default_rng(1)
    for _ in range(3000):
        obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        if term or trunc:
            env.reset()
    data = env.unwrapped.data
    assert sum(int(w.number) for w in data.warning) == 0
