"""The gymnasium environments: SB3's checker, the thesis's reward, shaping, termination and truncation."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import ocrl.learning  # noqa: F401  (registers the environments)
from ocrl import models
from ocrl.learning.envs import CartPendulumSwingUpEnv, InvertedPendulumEnv, swingup_observation, wrap_angle
from ocrl.ocp.problems.swingup import SWINGUP


@pytest.mark.parametrize("env_id", ["ocrl/CartPendulumSwingUp-v0", "ocrl/InvertedPendulum-v0"])
def test_registered_envs_pass_sb3_check_env(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, warn=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert "x" in info


def test_cart_step_is_the_plant_and_the_reward_is_spec():
    """One step equals System.simulate with the plant's mu, and the reward is -L(x',u) + gamma P(x') - P(x)."""
    mu = 0.13
    env = CartPendulumSwingUpEnv(mu=mu)
    obs, info = env.reset()
    x = info["x"]
    obs, r, term, trunc, info = env.step(np.array([0.4]))
    cart = models.get_system("cart_pendulum")
    xn = cart.simulate(x, [60.0], 0.05, p=[mu])
    np.testing.assert_allclose(info["x"][[0, 2, 3]], xn[[0, 2, 3]], rtol=0, atol=1e-12)
    assert np.isclose(np.cos(info["x"][1]), np.cos(xn[1])) and np.isclose(np.sin(info["x"][1]), np.sin(xn[1]))
    # the thesis (Ch. 3.4): L = x'W x' + V u^2 with W = diag(2, 1, 0.2, 0.5), V = 0.0005; angle wrapped
    xw = info["x"].copy()
    L = 2 * xw[0] ** 2 + xw[1] ** 2 + 0.2 * xw[2] ** 2 + 0.5 * xw[3] ** 2 + 0.0005 * 60.0**2
    assert np.isclose(info["cost"], L)
    P = lambda z: -20.0 * (2 * abs(z[0]) + abs(wrap_angle(z[1])) + 0.2 * abs(z[2]) + 0.5 * abs(z[3]))  # noqa: E731
    assert np.isclose(r, -L + 0.99 * P(info["x"]) - P(x))
    assert not term and not trunc and not info["violated"]
    np.testing.assert_allclose(obs, swingup_observation(info["x"]), atol=1e-7)


def test_compiled_plant_steps_as_simulate_does():
    """With ``compiled_plant`` the episode is System.simulate's to rounding (the same actions)."""
    a, b = CartPendulumSwingUpEnv(mu=0.1), CartPendulumSwingUpEnv(mu=0.1, compiled_plant=True)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        act = rng.uniform(-1, 1, 1)
        oa, ra, ta, _, ia = a.step(act)
        ob, rb, tb, _, ib = b.step(act)
        np.testing.assert_allclose(ib["x"], ia["x"], rtol=1e-9, atol=1e-9)
        assert rb == pytest.approx(ra, rel=1e-9, abs=1e-9) and ta == tb


def test_shaping_telescopes_over_an_episode():
    """Potential-based shaping adds exactly gamma^K P(x_K) - P(x_0) to the discounted return."""
    env = CartPendulumSwingUpEnv(mu=0.05)
    _, info = env.reset()
    x0 = info["x"]
    rng = np.random.default_rng(0)
    total, k = 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 1))
        total += 0.99**k * (r + info["cost"])
        k += 1
        if term or trunc:
            break
    assert trunc and not term and k == 100
    assert np.isclose(total, 0.99**k * env.potential(info["x"]) - env.potential(x0), rtol=1e-10, atol=1e-9)


def test_leaving_the_cart_limits_ends_the_episode_with_minus_1000():
    env = CartPendulumSwingUpEnv()
    env.reset()
    steps = 0
    for _ in range(100):
        _, r, term, trunc, info = env.step(np.array([1.0]))
        steps += 1
        if term:
            break
    assert term and not trunc and r == -1000.0 and info["violated"] and abs(info["x"][0]) > 2.4
    assert steps < 100


def test_time_out_truncates_after_5_s_and_the_start_is_the_spec_state():
    env = CartPendulumSwingUpEnv()
    _, info = env.reset()
    np.testing.assert_array_equal(info["x"], SWINGUP.x0)
    flags = [env.step(np.zeros(1))[2:4] for _ in range(100)]
    assert all(not t for t, _ in flags) and [tr for _, tr in flags] == [False] * 99 + [True]


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="mu must be"):
        CartPendulumSwingUpEnv(mu=-0.1)
    env = CartPendulumSwingUpEnv()
    env.reset()
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="added_mass"):
        InvertedPendulumEnv(added_mass=-1.0)


