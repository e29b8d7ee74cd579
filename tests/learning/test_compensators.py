"""RL compensators beside NMPC (Ch. 4): the compensated controller, the training environment's
rewards (CAL, MPML) and the thesis's autoregressive exploration noise."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import ocrl.learning  # noqa: F401  (registers the environments)
from ocrl.learning.compensators import CompensatedController
from ocrl.learning.envs.leo_squat import LeoSquatCompensationEnv, squat_observation
from ocrl.learning.exploration import AR1ActionNoise
from ocrl.ocp.problems.squat import squat_functions, squat_system


@pytest.fixture(scope="module")
def leo_pd():
    return squat_system()


def test_ar1_noise_has_the_stationary_spread_and_memory_of_its_recursion():
    sigma, rho = 0.3, 0.5
    noise = AR1ActionNoise(sigma, size=2, rho=rho, seed=0)
    z = np.array([noise() for _ in range(200_000)])
    # du_{k+1} = rho du_k + N(0, sigma^2): var = sigma^2 / (1 - rho^2), lag-1 autocorrelation rho
    np.testing.assert_allclose(z.std(axis=0), sigma / np.sqrt(1 - rho**2), rtol=0.02)
    for j in range(2):
        r1 = np.corrcoef(z[1:, j], z[:-1, j])[0, 1]
        assert r1 == pytest.approx(rho, abs=0.01)
    noise.reset()
    assert np.all(noise._du == 0)
    with pytest.raises(ValueError, match="rho"):
        AR1ActionNoise(0.1, 1, rho=1.0)
    with pytest.raises(ValueError, match="sigma"):
        AR1ActionNoise(-0.1, 1)


def test_compensation_adds_and_the_total_is_clipped(leo_pd):
    class Fixed:
        def __init__(self, u):
            self.u = np.asarray(u, float)
            self.stats = {"status": "ok", "success": True, "iterations": 0}

        def reset(self, x0):
            pass

        def __call__(self, x, t):
            return self.u

    c = CompensatedController(Fixed([1.0, 9.5, -2.0]), lambda obs: np.array([0.1, 0.2, -2.0]), u_rl_max=5.0,
                              nu=3, u_max=10.0)
    x = np.r_[np.zeros(8), 0.35]
    np.testing.assert_allclose(c(x, 0.0), [1.5, 10.0, -7.0])  # 9.5 + 1.0 clipped; action -2 clipped to -1
    with pytest.raises(ValueError, match="mode"):
        CompensatedController(Fixed([0, 0, 0]), lambda o: o, mode="dpg", nu=3, u_max=10.0)
    with pytest.raises(ValueError, match="how many controls"):
        CompensatedController(Fixed([0, 0, 0]), lambda o: o)
    with pytest.raises(ValueError, match="give the control bounds"):
        CompensatedController(None, lambda o: o, mode="rl", nu=3)
    with pytest.raises(ValueError, match="nominal=None"):
        CompensatedController(None, lambda o: o, mode="cal")
    with pytest.raises(ValueError, match="9 entries"):
        squat_observation(np.zeros(8))


@pytest.mark.slow
def test_env_passes_check_env_and_its_rewards_are_cal_and_mpml(leo_pd):
    fn = squat_functions(leo_pd)
    for mode in ("cal", "mpml"):
        env = gym.make("ocrl/LeoSquatCompensation-v0", mode=mode, plant="coulomb")
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=3, options={"start": "upper"})
        assert obs[-1] == pytest.approx(-1.0)  # started at the upper setpoint, aiming at the lower
        for _ in range(5):
            x = env.unwrapped.episode.x.copy()
            h_bar = env.unwrapped.episode.h_bar
            obs, r, term, trunc, info = env.step(np.array([0.02, -0.01, 0.0]))
            np.testing.assert_allclose(info["u"], np.clip(info["u_nominal"] + info["u_rl"], -10, 10))
            if mode == "cal":
                assert r == pytest.approx(-float(fn["L"](info["x"], info["u"], h_bar)), rel=1e-12)
            else:
                pred = leo_pd.simulate(x, info["u_nominal"], 1 / 30)  # ideal model, nominal control
                assert r == pytest.approx(-np.linalg.norm(info["x"][:3] - pred[:3]), rel=1e-9)
                assert r < 0  # the Coulomb plant does not do what the model predicts
    # on the ideal plant without compensation the model is exact: no mismatch at all
    env = LeoSquatCompensationEnv(mode="mpml", plant="ideal", seed=0)
    rewards = [env.step(np.zeros(3))[1] for _ in range(10)]
    assert max(abs(r) for r in rewards) < 1e-12


def test_plain_rl_without_the_nmpc_falls_when_it_does_nothing():
    """Without NMPC nothing holds Leo up: zero voltage lets it collapse (the fall ends the episode)."""
    env = LeoSquatCompensationEnv(mode="rl", plant="coulomb", seed=0, fall_reward=-1.0)
    env.reset(options={"start": "upper"})
    steps, term = 0, False
    while not term and steps < 450:
        _, r, term, trunc, info = env.step(np.zeros(3))
        steps += 1
    assert term and info["fell"] and r < -1.0 + 1e-9 and steps < 200


def test_safety_monitor_counts_what_the_environment_reports():
    """SafetyMonitor's falls and violations equal an independent count taken inside the env."""
    from ocrl.learning.callbacks import SafetyMonitor
    from ocrl.learning.sb3 import RLConfig, make_algorithm

    class Counting(gym.Wrapper):
        falls = violations = 0

        def step(self, action):
            out = super().step(action)
            Counting.falls += int(out[4]["fell"])
            Counting.violations += int(out[4]["violated"])
            return out

    cfg = RLConfig(
        env="ocrl/LeoSquatCompensation-v0", env_kwargs={"mode": "rl", "plant": "coulomb"}, algo="td3", steps=400,
        seed=0, hyperparams={"learning_starts": 1000, "policy_kwargs": {"net_arch": [8]}},
    )
    env = Counting(gym.make(cfg.env, **cfg.env_kwargs))
    model = make_algorithm(cfg, env)
    mon = SafetyMonitor()
    model.learn(400, callback=mon)
    assert mon.falls == Counting.falls and mon.violations == Counting.violations
    assert mon.falls >= 1  # random voltages without NMPC: Leo falls within 400 steps
    assert mon.episodes >= mon.falls and mon.history[-1][1] == mon.falls


