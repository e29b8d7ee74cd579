"""The RL layer's implementations (SB3 on torch, SBX on JAX) and vectorised environments."""

import json
import sys

import numpy as np
import pytest

from ocrl.learning.envs import CartPendulumSwingUpEnv, swingup_observation
from ocrl.learning.sb3 import RLConfig, continue_training, load, make_algorithm, train

TINY = {"learning_starts": 100, "batch_size": 32, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


def _tiny(steps=300, **kw):
    return RLConfig(env="cart_pendulum", algo="sac", steps=steps, seed=1, hyperparams=dict(TINY), **kw)


def test_backend_and_n_envs_are_checked_and_left_out_of_default_configs():
    # default configurations keep their dict (and so the hashes of earlier runs and study cells)
    assert "backend" not in RLConfig().to_dict() and "n_envs" not in RLConfig().to_dict()
    d = RLConfig(backend="SBX", n_envs=4).to_dict()
    assert d["backend"] == "sbx" and d["n_envs"] == 4
    back = RLConfig.from_dict(d)
    assert (back.backend, back.n_envs) == ("sbx", 4)
    with pytest.raises(ValueError, match=r"unknown backend 'jax'; choose one of \['sb3', 'sbx'\]"):
        RLConfig(backend="jax")
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
        RLConfig(n_envs=0)
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
        RLConfig(n_envs=2.5)


def test_sbx_backend_without_sbx_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "sbx", None)  # an import of sbx now fails as if not installed
    with pytest.raises(ImportError, match=r"pip install 'ocrl\[sbx\]'"):
        make_algorithm(_tiny(backend="sbx"))


def test_vectorised_environments_are_seeded_apart_and_mirrored_each():
    """Four environments step together: each its own seed (different exploring starts), each
    transition stored with its mirror image, the curriculum's start box set in every one."""
    cfg = _tiny(steps=600, n_envs=4)
    cfg.hyperparams["mirror_buffer"] = True
    cfg.env_kwargs = {"random_start_prob": 1.0, "random_start_box": [1.0, 3.0, 1.0, 4.0]}
    cfg.start_curriculum = {"steps": 1000, "from": [0.1, 0.1, 0.1, 0.1]}
    model = make_algorithm(cfg)
    env = model.get_env()
    assert env.num_envs == 4
    first = env.reset()
    assert len({tuple(np.round(o, 6)) for o in first}) == 4  # four different starts
    model = train(cfg)
    assert model.num_timesteps == 600
    buf = model.replay_buffer
    assert buf.pos == 2 * 600 // 4  # 150 vector steps, each stored with its mirror image
    obs_sign, act_sign = CartPendulumSwingUpEnv.mirror_signs
    o, a = buf.observations[: buf.pos], buf.actions[: buf.pos]
    np.testing.assert_array_equal(o[1::2], o[0::2] * obs_sign)  # every environment's column
    np.testing.assert_array_equal(a[1::2], a[0::2] * act_sign)
    # the curriculum's box as of its last update (every 500 steps: at 500 of 1000), in every
    # environment: half-way from `from` to the box
    boxes = np.array(model.get_env().get_attr("random_start_box"))
    expected = 0.1 + 0.5 * (np.array([1.0, 3.0, 1.0, 4.0]) - 0.1)
    np.testing.assert_allclose(boxes, np.tile(expected, (4, 1)), rtol=1e-12)


@pytest.mark.parametrize("backend", ["sb3", "sbx"])
def test_policy_snapshot_restores_the_policy_exactly(backend):
    """A snapshot taken before training, loaded back, gives the untrained policy's actions again
    (torch state_dict for SB3; flax train states for SBX, whose policies have no torch parameters)."""
    if backend == "sbx":
        pytest.importorskip("sbx")
    from ocrl.learning.callbacks import policy_state, set_policy_state

    model = make_algorithm(_tiny(backend=backend))
    assert type(model).__module__.startswith("ocrl.learning.sbx" if backend == "sbx" else "stable_baselines3")
    obs = swingup_observation(np.array([0.1, 2.0, 0.0, 0.5]))
    before = model.predict(obs, deterministic=True)[0]
    snap = policy_state(model)
    model.learn(300)
    assert not np.allclose(model.predict(obs, deterministic=True)[0], before)
    set_policy_state(model, snap)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], before)


