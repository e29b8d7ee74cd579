"""Tile coding and SARSA(lambda): geometry of the tilings, convergence to analytic values."""

import numpy as np
import pytest

from ocrl.learning.exploration import ActionGrid, make_strategy
from ocrl.learning.sarsa import SarsaConfig, SarsaLambda, TileCoder


def test_tilings_are_displaced_by_a_fraction_of_a_tile():
    """Moving by 1/n_tilings of a tile in dimension 0 crosses exactly one tiling's boundary;
    moving by a whole tile changes every tiling; staying inside a tile changes none."""
    coder = TileCoder([0.5, 2.0], n_tilings=16, size=2**20)
    x = np.array([0.1234, -0.77])
    base = coder.indices(x)
    assert base.shape == (16,)
    step = np.array([0.5 / 16, 0.0])
    assert np.sum(coder.indices(x + step) != base) == 1
    assert np.sum(coder.indices(x + np.array([0.5, 0.0])) != base) == 16
    assert np.sum(coder.coordinates(x + np.array([1e-9, 1e-9])) != coder.coordinates(x)) == 0
    # dimension i is displaced by (1 + 2 i) / n_tilings of a tile per tiling (Sutton's displacement)
    coords = coder.coordinates(x)
    assert coords.shape == (16, 2)
    np.testing.assert_allclose(coder._offsets[:, 1], (np.arange(16) * 3 / 16) % 1.0)


def test_all_actions_at_once_equal_coding_each_state_action_pair():
    grid = ActionGrid()
    agent = SarsaLambda(grid, [0.14, 0.28, 5.0, 6.67, 6.67, 6.67], make_strategy("greedy", grid), seed=1)
    s = np.array([0.05, -0.3, 1.7])
    sa = np.concatenate([np.broadcast_to(s, (grid.n_actions, 3)), grid.actions], axis=1)
    np.testing.assert_array_equal(agent._all_indices(s), agent.coder.indices(sa))
    np.testing.assert_allclose(agent.q_values(s), agent.w[agent.coder.indices(sa)].mean(axis=1))


def test_tile_coder_rejects_bad_input():
    with pytest.raises(ValueError, match="widths"):
        TileCoder([1.0, -1.0])
    with pytest.raises(ValueError, match="power of two"):
        TileCoder([1.0], size=1000)


class _Corridor:
    """States 0..n on a line, actions -1 / +1 (moves), reward -1 per step, goal n absorbing."""

    def __init__(self, n=5):
        self.n = n

    def reset(self):
        self.s = 0
        return np.array([self.s + 0.5])

    def step(self, a):
        self.s = int(np.clip(self.s + (1 if a > 0 else -1), 0, self.n))
        return np.array([self.s + 0.5]), -1.0, self.s == self.n


def test_sarsa_lambda_learns_the_analytic_values_of_a_corridor():
    """With one tiling of unit width (a table), greedy SARSA(lambda) from a small optimistic start
    converges to Q*(s, +1) = -(1 - gamma^(n - s)) / (1 - gamma) on the shortest path."""
    grid = ActionGrid(np.array([-1.0, 1.0]), n_joints=1)
    cfg = SarsaConfig(alpha=0.5, gamma=0.9, lam=0.8, n_tilings=1, size=2**12)
    agent = SarsaLambda(grid, [1.0, 10.0], make_strategy("greedy", grid), config=cfg, seed=0)
    env = _Corridor(5)
    for _ in range(300):
        obs = env.reset()
        a = agent.begin_episode(obs)
        for _ in range(200):
            obs, r, done = env.step(grid.actions[a][0])
            a = agent.step(r, obs, terminal=done)
            if done:
                break
    g = cfg.gamma
    for s in range(5):
        q = agent.q_values(np.array([s + 0.5]))
        assert q[1] == pytest.approx(-(1 - g ** (5 - s)) / (1 - g), abs=1e-3)
        assert q[1] > q[0]  # moving towards the goal is better


def test_sarsa_checks_its_inputs():
    grid = ActionGrid(np.array([-1.0, 1.0]), n_joints=1)
    agent = SarsaLambda(grid, [1.0, 1.0], make_strategy("greedy", grid))
    with pytest.raises(RuntimeError, match="begin_episode"):
        agent.step(0.0, np.zeros(1), terminal=False)
    with pytest.raises(ValueError, match="shape"):
        agent.q_values(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        agent.q_values(np.array([np.nan]))
    with pytest.raises(ValueError, match="gamma"):
        SarsaLambda(grid, [1.0, 1.0], make_strategy("greedy", grid), config=SarsaConfig(gamma=1.5))