@pytest.mark.slow
def test_split_at_switch_ends_a_learner_episode_per_reach_without_touching_the_plant():
    """With ``split_at_switch`` a setpoint switch truncates the episode (observation with the setpoint
    just reached, for bootstrapping) and reset() goes on from the same state: the plant trajectory is
    the one of the unsplit environment, step for step."""
    split = LeoSquatCompensationEnv(mode="cal", plant="ideal", split_at_switch=True)
    plain = LeoSquatCompensationEnv(mode="cal", plant="ideal")
    for env in (split, plain):
        env.reset(seed=0, options={"start": "lower"})
    cuts = 0
    for _ in range(140):  # the ideal NMPC reaches both setpoints within 4.7 s
        o1, r1, te1, tr1, i1 = split.step(np.zeros(3))
        o2, r2, te2, tr2, i2 = plain.step(np.zeros(3))
        np.testing.assert_array_equal(i1["x"], i2["x"])
        assert r1 == r2 and not te1 and not tr2
        assert tr1 == i2["switched"]
        if tr1:
            cuts += 1
            assert o1[-1] == -o2[-1]  # the truncating observation keeps the setpoint just reached
            o_reset, info = split.reset()
            assert info["start"] == "continued"
            np.testing.assert_array_equal(o_reset, o2)  # then the new setpoint, same plant state
        else:
            np.testing.assert_array_equal(o1, o2)
    assert cuts >= 2
    # an explicit start still starts a new squat episode
    split.reset(options={"start": "upper"})
    assert split.episode.k == 0


@pytest.mark.slow
def test_heating_plant_puts_the_knee_temperature_into_the_rl_state():
    env = LeoSquatCompensationEnv(mode="mpml", plant="coulomb+thermal", seed=0)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(options={"start": "lower", "temperature": 45.0})
    assert obs.shape == (10,) and obs[-1] == pytest.approx((45.0 - 25.0) / 20.0)
    for _ in range(3):
        obs, *_, info = env.step(np.zeros(3))
    assert obs[-1] == pytest.approx((info["temperature"][1] - 25.0) / 20.0, rel=1e-6)
    assert LeoSquatCompensationEnv(mode="mpml", plant="coulomb").observation_space.shape == (9,)


def test_a_compensated_controller_takes_missing_measurements_and_reports_the_loops_phases():
    """A NaN entry is filled before the policy sees its observation (the nominal LQR has no model:
    the entry's last value is held); the stats are the one vocabulary, with the nominal's feedback
    and preparation as the loop's."""
    from ocrl.ocp import STANDARD_STATS, LinearFeedback

    nominal = LinearFeedback([[1.0, 2.0]], u_min=[-5.0], u_max=[5.0])
    seen = []
    ctrl = CompensatedController(nominal, lambda obs: (seen.append(np.array(obs)), np.array([0.5]))[1], mode="cal",
                                 u_rl_max=1.0)
    ctrl.reset(np.zeros(2))
    u_ok = ctrl(np.array([0.2, -0.1]), 0.0)
    u_nan = ctrl(np.array([np.nan, -0.3]), 0.02)
    assert np.all(np.isfinite(seen[-1])) and seen[-1].tolist() == [0.2, -0.3]  # the held 0.2
    np.testing.assert_allclose(u_nan, nominal.clip(-np.array([[1.0, 2.0]]) @ [0.2, -0.3]) + 0.5)
    np.testing.assert_allclose(u_ok, -(0.2 - 0.2) + 0.5)
    st = ctrl.stats
    assert set(STANDARD_STATS) <= set(st) and st["measurement"] == "partial"
    assert st["preparation_ms"] == 0.0 and st["feedback_ms"] >= st["policy_ms"]


def test_a_policy_controller_holds_the_last_value_of_a_missing_entry():
    """A policy has no model to predict with: a missing entry keeps its last finite value."""
    from ocrl.learning.sb3 import PolicyController
    from ocrl.ocp import STANDARD_STATS

    class Echo:  # a "policy" acting with its first observation entry
        def predict(self, obs, deterministic=True):
            return np.array([obs[0]]), None

    pc = PolicyController(Echo(), observe=lambda x: x, u_scale=2.0)
    pc.reset([0.25, 0.0])
    assert pc([np.nan, 1.0], 0.0).tolist() == [0.5] and pc.stats["measurement"] == "partial"  # from reset's x0
    assert pc([0.4, 1.0], 0.02).tolist() == [0.8] and pc.stats["measurement"] == "ok"
    assert pc([np.inf, np.nan], 0.04).tolist() == [0.8] and pc.stats["measurement"] == "missing"
    assert set(STANDARD_STATS) <= set(pc.stats)
