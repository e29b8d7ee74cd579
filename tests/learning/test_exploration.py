"""Ch. 2 exploration strategies on the discrete Leo action grid, and the thesis OU noises for SB3."""

import math

import numpy as np
import pytest
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise

from ocrl.learning.exploration import (
    STRATEGIES,
    TABLE_2_1,
    ActionGrid,
    EpsilonOUNoise,
    ThesisOUNoise,
    make_strategy,
)

THESIS_VOLTS = np.array([-10.7, -7.1333333, -3.5666667, 0.0, 3.5666667, 7.1333333, 10.7])


@pytest.fixture(scope="module")
def grid():
    return ActionGrid()


def binomial_ok(k, n, p, z=4.5):
    """``k`` successes in ``n`` trials are within ``z`` standard deviations of a Binomial(n, p)."""
    return abs(k - n * p) <= z * np.sqrt(n * p * (1 - p))


def run(strategy, n, seed=0, q_seed=1):
    """Execute ``n`` steps with i.i.d. random action values; returns actions, q's, exploratory flags."""
    rng, qrng = np.random.default_rng(seed), np.random.default_rng(q_seed)
    qs = qrng.random((n, strategy.grid.n_actions))
    acts = np.empty(n, int)
    expl = np.empty(n, bool)
    for k in range(n):
        acts[k] = strategy.select(qs[k], rng)
        expl[k] = strategy.exploratory
    return acts, qs, expl


def box_argmax(grid, q, prev, delta):
    """Brute force: best action whose every joint is within ``delta`` indices of ``prev``."""
    inside = np.all(np.abs(grid.joint_index - grid.joint_index[prev]) <= delta, axis=1)
    return int(np.flatnonzero(inside)[np.argmax(q[inside])])


# ---------------------------------------------------------------------------------------------- grid


def test_grid_is_the_thesis_voltage_set_and_indexes_round_trip(grid):
    np.testing.assert_allclose(grid.values, THESIS_VOLTS, atol=1e-6)
    assert grid.n_actions == 343 and grid.actions.shape == (343, 3) and grid.joint_index.shape == (343, 3)
    assert grid.step == pytest.approx(21.4 / 6)
    for f in range(grid.n_actions):
        assert grid.flat(grid.joint_index[f]) == f
        np.testing.assert_array_equal(grid.nearest(grid.actions[f]), grid.joint_index[f])
    assert grid.flat((1, 2, 3)) == 1 * 49 + 2 * 7 + 3
    np.testing.assert_allclose(grid.actions[grid.flat((0, 3, 6))], [-10.7, 0.0, 10.7])


def test_nearest_rounds_to_the_closest_voltage_and_clips(grid):
    h = grid.step / 2
    np.testing.assert_array_equal(grid.nearest([0.0, h - 1e-6, h + 1e-6]), [3, 3, 4])
    np.testing.assert_array_equal(grid.nearest([-50.0, 50.0, -10.0]), [0, 6, 0])
    np.testing.assert_array_equal(grid.nearest([-np.inf, np.inf, 7.0]), [0, 6, 5])
    # against an independent brute-force argmin on many random voltages
    v = np.random.default_rng(0).uniform(-15, 15, (500, 3))
    np.testing.assert_array_equal(grid.nearest(v), np.abs(v[..., None] - grid.values).argmin(-1))


def test_neighbourhood_sizes_and_membership(grid):
    centre, corner, edge = grid.flat((3, 3, 3)), grid.flat((0, 6, 0)), grid.flat((0, 3, 3))
    assert grid.neighbourhood(centre, 1).size == 27
    assert grid.neighbourhood(corner, 1).size == 8
    assert grid.neighbourhood(edge, 1).size == 18
    assert grid.neighbourhood(centre, 2).size == 125
    assert grid.neighbourhood(corner, 2).size == 27
    assert grid.neighbourhood(centre, 0).tolist() == [centre]
    assert grid.neighbourhood(centre, 10).size == 343
    for f in (centre, corner, edge, 17, 200):
        for d in (1, 2):
            expected = np.flatnonzero(np.all(np.abs(grid.joint_index - grid.joint_index[f]) <= d, axis=1))
            np.testing.assert_array_equal(grid.neighbourhood(f, d), expected)