class TestSBX:
    """SBX's SAC through the same layer: training, selection, save / load, RL-adapt."""

    @pytest.fixture(autouse=True)
    def _needs_sbx(self):
        pytest.importorskip("sbx")

    def test_sbx_run_keeps_its_best_policy_saves_loads_and_adapts(self, tmp_path):
        cfg = _tiny(steps=600, backend="sbx", n_envs=2)
        cfg.hyperparams["learning_rate"] = {"linear": [1e-3, 1e-4]}
        cfg.hyperparams["mirror_buffer"] = True
        cfg.keep_best = {"every": 150, "env_kwargs": {}}
        model = train(cfg, tmp_path / "run")
        sel = model.selection
        steps, returns = zip(*sel["history"], strict=True)
        assert sel["best_return"] == max(returns) and sel["best_steps"] == steps[int(np.argmax(returns))]
        # the kept policy is the one in the model: assessed again it scores its recorded return
        import gymnasium as gym

        from ocrl.learning.callbacks import KeepBestPolicy

        kb = KeepBestPolicy(gym.make("ocrl/CartPendulumSwingUp-v0"), every=1, gamma=0.99)
        kb.model = model
        assert kb.assess() == pytest.approx(sel["best_return"], rel=1e-6)
        loaded = load(tmp_path / "run")
        import sbx

        assert isinstance(loaded, sbx.SAC)
        rng = np.random.default_rng(0)
        for _ in range(5):
            obs = swingup_observation(rng.normal(size=4))
            np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0],
                                       model.predict(obs, deterministic=True)[0], rtol=1e-6)
        out = continue_training(tmp_path / "run", tmp_path / "adapt", env_kwargs={"mu": 0.1}, fraction=0.5)
        adapted = load(out, with_buffer=True)
        assert 900 <= adapted.num_timesteps < 900 + 2
        assert type(adapted.replay_buffer).__name__ == "MirroredReplayBuffer"
        assert adapted.replay_buffer.pos == 2 * adapted.num_timesteps // 2  # parent's and new, mirrored, 2 envs
        assert json.loads((out / "run.json").read_text())["config"]["config"]["backend"] == "sbx"

    def test_models_of_one_structure_share_compiled_code_and_learn_the_same(self, tmp_path, monkeypatch):
        """A model loaded after another of the same structure takes its train states' static parts
        (so JAX reuses the compiled update); its training is the same as without them."""
        import jax

        from ocrl.learning import sb3

        cfg = _tiny(steps=300, backend="sbx")
        train(cfg, tmp_path / "run")
        runs = {}
        for name in ("alone", "shared"):
            if name == "alone":
                monkeypatch.setattr(sb3, "_SBX_STATIC", {})
            continue_training(tmp_path / "run", tmp_path / name, env_kwargs={"mu": 0.1}, fraction=0.5)
            runs[name] = load(tmp_path / name)
        assert runs["shared"].policy.actor_state.apply_fn is not None
        first = sb3._SBX_STATIC  # the "shared" run took the static parts of the first model loaded
        assert any(s["actor_state"].apply_fn is runs["shared"].policy.actor_state.apply_fn for s in first.values())
        for a, b in zip(jax.tree_util.tree_leaves(runs["alone"].policy.actor_state.params),
                        jax.tree_util.tree_leaves(runs["shared"].policy.actor_state.params), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    def test_learning_rate_schedule_reaches_sbx_optimisers(self):
        cfg = _tiny(steps=200, backend="sbx")
        cfg.hyperparams["learning_rate"] = {"linear": [1e-3, 1e-4]}
        model = make_algorithm(cfg)
        model.learn(200)
        for state in (model.policy.actor_state, model.policy.qf_state):
            lr = float(state.opt_state.hyperparams["learning_rate"])
            assert 1e-4 * (1 - 1e-6) <= lr < 1.1e-4  # set from the remaining progress before each update (float32)

    def test_critic_learning_rate_maps_to_sbx_qf_learning_rate(self):
        cfg = RLConfig(env="cart_pendulum", algo="td3", steps=200, backend="sbx",
                       hyperparams={**TINY, "critic_learning_rate": 2e-3, "learning_rate": 1e-4})
        model = make_algorithm(cfg)
        assert model.qf_learning_rate == pytest.approx(2e-3)
        with pytest.raises(ValueError, match="critic_learning_rate concerns td3/ddpg, not sac"):
            make_algorithm(
                RLConfig(env="cart_pendulum", backend="sbx", hyperparams={**TINY, "critic_learning_rate": 1e-3})
            )

    def test_fused_exploration_draws_sbx_own_actions(self, monkeypatch):
        """The layer's SAC policy draws its exploring actions in one compiled call; from the same
        key they are SBX's own policy's (key split, then sampled with the new noise key), step by step."""
        from sbx.sac.policies import SACPolicy

        model = make_algorithm(_tiny(backend="sbx"))
        policy = model.policy
        assert type(policy).__name__ == "FusedSACPolicy" and isinstance(policy, SACPolicy)
        obs = np.stack([swingup_observation(x) for x in np.random.default_rng(3).normal(size=(4, 4))])
        obs = obs.astype(np.float32)
        key0 = policy.key
        with monkeypatch.context() as m:  # the fused path never takes SBX's separate key split
            m.setattr(policy, "reset_noise", lambda *a, **k: pytest.fail("SBX's reset_noise was called"))
            fused = [np.asarray(policy._predict(obs)) for _ in range(6)]
        policy.key = key0
        sbx_own = [np.asarray(SACPolicy._predict(policy, obs)) for _ in range(6)]
        np.testing.assert_array_equal(np.array(fused), np.array(sbx_own))
        assert len({a.tobytes() for a in fused}) == 6  # a new draw every step
        # deterministic actions are SBX's own
        np.testing.assert_array_equal(np.asarray(policy._predict(obs, deterministic=True)),
                                      np.asarray(SACPolicy._predict(policy, obs, deterministic=True)))


_POOL_PROBE = r"""
import json, os, sys
mode = sys.argv[1]
if mode == "one-thread":
    from ocrl.learning.jax_cpu import configure_jax_cpu
    started = configure_jax_cpu(1)
    again = configure_jax_cpu(1)
else:
    started = again = None
import jax, jax.numpy as jnp

def cpu():
    out = {}
    for t in os.listdir("/proc/self/task"):
        try:
            f = open(f"/proc/self/task/{t}/stat").read().rsplit(")", 1)[1].split()
            out[t] = int(f[11]) + int(f[12])
        except OSError:
            pass
    return out

f = jax.jit(lambda x: jnp.sum(jnp.sin(x) * jnp.cos(x)))
x = jnp.linspace(0.0, 1.0, 8_000_000)
f(x).block_until_ready()
before = cpu()
for _ in range(20):
    value = float(f(x))
after = cpu()
used = {t: after[t] - before.get(t, 0) for t in after}
total = sum(used.values())
mask = os.sched_getaffinity(0)
print(json.dumps({
    "started": started, "again": again,
    "busy_threads": sum(1 for v in used.values() if v > 0.2 * total),
    "affinity_all": all(os.sched_getaffinity(int(t)) == mask for t in os.listdir("/proc/self/task")),
    "mask": sorted(mask), "value_ok": abs(value - float(jnp.sum(jnp.sin(x) * jnp.cos(x)))) < 1e-3 * abs(value),
}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="CPU affinity is Linux's")
def test_jax_starts_with_one_compute_thread_and_every_cpu_allowed():
    """configure_jax_cpu(1): a large computation runs on one thread (JAX's own pool spreads it over
    the cores), and every thread of the process, JAX's included, may still run on every CPU."""
    pytest.importorskip("jax")
    import os
    import subprocess

    from ocrl.learning.jax_cpu import ONE_THREAD_XLA_FLAGS, configure_jax_cpu

    def probe(mode):  # JAX's own pool with XLA's one-thread flags set, or configure_jax_cpu
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        if mode == "default":
            env["XLA_FLAGS"] = ONE_THREAD_XLA_FLAGS
        out = subprocess.run([sys.executable, "-c", _POOL_PROBE, mode], capture_output=True, text=True, env=env,
                             check=True, timeout=300)
        return json.loads(out.stdout.strip().splitlines()[-1])

    ours = probe("one-thread")
    assert ours["started"] is True and ours["again"] is False  # once per process
    assert ours["busy_threads"] == 1 and ours["affinity_all"] and ours["value_ok"]
    if len(ours["mask"]) >= 2:  # JAX's own pool uses more than one thread for it, the flags notwithstanding
        assert probe("default")["busy_threads"] >= 2
    with pytest.raises(ValueError, match="threads must be >= 1"):
        configure_jax_cpu(0)
