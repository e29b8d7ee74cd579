"""The Stable-Baselines3 layer: configs, save/load, caching, RL-adapt, the controller adapter, assessment."""

import json

import numpy as np
import pytest

from ocrl.learning.envs import CartPendulumSwingUpEnv, swingup_observation
from ocrl.learning.sb3 import PolicyController, RLConfig, continue_training, load, load_config, make_algorithm, train

TINY = {"learning_starts": 100, "batch_size": 32, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


def _tiny(algo="sac", steps=300, extra_hyper=None, **kw):
    hyper = dict(TINY)
    if algo == "ppo":
        hyper = {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [16, 16]}}
    hyper.update(extra_hyper or {})
    return RLConfig(env="cart_pendulum", algo=algo, steps=steps, seed=1, hyperparams=hyper, **kw)


def test_config_names_bad_input():
    with pytest.raises(ValueError, match=r"unknown algorithm 'a2c'; choose one of \['sac', 'td3', 'ddpg', 'ppo'\]"):
        RLConfig(algo="a2c")
    with pytest.raises(ValueError, match="unknown environment 'leo'"):
        RLConfig(env="leo")
    with pytest.raises(ValueError, match="steps must be >= 1"):
        RLConfig(steps=0)
    with pytest.raises(FileNotFoundError, match="not a saved run"):
        load_config("/nonexistent/run")


def test_reward_scale_reaches_the_learner_but_not_the_monitor():
    from ocrl.learning.sb3 import make_env

    returns, rewards = {}, {}
    for scale in (1.0, 0.01):
        env = make_env(RLConfig(env="cart_pendulum", reward_scale=scale))
        env.reset(seed=0)
        rs, done, info = [], False, {}
        while not done:
            _, r, term, trunc, info = env.step(np.array([0.3], np.float32))
            rs.append(r)
            done = term or trunc
        returns[scale], rewards[scale] = info["episode"]["r"], np.array(rs)
    np.testing.assert_allclose(rewards[0.01], 0.01 * rewards[1.0], rtol=1e-12)
    assert returns[0.01] == pytest.approx(returns[1.0], rel=1e-5)  # Monitor keeps the true return
    assert returns[1.0] == pytest.approx(rewards[1.0].sum(), rel=1e-5)
    with pytest.raises(ValueError, match="reward_scale must be a positive number"):
        RLConfig(reward_scale=0.0)


def test_start_curriculum_widens_the_start_box_on_schedule():
    from stable_baselines3.common.callbacks import BaseCallback

    from ocrl.learning.callbacks import StartCurriculum

    cur = StartCurriculum(100, [0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 1.0, 4.0])
    np.testing.assert_allclose(cur.box(50), [0.5, 1.0, 0.5, 2.0])
    np.testing.assert_allclose(cur.box(10_000), [1.0, 2.0, 1.0, 4.0])

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen = []

        def _on_step(self):
            self.seen.append((self.model.num_timesteps, self.training_env.get_attr("random_start_box")[0].copy()))
            return True

    box_to = [1.0, 3.0, 1.0, 4.0]
    cfg = _tiny(steps=400, start_curriculum={"steps": 200, "from": [0.1, 0.2, 0.1, 0.2]})
    cfg.env_kwargs = {"random_start_prob": 1.0, "random_start_box": box_to}
    rec = Record()
    train(cfg, callback=rec)
    sched = StartCurriculum(200, [0.1, 0.2, 0.1, 0.2], box_to)
    for _, box in rec.seen:  # applied every 500 steps by default: in 400 steps only at the start ...
        np.testing.assert_allclose(box, sched.box(0), atol=1e-12)
    fine = StartCurriculum(200, [0.1, 0.2, 0.1, 0.2], box_to, update_every=1)
    rec2 = Record()
    model = make_algorithm(cfg)
    model.learn(400, callback=[fine, rec2])
    for t, box in rec2.seen:  # ... and with update_every=1 at every step
        np.testing.assert_allclose(box, sched.box(t), atol=1e-12)
    assert np.allclose(rec2.seen[-1][1], box_to)
    with pytest.raises(ValueError, match="start_curriculum must be"):
        RLConfig(start_curriculum={"steps": 0, "from": [0, 0, 0, 0]})


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg", "ppo"])
def test_every_algorithm_learns_a_few_steps(algo):
    cfg = _tiny(algo, steps=128)
    model = make_algorithm(cfg)
    model.learn(cfg.steps)
    assert model.num_timesteps >= 128
    a, _ = model.predict(swingup_observation([0, np.pi, 0, 0]), deterministic=True)
    assert a.shape == (1,) and -1 <= a[0] <= 1