def test_grid_rejects_bad_input(grid):
    with pytest.raises(ValueError, match="evenly spaced"):
        ActionGrid([0.0, 1.0, 3.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        ActionGrid([1.0, 0.0, -1.0])
    with pytest.raises(ValueError, match="n_joints"):
        ActionGrid(n_joints=0)
    with pytest.raises(ValueError, match="joint_idx"):
        grid.flat((0, 7, 0))
    with pytest.raises(ValueError, match="joint_idx"):
        grid.flat((0, 1))
    with pytest.raises(ValueError, match="NaN"):
        grid.nearest([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="flat_index"):
        grid.neighbourhood(343, 1)
    with pytest.raises(ValueError, match="delta"):
        grid.neighbourhood(0, -1)


# ------------------------------------------------------------------------------------- registry


def test_make_strategy_uses_table_2_1_and_accepts_its_own_entries(grid):
    assert set(TABLE_2_1) == set(STRATEGIES)
    assert TABLE_2_1["pada"]["du"] == pytest.approx(grid.step, abs=0.005)
    for name in STRATEGIES:
        s = make_strategy(name, grid)
        assert s.name == name
        for k, v in s.params.items():
            np.testing.assert_allclose(v, TABLE_2_1[name][k], rtol=0, atol=1e-12, err_msg=f"{name}.{k}")
        assert make_strategy(name, grid, **TABLE_2_1[name]).params.keys() == s.params.keys()
    assert make_strategy("pada2", grid).delta == 2
    np.testing.assert_allclose(make_strategy("ou", grid).scale, 10.7)  # C_u
    assert make_strategy("PADA-2", grid).name == "pada2" and make_strategy("ε-OU", grid).name == "eou"
    assert make_strategy("egreedy", grid, epsilon=0.3).epsilon == 0.3


def test_make_strategy_and_constructors_reject_bad_input(grid):
    with pytest.raises(ValueError, match=r"unknown exploration strategy 'padda'.*did you mean 'pada'"):
        make_strategy("padda", grid)
    with pytest.raises(ValueError, match="greedy.*egreedy.*acou"):
        make_strategy("softmax", grid)
    with pytest.raises(ValueError, match=r"takes no parameter\(s\) \['sigma'\]"):
        make_strategy("pada", grid, sigma=0.1)
    with pytest.raises(ValueError, match="epsilon"):
        make_strategy("egreedy", grid, epsilon=-0.1)
    with pytest.raises(ValueError, match="epsilon"):
        make_strategy("acou", grid, epsilon=1.5)
    with pytest.raises(ValueError, match="sigma"):
        make_strategy("ou", grid, sigma=-1.0)
    with pytest.raises(ValueError, match="theta"):
        make_strategy("eou", grid, theta=2.0)
    with pytest.raises(ValueError, match="delta"):
        make_strategy("pada", grid, delta=1.5)
    with pytest.raises(ValueError, match="du"):
        make_strategy("pada", grid, du=7.0)
    with pytest.raises(ValueError, match="grid"):
        make_strategy("ou", np.linspace(-1, 1, 7))


def test_select_rejects_bad_q_and_swap_bad_permutations(grid):
    s, rng = make_strategy("pada", grid), np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"q must have shape \(343,\).*\(7, 7, 7\)"):
        s.select(np.zeros((7, 7, 7)), rng)
    with pytest.raises(ValueError, match="q must have shape"):
        s.select(np.zeros(342), rng)
    q = np.zeros(343)
    q[5] = np.nan
    with pytest.raises(ValueError, match="q must be finite.*first 5"):
        s.select(q, rng)
    with pytest.raises(TypeError, match="Generator"):
        s.select(np.zeros(343), 0)
    with pytest.raises(ValueError, match="permutation"):
        s.swap((0, 0, 2))
    with pytest.raises(ValueError, match="zero"):
        s.swap((1, 0, 2), zero=(3,))


# ------------------------------------------------------------------------------ discrete strategies


def test_greedy_picks_the_argmax_and_breaks_ties_uniformly(grid):
    s = make_strategy("greedy", grid)
    acts, qs, expl = run(s, 300)
    np.testing.assert_array_equal(acts, qs.argmax(axis=1))
    assert not expl.any()
    # four tied maxima: each is chosen about a quarter of the time
    q = np.zeros(343)
    tied = [3, 100, 171, 342]
    q[tied] = 1.0
    rng = np.random.default_rng(2)
    picks = np.array([s.select(q, rng) for _ in range(4000)])
    assert set(picks) == set(tied)
    for t in tied:
        assert binomial_ok((picks == t).sum(), 4000, 0.25)


def test_epsilon_greedy_explores_a_fraction_epsilon_uniformly_over_all_actions(grid):
    eps, n = 0.05, 10_000
    acts, qs, expl = run(make_strategy("egreedy", grid), n, seed=3)
    greedy = qs.argmax(axis=1)
    assert binomial_ok(expl.sum(), n, eps)
    np.testing.assert_array_equal(acts[~expl], greedy[~expl])
    # epsilon = 1: uniform over all 343 actions (chi-square with 342 dof: mean 342, sd 26)
    acts, _, _ = run(make_strategy("egreedy", grid, epsilon=1.0), 343 * 60, seed=4)
    counts = np.bincount(acts, minlength=343)
    chi2 = ((counts - 60) ** 2 / 60).sum()
    assert 342 - 6 * 26 < chi2 < 342 + 6 * 26


@pytest.mark.parametrize("name, delta", [("pada", 1), ("pada2", 2)])
def test_pada_stays_within_delta_grid_steps_of_the_previous_action(grid, name, delta):
    s = make_strategy(name, grid)
    acts, qs, expl = run(s, 2000, seed=5)
    jumps = np.abs(np.diff(grid.joint_index[acts], axis=0))
    assert jumps.max() == delta  # never further, and the whole box is used
    # random picks (not the best in the box) on a fraction eps (1 - 1/|box|) of the steps
    eps = TABLE_2_1[name]["epsilon"]
    off = [acts[k] != box_argmax(grid, qs[k], acts[k - 1], delta) for k in range(1, 2000)]
    p = np.array([eps * (1 - 1 / grid.neighbourhood(int(a), delta).size) for a in acts[:-1]])
    assert abs(np.sum(off) - p.sum()) <= 4.5 * np.sqrt(np.sum(p * (1 - p)))
    assert np.all(expl[1:][off])
    # with epsilon = 0 every action is the argmax inside the box around the previous one
    s = make_strategy(name, grid, epsilon=0.0)
    acts, qs, _ = run(s, 300, seed=6)
    assert acts[0] == qs[0].argmax()  # the first action of an episode is unconstrained
    for k in range(1, 300):
        assert acts[k] == box_argmax(grid, qs[k], acts[k - 1], delta)
    # reset: the next action is unconstrained again, previous action 0 V
    s.reset()
    assert s.previous_action == grid.flat((3, 3, 3))
    q = np.zeros(343)
    q[0] = 1.0
    assert s.select(q, np.random.default_rng(0)) == 0


def test_pada_exploration_is_uniform_over_the_box(grid):
    """1/3 per joint for an interior previous index (GRL's round(uniform) would give 1/4, 1/2, 1/4)."""
    acts, _, _ = run(make_strategy("pada", grid, epsilon=1.0), 4000, seed=7)
    prev, nxt = grid.joint_index[acts[:-1]], grid.joint_index[acts[1:]]
    interior = (prev > 0) & (prev < 6)
    d = (nxt - prev)[interior]
    for step in (-1, 0, 1):
        assert (d == step).mean() == pytest.approx(1 / 3, abs=0.03)
    edge = prev == 0
    assert (nxt[edge] == 0).mean() == pytest.approx(1 / 2, abs=0.04)


def test_epsilon_pada_is_greedy_or_a_random_neighbour(grid):
    eps, n = 0.2, 4000
    acts, qs, expl = run(make_strategy("epada", grid, epsilon=eps), n, seed=8)
    assert binomial_ok(expl.sum(), n, eps)
    np.testing.assert_array_equal(acts[~expl], qs.argmax(1)[~expl])
    k = np.flatnonzero(expl[1:]) + 1
    assert np.abs(grid.joint_index[acts[k]] - grid.joint_index[acts[k - 1]]).max() == 1


def test_ou_process_has_the_stationary_spread_and_memory_of_its_recursion():
    sigma, theta, m0 = 0.3, 0.1, 0.5
    noise = ThesisOUNoise(sigma, size=2, theta=theta, m0=m0, scale=2.0, seed=0)
    assert isinstance(noise, ActionNoise)
    z = np.array([noise() for _ in range(100_000)]) / 2.0
    assert z.dtype == np.float32
    z = z[1000:]  # m starts at m0, its mean; drop the short transient of the variance
    np.testing.assert_allclose(z.mean(axis=0), m0, atol=0.05)
    np.testing.assert_allclose(z.std(axis=0), sigma / np.sqrt(2 * theta - theta**2), rtol=0.03)
    for j in range(2):
        assert np.corrcoef(z[1:, j], z[:-1, j])[0, 1] == pytest.approx(1 - theta, abs=0.01)
    noise.reset()
    np.testing.assert_array_equal(noise.m, [m0, m0])
    # the exact recursion with the generator's draws
    noise, rng = ThesisOUNoise([0.1, 0.2], 2, theta=0.05, m0=[1.0, -1.0], scale=3.0, seed=9), np.random.default_rng(9)
    m = np.array([1.0, -1.0])
    for _ in range(5):
        m = m + 0.05 * (np.array([1.0, -1.0]) - m) + np.array([0.1, 0.2]) * rng.standard_normal(2)
        np.testing.assert_allclose(noise(), 3.0 * m, rtol=1e-6)


def test_epsilon_ou_noise_evolves_every_call_and_is_applied_with_probability_epsilon():
    eps, theta, sigma, n = 0.1, 0.1, 0.2, 20_000
    noise = EpsilonOUNoise(sigma, size=1, epsilon=eps, theta=theta, seed=1)
    out, m, expl = np.empty(n), np.empty(n), np.empty(n, bool)
    for k in range(n):
        out[k] = noise()[0]
        m[k], expl[k] = noise.m[0], noise.exploratory
    assert binomial_ok(expl.sum(), n, eps)
    assert np.all(out[~expl] == 0) and np.allclose(out[expl], m[expl], atol=1e-6)
    # m moves on every call: lag-1 autocorrelation 1 - theta (not ~1 - eps theta)
    assert np.corrcoef(m[1:], m[:-1])[0, 1] == pytest.approx(1 - theta, abs=0.02)
    # independent copies per env, as SB3 wants them
    vec = VectorizedActionNoise(EpsilonOUNoise(sigma, 2, epsilon=1.0, seed=0), n_envs=2)
    assert vec().shape == (2, 2)
    with pytest.raises(ValueError, match="epsilon"):
        EpsilonOUNoise(0.1, 1, epsilon=-0.01)
    with pytest.raises(ValueError, match="sigma"):
        ThesisOUNoise(-0.1, 1)
    with pytest.raises(ValueError, match="theta"):
        ThesisOUNoise(0.1, 1, theta=1.5)


def test_ou_with_zero_sigma_is_greedy_and_otherwise_the_nearest_to_greedy_plus_scaled_noise(grid):
    acts, qs, expl = run(make_strategy("ou", grid, sigma=0.0), 300, seed=10)
    np.testing.assert_array_equal(acts, qs.argmax(1))
    assert not expl.any()
    s = make_strategy("ou", grid, sigma=0.05, theta=0.1)
    rng, qrng = np.random.default_rng(11), np.random.default_rng(12)
    ms = []
    for _ in range(3000):
        q = qrng.random(343)
        a = s.select(q, rng)
        target = grid.actions[q.argmax()] + 10.7 * s.m
        expected = np.abs(np.clip(target, -10.7, 10.7)[:, None] - grid.values).argmin(1)
        np.testing.assert_array_equal(grid.joint_index[a], expected)
        ms.append(s.m)
    ms = np.array(ms)[300:]
    np.testing.assert_allclose(ms.std(0), 0.05 / np.sqrt(0.19), rtol=0.15)
    s.reset()
    np.testing.assert_array_equal(s.m, 0.0)


def test_epsilon_ou_adds_the_noise_on_a_fraction_epsilon_of_the_steps(grid):
    eps, n = 0.1, 5000
    s = make_strategy("eou", grid, epsilon=eps, sigma=0.05, theta=0.1)
    rng, qrng = np.random.default_rng(13), np.random.default_rng(14)
    ms, expl, acts, greedy = [], [], [], []
    for _ in range(n):
        q = qrng.random(343)
        acts.append(s.select(q, rng))
        ms.append(s.m)
        expl.append(s.exploratory)
        greedy.append(q.argmax())
    expl, acts, greedy, ms = map(np.array, (expl, acts, greedy, ms))
    assert binomial_ok(expl.sum(), n, eps)
    np.testing.assert_array_equal(acts[~expl], greedy[~expl])
    # on exploratory steps: the nearest grid action to greedy + C_u m, per joint
    target = np.clip(grid.actions[greedy[expl]] + 10.7 * ms[expl], -10.7, 10.7)
    np.testing.assert_array_equal(grid.joint_index[acts[expl]], np.abs(target[..., None] - grid.values).argmin(-1))
    assert np.mean(acts[expl] != greedy[expl]) > 0.2  # m's stationary std, 1.2 V, moves a fair share of them
    ms = ms[:, 0]
    assert np.corrcoef(ms[1:], ms[:-1])[0, 1] == pytest.approx(0.9, abs=0.03)  # m evolves every step


def test_ou_pada_limiting_cases(grid):
    # sigma = 0, m0 = 0: PADA with epsilon = 0
    acts, qs, expl = run(make_strategy("oupada", grid, sigma=0.0), 300, seed=15)
    assert acts[0] == qs[0].argmax()
    for k in range(1, 300):
        assert acts[k] == box_argmax(grid, qs[k], acts[k - 1], 1)
    # theta = 1, sigma = 0: m = m0 at every step, a constant shift of two grid steps that leaves the
    # neighbourhood; the shifted action is the next step's previous action
    s = make_strategy("oupada", grid, sigma=0.0, theta=1.0, m0=2 * grid.step / 10.7)
    rng, qrng = np.random.default_rng(16), np.random.default_rng(17)
    prev = None
    for k in range(200):
        q = qrng.random(343)
        a = s.select(q, rng)
        base = q.argmax() if k == 0 else box_argmax(grid, q, prev, 1)
        np.testing.assert_array_equal(grid.joint_index[a], np.minimum(grid.joint_index[base] + 2, 6))
        assert s.previous_action == a
        prev = a


def test_ac_ou_limiting_cases(grid):
    qrng = np.random.default_rng(18)
    # epsilon = 1, theta = 0, sigma = 0: the first (greedy) action is repeated forever
    s = make_strategy("acou", grid, epsilon=1.0, theta=0.0, sigma=0.0)
    rng = np.random.default_rng(19)
    q0 = qrng.random(343)
    first = s.select(q0, rng)
    assert first == q0.argmax() and not s.exploratory
    for _ in range(50):
        assert s.select(qrng.random(343), rng) == first
    # epsilon = 1, theta = 1, sigma = 0: jumps to the centre m0 (in volts, unscaled)
    s = make_strategy("acou", grid, epsilon=1.0, theta=1.0, sigma=0.0, m0=[7.0, -3.0, 0.0])
    s.select(qrng.random(343), rng)
    assert s.select(qrng.random(343), rng) == grid.flat((5, 2, 3))
    # Table 2.1 sigma = 2 V < half a grid step: exploratory steps mostly keep or shift by one step
    acts, qs, expl = run(make_strategy("acou", grid, epsilon=1.0), 3000, seed=20)
    d = np.abs(np.diff(grid.joint_index[acts], axis=0))
    # an interior joint at u stays where it is with P(|-theta u + N(0, 2^2)| < step / 2) (0.63 at u = 0)
    u = grid.actions[acts[:-1]]
    interior = np.abs(u) < 10
    phi = np.vectorize(lambda x: 0.5 * (1 + math.erf(x / np.sqrt(2))))
    h = grid.step / 2
    p_stay = phi((h + 0.1 * u[interior]) / 2.0) - phi((-h + 0.1 * u[interior]) / 2.0)
    stays = d[interior] == 0
    assert abs(stays.sum() - p_stay.sum()) <= 4.5 * np.sqrt(np.sum(p_stay * (1 - p_stay)))
    assert np.mean(d <= 1) > 0.98
    # the executed voltages revert to m0 = 0 with spread ~ sigma / sqrt(2 theta - theta^2) = 4.6 V
    volts = grid.actions[acts]
    assert np.all(np.abs(volts.mean(0)) < 2.0) and np.all((3.0 < volts.std(0)) & (volts.std(0) < 6.5))
    # default epsilon: greedy except on a fraction epsilon of the steps
    acts, qs, expl = run(make_strategy("acou", grid), 4000, seed=21)
    assert binomial_ok(expl[1:].sum(), 3999, 0.05)
    np.testing.assert_array_equal(acts[~expl], qs.argmax(1)[~expl])


def test_swap_permutes_the_stored_state(grid):
    rng = np.random.default_rng(22)
    s = make_strategy("pada", grid, epsilon=0.0)
    q = np.zeros(343)
    q[grid.flat((1, 5, 6))] = 1.0
    s.select(q, rng)
    s.swap((1, 0, 2), zero=(2,))
    np.testing.assert_array_equal(s.previous_joint_index, [5, 1, 3])
    q = np.zeros(343)
    q[grid.flat((1, 5, 6))] = 1.0  # now out of reach: the best in the box around (5, 1, 3)
    q[grid.flat((4, 2, 2))] = 0.5
    assert s.select(q, rng) == grid.flat((4, 2, 2))
    s = make_strategy("ou", grid, sigma=0.1)
    s.select(np.zeros(343), rng)
    m = s.m
    s.swap((1, 0, 2), zero=(2,))
    np.testing.assert_array_equal(s.m, [m[1], m[0], 0.0])
    s = make_strategy("oupada", grid)
    s.select(np.arange(343.0), rng)
    idx, m = s.previous_joint_index, s.m
    s.swap((2, 0, 1))
    np.testing.assert_array_equal(s.previous_joint_index, idx[[2, 0, 1]])
    np.testing.assert_array_equal(s.m, m[[2, 0, 1]])
