"""Ch. 6 curriculum learning: Leo's task family, Algorithm 3's transfer options, Table 6.4's summary."""

import numpy as np
import pytest

from ocrl.learning.curriculum.runner import CurriculumConfig, _rebuffer, parse_options, run_curriculum
from ocrl.learning.curriculum.tasks import make_task, reward_difference
from ocrl.learning.envs.leo_walk import LOWER_BODY


@pytest.fixture(scope="module")
def leo_tasks():
    return {t: make_task("leo", t, seed=3) for t in ("upper", "balance", "walk")}


def test_leo_tasks_share_spaces(leo_tasks):
    spaces = {(e.observation_space.shape, e.action_space.shape) for e in leo_tasks.values()}
    assert spaces == {((15,), (6,))}
    for e in leo_tasks.values():
        obs, _ = e.reset(seed=1)
        assert obs.shape == (15,) and np.all(np.isfinite(obs))


def test_leo_rewards_follow_table_6_2(leo_tasks):
    """Walking and balancing rewards recomputed from the transition (u in volts, the hip's
    forward velocity at the end of the step); their difference is reward_difference's."""
    rng = np.random.default_rng(0)
    for name in ("balance", "walk"):
        env = leo_tasks[name]
        obs, _ = env.reset(seed=2)
        for _ in range(40):
            a = rng.uniform(-1, 1, 6)
            nxt, r, term, trunc, info = env.step(a)
            u = info["u"]
            np.testing.assert_allclose(u[:6], np.clip(a, -1, 1) * env.u_max)
            r_b = -0.014 * float(u[:6] @ u[:6]) - 75.0 * info["fell"]
            dr = 10.0 * info["x"][10] - 1.5
            expected = r_b + (dr if name == "walk" else 0.0)
            assert r == pytest.approx(expected, rel=1e-9, abs=1e-9)
            assert reward_difference("leo", obs[None], a[None], nxt[None])[0] == pytest.approx(dr, rel=1e-6, abs=1e-5)
            obs = nxt
            if term or trunc:
                obs, _ = env.reset()


def test_balancing_starts_standing_walking_with_a_leg_forward(leo_tasks):
    """Lowest point of each foot: both on the ground (within the 5-degree pose noise, < 1 cm)
    when standing; the swing foot clear of the ground (> 1.5 cm) in the walking pose."""
    for name, both_down in (("balance", True), ("walk", False)):
        env = leo_tasks[name]
        for seed in range(4):
            env.reset(seed=seed)
            z = env.sim.contact_points(env.x[:10])[:, 1]
            feet = sorted([min(z[0], z[1]), min(z[2], z[3])])
            assert abs(feet[0]) < 1e-9, feet  # lowered onto the ground
            assert bool(feet[1] < 0.01) is both_down and bool(feet[1] > 0.015) is not both_down, (name, feet)


def test_upper_body_task_locks_knees_and_ankles(leo_tasks):
    env = leo_tasks["upper"]
    assert set(env.sim.params.locked) == set(LOWER_BODY)
    env.reset(seed=0)
    q0 = env.x[3:9].copy()
    for _ in range(60):  # 1.8 s of full-voltage bang-bang on every leg joint
        _, _, term, _, _ = env.step(np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0]))
        if term:
            break
    dq = np.abs(env.x[3:9] - q0)
    locked = dq[[1, 2, 4, 5]]
    assert locked.max() < 1e-3, dq
    assert max(dq[0], dq[3]) > 0.1, dq  # the hips still move


def test_lock_rejects_unknown_joint():
    from ocrl.models.leo_walk import LeoWalkParams

    with pytest.raises(ValueError, match="unknown joints"):
        LeoWalkParams(locked=("elbow",))