def test_save_load_roundtrip_cache_and_provenance(tmp_path):
    cfg = _tiny()
    model = train(cfg, tmp_path / "run")
    saved = json.loads((tmp_path / "run" / "run.json").read_text())
    assert saved["finished"] and saved["steps_done"] == 300
    assert saved["config"]["config"]["seed"] == 1 and saved["config"]["versions"]["stable-baselines3"]
    loaded = load(tmp_path / "run")
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = swingup_observation(rng.normal(size=4))
        np.testing.assert_allclose(
            loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
        )
    # a finished run of the same config is reused, not retrained
    mtime = (tmp_path / "run" / "model.zip").stat().st_mtime_ns
    again = train(cfg, tmp_path / "run")
    assert again.num_timesteps == 300 and (tmp_path / "run" / "model.zip").stat().st_mtime_ns == mtime
    # a different config in the same place is refused, naming the directory
    with pytest.raises(FileExistsError, match="holds a different"):
        train(_tiny(steps=400), tmp_path / "run")


def test_continue_training_restores_weights_and_replay_buffer(tmp_path):
    train(_tiny(), tmp_path / "base")
    out = continue_training(tmp_path / "base", tmp_path / "adapt", env_kwargs={"mu": 0.1}, fraction=0.5)
    cfg = load_config(out)
    assert cfg.env_kwargs == {"mu": 0.1} and cfg.steps == 150
    model = load(out, with_buffer=True)
    # counted on from the parent's 300 (SB3 collects in chunks of train_freq = 4: 150 -> 152)
    assert 450 <= model.num_timesteps < 450 + 4
    assert model.replay_buffer.size() == model.num_timesteps  # the parent's transitions plus the new ones
    info = json.loads((out / "run.json").read_text())
    assert info["parent"] == str(tmp_path / "base") and info["adapt"]["adapt_steps"] == 150
    # cached: the same adaptation again returns the directory untouched
    mtime = (out / "model.zip").stat().st_mtime_ns
    continue_training(tmp_path / "base", tmp_path / "adapt", env_kwargs={"mu": 0.1}, fraction=0.5)
    assert (out / "model.zip").stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="fraction must be a positive"):
        continue_training(tmp_path / "base", tmp_path / "x", fraction=0.0)


