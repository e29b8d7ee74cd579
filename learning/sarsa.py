"""SARSA(lambda) with tile coding: the thesis's walking learner (Ch. 2.2.1, after Schuitema 2012).

* :class:`TileCoder` - hashed binary tile coding of a state-action vector (Sutton-style
  displaced tilings: tiling ``j`` is shifted by ``j (1 + 2 i) / n_tilings`` of a tile in
  dimension ``i``); ``Q(s, a)`` is the mean of the ``n_tilings`` active weights.
* :class:`SarsaLambda` - on-policy TD(lambda) control with accumulating eligibility traces over
  a discrete action set (:class:`ocrl.learning.exploration.ActionGrid`), the action chosen by any
  :class:`ocrl.learning.exploration.ExplorationStrategy`. Parameters of the thesis: ``alpha = 0.2``
  (the step on ``Q``: each active weight moves by ``alpha * delta``), ``gamma = 0.9962``,
  ``lambda = 0.8582``, weights initialised uniformly in ``[0, 0.01]``. Falls are absorbing (no
  bootstrap), time-outs bootstrap.

All ``Q`` values of a state (every action of the grid) are computed at once with NumPy: the state
part of the tile coordinates is shared, only the action columns differ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TileCoder", "SarsaLambda", "SarsaConfig", "WALK_TILE_WIDTHS"]

#: Tile widths of the walking learner (the authors' configuration): torso angle 0.14 rad, the
#: four joint angles 0.28 rad, torso rate 5 rad/s, joint rates 10 rad/s, actions 6.67 V.
WALK_TILE_WIDTHS = (0.14, 0.28, 0.28, 0.28, 0.28, 5.0, 10.0, 10.0, 10.0, 10.0, 6.67, 6.67, 6.67)

_PRIMES = np.array(
    [2654435761, 2246822519, 3266489917, 668265263, 374761393, 1103515245, 12345, 2147483647, 40503,
     1597334677, 3812015801, 1442695041, 2971215073, 433494437, 28657, 514229, 39916801, 479001599,
     87178291199, 2860486313, 1500450271, 3367900313, 4093082899, 1853020189],
    dtype=np.uint64,
)  # fmt: skip


class TileCoder:
    """Hashed tile coding of ``d``-dimensional inputs into ``size`` weights.

    Parameters
    ----------
    widths : sequence of float
        Tile width per input dimension (input units per tile).
    n_tilings : int
        Number of displaced tilings (16 in the thesis's learner).
    size : int
        Number of weights (the hash table; a power of two).
    """

    def __init__(self, widths, n_tilings: int = 16, size: int = 2**22) -> None:
        w = np.asarray(widths, dtype=float)
        if w.ndim != 1 or w.size < 1 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"widths must be positive numbers, got {widths!r}")
        if w.size + 1 > _PRIMES.size:
            raise ValueError(f"at most {_PRIMES.size - 1} input dimensions, got {w.size}")
        if int(n_tilings) < 1:
            raise ValueError(f"n_tilings must be >= 1, got {n_tilings!r}")
        if size < 1 or size & (size - 1):
            raise ValueError(f"size must be a power of two, got {size!r}")
        self.widths = w
        self.n_tilings = int(n_tilings)
        self.size = int(size)
        self.dim = w.size
        i = np.arange(self.dim)
        # offsets (n_tilings, dim) in units of a tile
        self._offsets = (np.arange(self.n_tilings)[:, None] * (1 + 2 * i)[None, :] / self.n_tilings) % 1.0
        self._mask = np.uint64(self.size - 1)

    def coordinates(self, inputs, dims: slice = slice(None)) -> np.ndarray:
        """Integer tile coordinates of the input dimensions ``dims``, shape ``(..., n_tilings, d)``."""
        z = np.asarray(inputs, dtype=float)[..., None, :] / self.widths[dims]
        return np.floor(z + self._offsets[:, dims]).astype(np.int64)

    def partial_hash(self, inputs, dims: slice = slice(None)) -> np.ndarray:
        """The hash contribution of the dimensions ``dims`` (``(..., n_tilings)``, uint64).

        The hash is a sum over dimensions before the final mixing, so the contributions of a
        state and of each action can be computed apart and added (:meth:`finish`).
        """
        c = self.coordinates(inputs, dims).astype(np.uint64)
        return (c * _PRIMES[: self.dim][dims]).sum(axis=-1, dtype=np.uint64)

    def finish(self, h: np.ndarray) -> np.ndarray:
        """Weight indices from a full hash sum ``h`` (``(..., n_tilings)``)."""
        h = h + np.arange(self.n_tilings, dtype=np.uint64) * _PRIMES[self.dim]
        h ^= h >> np.uint64(29)
        return (h & self._mask).astype(np.int64)

    def indices(self, inputs) -> np.ndarray:
        """Weight indices of the active tiles, shape ``(..., n_tilings)``."""
        return self.finish(self.partial_hash(inputs))


@dataclass(frozen=True)
class SarsaConfig:
    """Hyper-parameters of :class:`SarsaLambda` (thesis values)."""

    alpha: float = 0.2
    gamma: float = 0.9962
    lam: float = 0.8582
    n_tilings: int = 16
    size: int = 2**22
    init_max: float = 0.01
    trace_min: float = 1e-4  # traces below are dropped


class SarsaLambda:
    """SARSA(lambda) over a discrete action grid with tile-coded ``Q(s, a)``.

    Parameters
    ----------
    grid : learning.exploration.ActionGrid
        The joint-action set (its ``actions`` are the voltages coded with the state).
    widths : sequence of float
        Tile widths of the state dimensions followed by the action dimensions.
    strategy : learning.exploration.ExplorationStrategy
        Chooses the executed action from the state's ``Q`` values.
    config : SarsaConfig
    seed : int
    """

    def __init__(self, grid, widths, strategy, config: SarsaConfig | None = None, seed: int = 0) -> None:
        self.cfg = config or SarsaConfig()
        c = self.cfg
        for name, lo, hi in (("alpha", 0, np.inf), ("gamma", 0, 1), ("lam", 0, 1)):
            v = getattr(c, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"SarsaConfig.{name} must be in [{lo}, {hi}], got {v!r}")
        self.grid = grid
        self.strategy = strategy
        widths = np.asarray(widths, float)
        self.n_state = widths.size - grid.n_joints
        if self.n_state < 1:
            raise ValueError(f"widths has {widths.size} entries for {grid.n_joints} action dimensions and no state")
        self.coder = TileCoder(widths, c.n_tilings, c.size)
        self.rng = np.random.default_rng(seed)
        self.w = self.rng.uniform(0.0, c.init_max, c.size)
        # the action part of each tiling's coordinates is fixed per action: precompute its hash share
        self._actions = np.asarray(grid.actions, float)
        self._action_hash = self.coder.partial_hash(self._actions, slice(self.n_state, None))
        self._trace_idx = np.zeros(0, np.int64)
        self._trace_val = np.zeros(0)
        self._prev: tuple[np.ndarray, float] | None = None  # (active indices, Q) of the last (s, a)
        self.steps = 0

    # ------------------------------------------------------------------ values
    def _all_indices(self, obs) -> np.ndarray:
        s = np.asarray(obs, float).reshape(-1)
        if s.shape != (self.n_state,):
            raise ValueError(f"observation must have shape ({self.n_state},), got {np.shape(obs)}")
        if not np.all(np.isfinite(s)):
            raise ValueError(f"observation contains NaN or inf: {s}")
        h = self.coder.partial_hash(s, slice(0, self.n_state))
        return self.coder.finish(h[None, :] + self._action_hash)  # (n_actions, n_tilings)

    def q_values(self, obs) -> np.ndarray:
        """``Q(obs, a)`` of every action of the grid."""
        return self.w[self._all_indices(obs)].mean(axis=1)

    # ------------------------------------------------------------------ acting and learning
    def begin_episode(self, obs) -> int:
        """Reset the traces and the strategy; return the first action's flat index."""
        self._trace_idx = np.zeros(0, np.int64)
        self._trace_val = np.zeros(0)
        self.strategy.reset()
        idx = self._all_indices(obs)
        a = self.strategy.select(self.w[idx].mean(axis=1), self.rng)
        self._prev = (idx[a], float(self.w[idx[a]].mean()))
        return a

    def _update(self, delta: float, active: np.ndarray) -> None:
        c = self.cfg
        self._trace_val *= c.gamma * c.lam
        keep = self._trace_val >= c.trace_min
        self._trace_idx = np.concatenate([self._trace_idx[keep], active])
        self._trace_val = np.concatenate([self._trace_val[keep], np.ones(active.size)])
        np.add.at(self.w, self._trace_idx, c.alpha * delta * self._trace_val)

    def step(self, reward: float, obs, terminal: bool, learn: bool = True) -> int | None:
        """Learn from ``(s, a, reward, obs)`` and return the next action (``None`` when ``terminal``).

        ``terminal`` means absorbing (a fall: no bootstrap). For a time-out call :meth:`step`
        with ``terminal=False`` and discard the returned action (the update bootstraps).
        """
        if self._prev is None:
            raise RuntimeError("call begin_episode() first")
        if not np.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward!r}")
        active, q_prev = self._prev
        self.steps += 1
        if terminal:
            if learn:
                self._update(reward - q_prev, active)
            self._prev = None
            return None
        idx = self._all_indices(obs)
        a = self.strategy.select(self.w[idx].mean(axis=1), self.rng)
        q_next = float(self.w[idx[a]].mean())
        if learn:
            self._update(reward + self.cfg.gamma * q_next - q_prev, active)
            q_next = float(self.w[idx[a]].mean())  # the update may touch the next pair's tiles
        self._prev = (idx[a], q_next)
        return a

    def swap(self, perm, zero=()) -> None:
        """Leg swap: forward to the strategy (its stored previous action / noise)."""
        self.strategy.swap(perm, zero)