def test_parse_options():
    assert parse_options("pv,rb", 1) == (("pv", "rb"),)
    assert parse_options("pv,rb", 2) == (("pv", "rb"), ("pv", "rb"))
    assert parse_options("pv+rb", 2) == (("pv",), ("rb",))
    assert parse_options("none", 1) == ((),)
    with pytest.raises(ValueError, match="unknown transfer"):
        parse_options("pv,xx", 1)
    with pytest.raises(ValueError, match="exclude"):
        parse_options("rb,rr", 1)
    with pytest.raises(ValueError, match="sets for"):
        parse_options("pv+rb+rr", 2)


def _filled_buffer(env, n, capacity):
    from stable_baselines3.common.buffers import ReplayBuffer

    buf = ReplayBuffer(capacity, env.observation_space, env.action_space, device="cpu", n_envs=1)
    rng = np.random.default_rng(1)
    for k in range(n):
        o = rng.normal(size=(1, 15)).astype(np.float32)
        buf.add(o, o + 1, rng.uniform(-1, 1, (1, 6)), np.array([float(k)]), np.array([False]), [{}])
    return buf


class _Spaces:
    def __init__(self, env):
        self.observation_space, self.action_space = env.observation_space, env.action_space


def test_rebuffer_keeps_newest_in_order_and_relabels(leo_tasks):
    env = leo_tasks["walk"]
    old = _filled_buffer(env, 13, capacity=10)  # wrapped around: holds rewards 3..12
    new = _rebuffer(_Spaces(env), old, capacity=6, reward_offset=None, system="leo")
    np.testing.assert_array_equal(new.rewards[:6, 0], np.arange(7, 13, dtype=np.float32))
    assert new.full and new.pos == 0
    big = _rebuffer(_Spaces(env), old, capacity=20, reward_offset=1.0, system="leo")
    assert big.pos == 10 and not big.full
    dr = 10.0 * big.next_observations[:10, 0, 14] - 1.5
    np.testing.assert_allclose(big.rewards[:10, 0], np.arange(3, 13) + dr, rtol=1e-6, atol=1e-5)
    assert _rebuffer(_Spaces(env), None, capacity=5, reward_offset=None, system="leo").pos == 0


def test_config_validation():
    with pytest.raises(ValueError, match="unknown system"):
        CurriculumConfig(system="cassie")
    with pytest.raises(ValueError, match="lacks"):
        CurriculumConfig(system="hopper", curriculum="3task")
    with pytest.raises(ValueError, match="rnn_model"):
        CurriculumConfig(switch="rnn")
    with pytest.raises(ValueError, match="tim_steps"):
        CurriculumConfig(tim_steps=(10, 10))
    with pytest.raises(ValueError, match="no steps"):
        CurriculumConfig(total_steps=100, tim_steps=(100,))
    with pytest.raises(ValueError, match="hyper"):
        CurriculumConfig(hyper={"lr": 1})

_SMALL = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


