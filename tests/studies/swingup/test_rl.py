"""The Stable-Baselines3 layer: configs, save/load, caching, RL-adapt, the controller adapter, assessment."""

import json

import numpy as np
import pytest

from ocrl.benchmarks.studies.swingup.rl import align_to_reference, evaluate_swingup, rollout_swingup, swingup_config
from ocrl.learning.envs import swingup_observation
from ocrl.learning.sb3 import PolicyController, RLConfig, load_config

TINY = {"learning_starts": 100, "batch_size": 32, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


class _ControllerAsModel:
    """A 'policy' that plays a toolbox controller from the observation (angle from sin/cos)."""

    def __init__(self, controller):
        self.c = controller
        self.num_timesteps = 0
        self.t = 0.0

    def predict(self, obs, deterministic=True):
        from ocrl.learning.envs.cart_pendulum import OBSERVATION_SCALE

        obs = np.asarray(obs, float) * OBSERVATION_SCALE
        phi = np.arctan2(obs[1], obs[2])
        prev = getattr(self, "phi", np.pi)
        self.phi = prev + np.angle(np.exp(1j * (phi - prev)))  # continuous angle, as NMPC needs
        x = np.array([obs[0], self.phi, obs[3], obs[4]], float)
        u = self.c(x, self.t)
        self.t += 0.05
        return np.asarray(u, float) / 150.0, None


@pytest.fixture(scope="module")
def rti():
    from ocrl.benchmarks.studies.swingup.nmpc import nmpc_controller

    return nmpc_controller("rti")


def test_rollout_and_assessment_agree_with_the_closed_loop_simulator(rti):
    """The env-based assessment of a controller gives the same trajectory and regret as the
    toolbox's closed-loop simulator (two code paths: gymnasium env vs simulate_closed_loop)."""
    from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup

    ref = run_nmpc_swingup("rti", mu=0.0)
    ctrl = _ControllerAsModel(rti)
    rti.reset(np.array([0.0, np.pi, 0.0, 0.0]))
    res = evaluate_swingup(None, mu=0.0, model=ctrl)
    np.testing.assert_allclose(np.array(res["x"]), np.array(ref["x"]), atol=1e-6)
    assert abs(res["cost"] - ref["cost"]) < 1e-6 and abs(res["regret"]) < 1e-3
    assert not res["violated"] and not res["mirrored"]
    assert min(res["r2"].values()) > 0.999


def test_mirrored_swingup_is_aligned_and_costs_the_same(rti):
    """A controller swinging to the other side (mirror image) has the same cost; the trajectory is
    returned aligned with OC's direction."""

    class Mirrored:
        def reset(self, x0):
            rti.reset(np.array([-x0[0], 2 * np.pi - x0[1], -x0[2], -x0[3]]))

        def __call__(self, x, t):  # x arrives with the angle unwrapped from pi
            return -rti(np.array([-x[0], 2 * np.pi - x[1], -x[2], -x[3]]), t)

        stats = {}

    rti.reset(np.array([0.0, np.pi, 0.0, 0.0]))
    direct = rollout_swingup(PolicyController(_ControllerAsModel(rti), swingup_observation, 150.0), 0.0)
    mirror = rollout_swingup(Mirrored(), 0.0)
    assert mirror["x"][-1, 1] > np.pi  # it went the other way round
    x, u, flipped = align_to_reference(mirror["x"], mirror["u"], direct["x"])
    assert flipped
    np.testing.assert_allclose(x, direct["x"], atol=1e-6)
    np.testing.assert_allclose(u, direct["u"], atol=1e-4)


def test_cli_train_adapt_eval(tmp_path, capsys):
    """ocrl rl train | adapt | eval end to end on a tiny budget; eval's JSON has the issue's keys."""
    from ocrl.benchmarks.cli import main

    hyper = json.dumps(TINY)
    base, adapted = tmp_path / "base", tmp_path / "adapt"
    assert (
        main(["rl", "train", "--steps", "200", "--seed", "2", "--hyper", hyper, "--out", str(base), "--no-progress"])
        == 0
    )
    cfg = load_config(base)
    assert cfg.seed == 2 and cfg == swingup_config(steps=200, seed=2, **TINY)  # the swing-up baseline's config
    assert (
        main(
            [
                "rl",
                "adapt",
                "--from",
                str(base),
                "--mu",
                "0.1",
                "--fraction",
                "0.5",
                "--out",
                str(adapted),
                "--no-progress",
            ]
        )
        == 0
    )
    assert load_config(adapted).env_kwargs["mu"] == 0.1
    capsys.readouterr()
    assert main(["rl", "eval", "--from", str(adapted), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"cost", "regret", "violated", "x", "u"} <= set(out) and out["mu"] == 0.1
    assert abs(out["regret"] - (out["cost"] - out["oc_cost"])) < 1e-12
    assert main(["rl", "train", "--hyper", "[1]", "--out", str(tmp_path / "x")]) == 2  # named, not a traceback
    assert "--hyper must be a JSON object" in capsys.readouterr().err


class _FixedPolicy:
    """Stands in for an SB3 model: ``bias - gain * (s / 2.4 + s_dot / 5)`` from the observation."""

    def __init__(self, bias, gain=0.0):
        self.bias, self.gain = bias, gain

    def action(self, obs):
        return np.clip(np.array([self.bias - self.gain * (obs[0] + obs[3])], np.float32), -1, 1)

    def predict(self, obs, deterministic=True):
        return self.action(obs), None


def test_keep_best_cost_objective_is_the_task_cost_and_fails_violations():
    """Scored by its cost, an assessment is minus the trajectory cost (3.6) of the episode,
    sum_i gamma^i L(x_i, u_i) T_s with the last state's term and the angle continuous (computed
    here from the task's weights), the cost by which evaluate_swingup measures the regret;
    scored by its return it is the shaped return, which telescopes to minus the sum of
    gamma^k L(x_{k+1}, u_k) plus gamma^K P(x_K) - P(x_0). A run off the track scores -inf."""
    import gymnasium as gym

    from ocrl.learning.callbacks import KeepBestPolicy
    from ocrl.learning.envs import wrap_angle

    g, dt = 0.99, 0.05
    W, V = np.diag([2.0, 1.0, 0.2, 0.5]), 0.0005
    env = gym.make("ocrl/CartPendulumSwingUp-v0")
    by_cost = KeepBestPolicy(env, every=1, gamma=g, objective="cost")
    by_return = KeepBestPolicy(env, every=1, gamma=g)
    policy = _FixedPolicy(0.05, gain=0.5)  # a push, the cart held near the centre: swings, stays on the track
    by_cost.model = by_return.model = policy

    obs, info = env.reset(seed=0)
    xs, fs, shaped_free = [info["x"]], [], 0.0
    for k in range(100):
        obs, _, term, trunc, info = env.step(policy.action(obs))
        assert not term
        xs.append(info["x"])
        fs.append(float(info["u"][0]))
        x = info["x"]
        shaped_free -= g**k * (x @ W @ x + V * fs[-1] ** 2)
    assert trunc
    xc = np.array(xs)
    xc[:, 1] = xc[0, 1] + np.concatenate([[0.0], np.cumsum(wrap_angle(np.diff(xc[:, 1])))])  # continuous angle
    costs = []
    for goal in (0.0, 2 * np.pi):  # upright reached on either side: the cheaper reading counts
        d = xc - [0.0, goal, 0.0, 0.0]
        stage = np.einsum("ki,ij,kj->k", d, W, d)
        stage[:-1] += V * np.array(fs) ** 2
        costs.append(float(np.sum(g ** np.arange(101) * stage) * dt))
    cost_36 = min(costs)
    assert by_cost.assess() == pytest.approx(-cost_36, rel=1e-9)
    # ... the cost by which the regret study measures the policy
    assert evaluate_swingup(None, mu=0.0, model=policy)["cost"] == pytest.approx(cost_36, rel=1e-9)

    def potential(x):
        x = np.array(x, float)
        x[1] = wrap_angle(x[1])
        return -20.0 * np.abs(W @ x).sum()

    expected_return = shaped_free + g**100 * potential(xs[-1]) - potential(xs[0])
    assert by_return.assess() == pytest.approx(expected_return, rel=1e-9)

    by_cost.model = _FixedPolicy(1.0)  # full force one way: off the track within 5 s
    assert by_cost.assess() == -np.inf
    with pytest.raises(TypeError, match="needs a trajectory_cost"):
        kb = KeepBestPolicy(gym.make("ocrl/InvertedPendulum-v0"), every=1, gamma=g, objective="cost")
        kb.model = policy
        kb.assess()
    with pytest.raises(ValueError, match="unknown objective 'regret'"):
        KeepBestPolicy(env, every=1, gamma=g, objective="regret")
    with pytest.raises(ValueError, match="keep_best must be"):
        RLConfig(keep_best={"every": 10, "objective": "regret"})
    assert RLConfig(keep_best={"every": 10, "objective": "cost"}).keep_best["objective"] == "cost"


def test_run_stopped_before_its_schedule_is_the_longer_runs_first_steps():
    """``schedule_steps``: a 400-step run laid out for 600 steps has the 600-step run's learning
    rates and curriculum, so its weights are those of the 600-step run after 400 steps, exactly."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from ocrl.learning.sb3 import train

    class Snapshot(BaseCallback):
        """The actor's weights once the update after ``at`` steps is done (SB3 updates after the
        step's callback, so they are taken at the next step's)."""

        def __init__(self, at):
            super().__init__()
            self.at, self.weights = at, None

        def _on_step(self):
            if self.num_timesteps == self.at + 1:
                self.weights = {k: v.clone() for k, v in self.model.actor.state_dict().items()}
            return True

    long_cfg = swingup_config(steps=600, seed=3, **TINY)
    short_cfg = swingup_config(steps=400, seed=3, schedule_steps=600, **TINY)
    assert short_cfg.start_curriculum == long_cfg.start_curriculum
    assert short_cfg.hyperparams["learning_rate"] == {**long_cfg.hyperparams["learning_rate"], "steps": 600}
    snap = Snapshot(400)
    train(long_cfg, None, callback=snap)
    short = train(short_cfg, None)
    assert short.num_timesteps == 400 and snap.weights is not None
    got = short.actor.state_dict()
    assert all(torch.equal(got[k], snap.weights[k]) for k in got)
    # without the schedule the 400-step run decays faster: other weights
    own = train(swingup_config(steps=400, seed=3, **TINY), None).actor.state_dict()
    assert not all(torch.equal(own[k], snap.weights[k]) for k in own)