def test_inverted_pendulum_reward_and_weak_motor():
    """Ch. 5 reward on the next state; 3 V held cannot swing the pendulum up in one go (thesis Ch. 5.5.1): with the
    motor's back-EMF damping it stalls well below the top (it does pass the horizontal)."""
    env = InvertedPendulumEnv()
    _, info = env.reset()
    phis = []
    for _ in range(60):
        _, r, term, trunc, info = env.step(np.array([1.0]))
        phi, phid = wrap_angle(info["x"][0]), info["x"][1]
        assert np.isclose(r, -5 * phi**2 - 0.1 * phid**2 - 0.01 * 9.0)
        phis.append(abs(phi))
    assert min(phis) > np.pi / 3  # never within 60 degrees of upright with constant full voltage
    heavy = InvertedPendulumEnv(added_mass=0.035)
    assert heavy.plant_options is not None and heavy.max_steps == 400


def test_exploring_starts_cover_the_state_box_and_keep_the_fixed_start():
    env = CartPendulumSwingUpEnv(random_start_prob=0.5, seed=0)
    starts = np.array([env.reset()[1]["x"] for _ in range(400)])
    fixed = np.all(starts == SWINGUP.x0, axis=1)
    assert 0.4 < fixed.mean() < 0.6  # about half start hanging at rest
    rand = starts[~fixed]
    assert np.all(np.abs(rand[:, 0]) <= 1.0) and np.all(np.abs(rand[:, 3]) <= 2.0)
    assert np.any(np.abs(rand[:, 1]) < 0.3)  # some start near upright
    assert np.all(CartPendulumSwingUpEnv().reset()[1]["x"] == SWINGUP.x0)
    with pytest.raises(ValueError, match="random_start_prob"):
        CartPendulumSwingUpEnv(random_start_prob=1.5)


def test_random_start_box_is_respected_and_checked():
    env = CartPendulumSwingUpEnv(random_start_prob=1.0, random_start_box=(0.2, 0.5, 0.0, 0.1), seed=1)
    starts = np.array([env.reset()[1]["x"] for _ in range(200)])
    assert np.all(np.abs(starts) <= np.array([0.2, 0.5, 0.0, 0.1]) + 1e-12)
    assert starts[:, 1].max() > 0.4 and starts[:, 1].min() < -0.4  # the whole box is used
    with pytest.raises(ValueError, match="random_start_box"):
        CartPendulumSwingUpEnv(random_start_box=(3.0, 1.0, 1.0, 1.0))  # outside the cart limits
    env.set_start_box([1.0, 3.0, 1.0, 4.0])  # what a start-state curriculum does between resets
    wider = np.array([env.reset()[1]["x"] for _ in range(200)])
    assert np.abs(wider[:, 1]).max() > 2.0 and np.abs(wider[:, 3]).max() > 2.0
    for bad in ([1.0, 1.0, 1.0], [1.0, np.nan, 1.0, 1.0], [-0.1, 1.0, 1.0, 1.0]):
        with pytest.raises(ValueError, match="random_start_box must be 4 half-widths"):
            env.set_start_box(bad)


def test_observation_is_the_scaled_state_with_the_angle_as_sine_and_cosine():
    from ocrl.learning.envs.cart_pendulum import OBSERVATION_SCALE

    x = np.array([1.2, 2.5, -3.0, 7.0])
    obs = swingup_observation(x)
    np.testing.assert_allclose(obs * OBSERVATION_SCALE, [1.2, np.sin(2.5), np.cos(2.5), -3.0, 7.0], rtol=1e-6)
    np.testing.assert_allclose(swingup_observation(x + [0, 2 * np.pi, 0, 0]), obs, atol=1e-6)  # periodic


def test_mirror_signs_are_a_symmetry_of_the_swingup_plant_and_reward(rng):
    """Stepping the mirrored state with the mirrored action gives the mirrored observation and the
    same reward (checked on the simulator, not assumed), so mirrored replay transitions are real ones."""
    obs_sign, act_sign = CartPendulumSwingUpEnv.mirror_signs
    env, twin = CartPendulumSwingUpEnv(mu=0.07), CartPendulumSwingUpEnv(mu=0.07)
    for _ in range(20):
        x = rng.uniform([-2.0, -np.pi, -3.0, -8.0], [2.0, np.pi, 3.0, 8.0])
        a = rng.uniform(-1.0, 1.0, size=1)
        o, _ = env.reset(options={"x0": x})
        om, _ = twin.reset(options={"x0": x * np.array([-1, -1, -1, -1])})
        np.testing.assert_allclose(om, o * obs_sign, atol=1e-6)
        o1, r1, term1, _, _ = env.step(a)
        o2, r2, term2, _, _ = twin.step(a * act_sign)
        np.testing.assert_allclose(o2, o1 * obs_sign, atol=1e-5)
        assert r2 == pytest.approx(r1, rel=1e-9, abs=1e-9)
        assert term1 == term2