def test_policy_network_imitating_lqr_balances_through_the_env_interfaces():
    """The observation and action scaling carry what a policy needs: an SB3 policy network fitted
    to LQR actions (supervised, no RL) balances the cart-pendulum in the environment."""
    import torch

    from ocrl import models
    from ocrl.ocp.lqr import LQRController
    from ocrl.ocp.problems.swingup import SwingUpTask

    torch.manual_seed(0)
    cart = models.get_system("cart_pendulum")
    lqr = LQRController(cart, np.diag([2, 1, 0.2, 0.5]), [[0.0005]], 0.05, x_eq=np.zeros(4), u_eq=np.zeros(1))
    task = SwingUpTask(x0=np.zeros(4))
    env = CartPendulumSwingUpEnv(task=task, init_noise=0.3, seed=0)
    rng = np.random.default_rng(0)
    obs, act = [], []
    for _ in range(30):
        _, info = env.reset()
        for _ in range(100):
            a = np.clip(lqr(info["x"], 0.0) / 150.0, -1, 1)
            obs.append(swingup_observation(info["x"]))
            act.append(a)
            _, _, term, _, info = env.step(np.clip(a + rng.normal(0, 0.05, 1), -1, 1))
            if term:
                break
    model = make_algorithm(RLConfig(env="cart_pendulum", algo="ppo", steps=1, hyperparams={"n_steps": 64}))
    O, A = torch.tensor(np.array(obs)), torch.tensor(np.array(act), dtype=torch.float32)
    opt = torch.optim.Adam(model.policy.parameters(), 1e-3)
    for _ in range(1500):
        idx = torch.randint(0, len(O), (256,))
        loss = ((model.policy.get_distribution(O[idx]).distribution.mean - A[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    ctrl = PolicyController(model, swingup_observation, 150.0)
    x = np.array([0.0, 0.15, 0.0, 0.0])
    test_env = CartPendulumSwingUpEnv(task=task)
    _, info = test_env.reset(options={"x0": x})
    for _ in range(100):
        _, _, term, _, info = test_env.step(ctrl(info["x"]) / 150.0)
        assert not term
    assert abs(info["x"][1]) < 0.02 and abs(info["x"][0]) < 0.1  # upright and near the centre


def test_keep_best_policy_restores_the_best_assessed_policy():
    """The selection keeps the policy whose assessment was best, and that policy gets the same
    return again when re-assessed (the restore is exact)."""
    import gymnasium as gym

    from ocrl.learning.callbacks import KeepBestPolicy

    cfg = _tiny(steps=600)
    model = make_algorithm(cfg)
    kb = KeepBestPolicy(gym.make("ocrl/CartPendulumSwingUp-v0"), every=150, gamma=0.99)
    model.learn(600, callback=kb)
    steps, returns = zip(*kb.history, strict=True)
    assert list(steps) == [150, 300, 450, 600] and kb.best == max(returns)
    assert kb.best_steps == steps[int(np.argmax(returns))]
    kb.model = model
    assert kb.assess() == pytest.approx(kb.best, rel=1e-9, abs=1e-9)  # the kept policy is back in the model
    assert 5 <= kb.eval_steps <= 5 * 100  # 5 assessments of one episode of at most 5 s (a crash ends it)
    with pytest.raises(ValueError, match="keep_best must be"):
        RLConfig(keep_best={"every": 0})


def test_continued_training_keeps_its_starting_policy_when_nothing_better_is_found(tmp_path):
    """RL-adapt's selection assesses the policy it starts from on the new system: the kept policy's
    assessed return is the best of that and the later assessments (recorded in run.json)."""
    cfg = _tiny(steps=300)
    cfg.keep_best = {"every": 5000, "env_kwargs": {}}
    train(cfg, tmp_path / "base")
    continue_training(tmp_path / "base", tmp_path / "adapt", env_kwargs={"mu": 0.1}, fraction=0.5)
    sel = json.loads((tmp_path / "adapt" / "run.json").read_text())["selection"]
    steps, returns = zip(*sel["history"], strict=True)
    assert steps[0] == 300 and len(steps) == 1 + 3  # the starting policy, then three assessments in 150 steps
    assert sel["best_return"] == max(returns) and sel["best_steps"] == steps[int(np.argmax(returns))]


def test_learning_rate_schedule_goes_linearly_and_reaches_the_model():
    from ocrl.learning.sb3 import learning_rate_schedule

    rate = learning_rate_schedule({"linear": [1e-3, 1e-4], "until": 0.5})
    assert rate(1.0) == pytest.approx(1e-3) and rate(0.75) == pytest.approx(5.5e-4)
    assert rate(0.5) == pytest.approx(1e-4) and rate(0.0) == pytest.approx(1e-4)
    cfg = _tiny(steps=200)
    cfg.hyperparams["learning_rate"] = {"linear": [1e-3, 1e-4]}
    model = make_algorithm(cfg)
    model.learn(200)
    lr = model.actor.optimizer.param_groups[0]["lr"]
    assert 1e-4 <= lr < 1.1e-4  # SB3 sets the rate from the remaining progress before each update
    with pytest.raises(ValueError, match="learning_rate schedule"):
        learning_rate_schedule({"cosine": [1e-3, 1e-4]})


def test_learning_rate_schedule_over_steps_is_the_longer_calls_schedule():
    """``"steps": S`` in a call of T steps gives, at every step, the rate of the plain schedule in
    a call of S steps (SB3's progress ``1 - n / T``), bit for bit; past S it stays at the end."""
    from ocrl.learning.sb3 import learning_rate_schedule

    spec = {"linear": [3e-4, 3e-5]}
    plain = learning_rate_schedule(spec)
    short = learning_rate_schedule({**spec, "steps": 1000}, total_steps=700)
    longer = learning_rate_schedule({**spec, "steps": 1000}, total_steps=1500)
    for n in range(701):
        assert short(1.0 - n / 700) == plain(1.0 - n / 1000)
    assert longer(1.0 - 1200 / 1500) == longer(0.0) == plain(0.0) == pytest.approx(3e-5)
    assert longer(1.0 - 500 / 1500) == plain(0.5)
    for bad, match in [({**spec, "steps": 0}, "integer 'steps' >= 1"), ({**spec, "steps": 2.5}, "integer 'steps'"),
                       ({**spec, "steps": 10, "until": 0.5}, "not both")]:
        with pytest.raises(ValueError, match=match):
            learning_rate_schedule(bad, total_steps=10)
    with pytest.raises(ValueError, match="needs the call's total_steps"):
        learning_rate_schedule({**spec, "steps": 10})


def test_continued_training_follows_its_own_learning_rate_when_given(tmp_path):
    """RL-adapt goes on along the run's decayed rate by default; with ``learning_rate`` it follows
    that over its own steps (the rate of the last update is the schedule's end)."""
    cfg = _tiny(steps=300)
    cfg.hyperparams["learning_rate"] = {"linear": [1e-3, 1e-4]}
    train(cfg, tmp_path / "base")
    continue_training(tmp_path / "base", tmp_path / "same", fraction=0.5)
    continue_training(tmp_path / "base", tmp_path / "new", fraction=0.5, learning_rate={"linear": [2e-3, 5e-4]})
    continue_training(tmp_path / "base", tmp_path / "const", fraction=0.5, learning_rate=7e-4)

    def last_rate(run):
        return load(tmp_path / run).actor.optimizer.param_groups[0]["lr"]

    assert last_rate("base") == pytest.approx(1e-4, rel=0.05)
    assert last_rate("same") == pytest.approx(1e-4, rel=0.05)  # the base's schedule ended at 1e-4
    assert last_rate("new") == pytest.approx(5e-4, rel=0.05)
    assert last_rate("const") == pytest.approx(7e-4)
    assert json.loads((tmp_path / "new" / "run.json").read_text())["adapt"]["learning_rate"] == {"linear": [2e-3, 5e-4]}
    with pytest.raises(ValueError, match="learning_rate must be a positive number"):
        continue_training(tmp_path / "base", tmp_path / "bad", fraction=0.5, learning_rate=-1.0)


def test_mirror_buffer_stores_each_transition_and_its_mirror_image(tmp_path):
    cfg = _tiny("sac", steps=200, extra_hyper={"mirror_buffer": True})
    model = make_algorithm(cfg)
    model.learn(cfg.steps)
    buf = model.replay_buffer
    assert type(buf).__name__ == "MirroredReplayBuffer" and buf.size() == 2 * model.num_timesteps
    obs_sign, act_sign = CartPendulumSwingUpEnv.mirror_signs
    o, o2, a = buf.observations[: buf.pos, 0], buf.next_observations[: buf.pos, 0], buf.actions[: buf.pos, 0]
    np.testing.assert_array_equal(o[1::2], o[0::2] * obs_sign)
    np.testing.assert_array_equal(o2[1::2], o2[0::2] * obs_sign)
    np.testing.assert_array_equal(a[1::2], a[0::2] * act_sign)
    np.testing.assert_array_equal(buf.rewards[1 : buf.pos : 2], buf.rewards[0 : buf.pos : 2])
    np.testing.assert_array_equal(buf.timeouts[1 : buf.pos : 2], buf.timeouts[0 : buf.pos : 2])
    # it survives save / load with the buffer (RL-adapt continues on it)
    train(cfg, tmp_path / "run")
    assert type(load(tmp_path / "run", with_buffer=True).replay_buffer).__name__ == "MirroredReplayBuffer"
    with pytest.raises(ValueError, match="off-policy"):
        make_algorithm(_tiny("ppo", extra_hyper={"mirror_buffer": True}))
    from ocrl.learning.buffers import MirroredReplayBuffer

    with pytest.raises(ValueError, match=r"\+1 or -1"):
        MirroredReplayBuffer(10, model.observation_space, model.action_space, obs_sign=[2, 1, 1, 1, 1], action_sign=[1])


def test_policy_warmup_acts_with_the_untrained_policy_instead_of_uniform_actions():
    """``warmup="policy"``: before ``learning_starts`` the actions are the (unchanged, untrained)
    policy's own, not SB3's uniform samples; ``"uniform"`` keeps SB3's behaviour."""
    import gymnasium as gym

    from ocrl.learning.sb3 import make_env

    taken = {}
    for warmup in ("policy", "uniform"):
        cfg = RLConfig(
            env="cart_pendulum", algo="td3", steps=60, seed=0,
            hyperparams={"learning_starts": 1000, "action_noise_std": None, "warmup": warmup},
        )

        class Record(gym.Wrapper):
            def reset(self, **kw):
                obs, info = super().reset(**kw)
                self.last = obs
                return obs, info

            def step(self, action):
                self.log.append((self.last, np.asarray(action, float)))
                out = super().step(action)
                self.last = out[0]
                return out

        env = Record(make_env(cfg))
        env.log = []
        model = make_algorithm(cfg, env)
        model.learn(60)
        obs = np.array([o for o, _ in env.log])
        acts = np.array([a for _, a in env.log])
        pred, _ = model.predict(obs, deterministic=True)  # no update happened: still the initial policy
        taken[warmup] = np.abs(acts - pred.reshape(acts.shape)).max()
    assert taken["policy"] < 1e-6
    assert taken["uniform"] > 0.1
    with pytest.raises(ValueError, match="warmup must be"):
        make_algorithm(RLConfig(env="cart_pendulum", algo="td3", hyperparams={"warmup": "random"}))


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_critic_learning_rate_reaches_the_critic_and_leaves_the_actor_its_own(algo):
    cfg = _tiny(algo, steps=200, extra_hyper={"learning_rate": 1e-4, "critic_learning_rate": 1e-3})
    model = make_algorithm(cfg)
    model.learn(200)
    assert model.actor.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)
    assert all(g["lr"] == pytest.approx(1e-3) for g in model.critic.optimizer.param_groups)
    bad = _tiny("sac", steps=10, extra_hyper={"critic_learning_rate": 1e-3})
    with pytest.raises(ValueError, match="critic_learning_rate concerns td3/ddpg"):
        make_algorithm(bad)