@pytest.mark.slow
def test_two_task_run_switches_on_time_and_counts_falls():
    cfg = CurriculumConfig(
        system="leo", curriculum="2task", options="pv,rb", total_steps=500, tim_steps=(200,), test_every=3,
        hyper=_SMALL, seed=1,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert res["switches"] == [[200, 0, 1]]
    assert res["steps"] == 500
    ep = np.array(res["episodes"])
    assert res["falls"] == int(ep[:, 4].sum()) > 0
    assert set(ep[ep[:, 0] <= 200, 1]) == {0} and set(ep[ep[:, 0] > 200, 1]) == {1}
    assert len(res["tests"]) >= 1
    assert all(len(t) == 9 for t in res["tests"])  # step, task, return, length, fell, 3 indicators, distance


def test_balancing_switch_moves_on_after_successful_tests():
    """BAL1 with a success threshold every testing episode meets (one 30 ms step) switches at the first test."""
    cfg = CurriculumConfig(
        system="leo", curriculum="2task", options="pv,rb", switch="bal1", success_seconds=0.03, total_steps=400,
        test_every=2, hyper=_SMALL, seed=2,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert len(res["switches"]) == 1
    first_test = res["tests"][0]
    assert first_test[1] == 0 and res["switches"][0][0] == first_test[0]


@pytest.mark.parametrize("system", ["hopper", "halfcheetah"])
def test_mujoco_two_task_run_with_reevaluated_buffer(system):
    cfg = CurriculumConfig(
        system=system, curriculum="2task", options="pv,rr", total_steps=300, tim_steps=(120,), test_every=3,
        hyper=_SMALL,
    )  # fmt: skip
    res = run_curriculum(cfg)
    assert res["switches"] == [[120, 0, 1]]
    assert res["dt"] == pytest.approx(0.0165)  # Roboschool's control period
    assert res["falls"] == sum(e[4] for e in res["episodes"])


def test_policy_transfer_without_buffer_waits_for_new_samples(monkeypatch):
    """PV alone: the new task's buffer starts empty and no update happens before learning_starts
    new samples; PV with RB keeps updating at once."""
    import ocrl.learning.curriculum.runner as runner

    seen = {}
    real = runner._callback

    def spy(run, task_index, ref, test_env, max_len):
        m = ref["model"]
        seen[(task_index, run.cfg.options)] = (m.learning_starts - m.num_timesteps, m.replay_buffer.size())
        return real(run, task_index, ref, test_env, max_len)

    monkeypatch.setattr(runner, "_callback", spy)
    for opts in ("pv", "pv,rb"):
        cfg = CurriculumConfig(system="leo", curriculum="2task", options=opts, total_steps=300, tim_steps=(150,),
                               test_every=3, hyper=_SMALL)  # fmt: skip
        run_curriculum(cfg)
    assert seen[(1, "pv")] == (50, 0)  # waits learning_starts (50) samples, empty buffer
    wait, size = seen[(1, "pv,rb")]
    assert wait < 0 and size == 150  # keeps updating, the 150 balancing samples kept


def test_thesis_ddpg_critic_rate_and_l2_reach_only_the_critic(leo_tasks):
    from ocrl.learning.curriculum.runner import _new_model

    cfg = CurriculumConfig(system="leo", curriculum="direct", hyper={**_SMALL, "learning_starts": 20})
    model = _new_model(cfg, leo_tasks["walk"], 1000, seed=0)
    model.learn(60)
    critic = model.critic.optimizer.param_groups
    assert all(g["lr"] == 1e-3 and g["weight_decay"] == pytest.approx(2e-3) for g in critic)
    assert all(g["lr"] == 1e-4 and g["weight_decay"] == 0 for g in model.actor.optimizer.param_groups)


def test_fused_and_single_tensor_adam_make_the_same_updates():
    """The default fused Adam is an implementation choice, not another algorithm: 40 updates of
    both on the same seed stay within float32 rounding of each other, far below how far the
    updates moved the networks; the run records which one it used."""
    import torch

    from ocrl.learning.curriculum.runner import _adam_of, _new_model

    cfg = CurriculumConfig(system="leo", curriculum="direct", hyper={**_SMALL, "learning_starts": 20})

    def flat(model):
        return torch.cat([p.detach().flatten().clone() for p in model.policy.parameters()])

    start, end = {}, {}
    for impl in ("single", "fused"):
        model = _new_model(cfg, make_task("leo", "walk", seed=3), 1000, seed=0, adam=impl)
        start[impl] = flat(model)
        model.learn(60)
        end[impl] = flat(model)
        assert _adam_of(model) == impl
        assert bool(model.critic.optimizer.defaults.get("fused")) == (impl == "fused")
    assert torch.equal(start["single"], start["fused"])
    moved = (end["single"] - start["single"]).abs().max().item()
    gap = (end["fused"] - end["single"]).abs().max().item()
    assert moved > 1e-3 and gap < 1e-5, (moved, gap)
    with pytest.raises(ValueError, match="unknown Adam implementation 'sgd'"):
        run_curriculum(CurriculumConfig(system="leo", curriculum="direct", total_steps=10), adam="sgd")
