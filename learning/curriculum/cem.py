"""Cross-entropy search over TIM task durations (Rubinstein 1997; thesis Ch. 6.3).

The dataset of the RNN switching strategy is collected by searching the task durations of
time-switched (TIM) curricula with the cross-entropy method. A candidate run is a bit vector
drawn from a multivariate Bernoulli distribution with parameter vector ``p``: every task's
duration is an integer number of ``quantum`` learning steps in ``[0, max_steps_task // quantum]``,
binary-encoded (most significant bit first) with just enough bits; bit patterns above the
maximum decode to the maximum.

Each iteration draws ``n_runs`` bit vectors, scores them with a user function
``score(durations) -> float | None`` (``None``: the run did not reach the target and takes no
part in the update), takes the best ``elite`` fraction of the ``n_runs`` (of the scored runs
when fewer) and updates ``p <- smoothing * mean(elite bits) + (1 - smoothing) * p``.
Thesis settings: 6 iterations of 96 runs, 10 % elite, smoothing 0.8.

>>> encode_durations([3000, 0], max_steps=[5000, 2000], quantum=1000).tolist()
[0, 1, 1, 0, 0]
>>> decode_durations([0, 1, 1, 0, 0], max_steps=[5000, 2000], quantum=1000).tolist()
[3000, 0]
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from numbers import Integral, Real

import numpy as np

__all__ = [
    "CEConfig",
    "bit_layout",
    "encode_durations",
    "decode_durations",
    "cross_entropy_durations",
]


def _is_int(x: object) -> bool:
    return isinstance(x, Integral) and not isinstance(x, bool)


@dataclass
class CEConfig:
    """Settings of :func:`cross_entropy_durations` (defaults: the thesis's).

    Parameters
    ----------
    iterations
        Cross-entropy iterations.
    n_runs
        Bit vectors (runs) drawn per iteration.
    elite
        Fraction of the ``n_runs`` kept as the elite, in ``(0, 1]`` (``ceil(elite * n_runs)`` runs).
    smoothing
        ``alpha`` of ``p <- alpha * elite_mean + (1 - alpha) * p``, in ``(0, 1]``.
    quantum
        Learning steps per duration unit.
    seed
        Seed of the NumPy generator drawing the bit vectors.
    """

    iterations: int = 6
    n_runs: int = 96
    elite: float = 0.1
    smoothing: float = 0.8
    quantum: int = 1000
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("iterations", "n_runs", "quantum"):
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                raise ValueError(f"CEConfig.{name} must be an integer >= 1, got {v!r}")
        for name in ("elite", "smoothing"):
            v = getattr(self, name)
            if not isinstance(v, Real) or not 0.0 < float(v) <= 1.0:
                raise ValueError(f"CEConfig.{name} must be in (0, 1], got {v!r}")
        if not _is_int(self.seed):
            raise ValueError(f"CEConfig.seed must be an integer, got {self.seed!r}")

    @property
    def n_elite(self) -> int:
        """Size of the elite: ``ceil(elite * n_runs)``."""
        return max(1, math.ceil(self.elite * self.n_runs - 1e-9))


def _check_layout(max_steps: Sequence[int], quantum: int) -> np.ndarray:
    if not _is_int(quantum) or quantum < 1:
        raise ValueError(f"quantum must be an integer >= 1, got {quantum!r}")
    if isinstance(max_steps, str) or not isinstance(max_steps, Sequence | np.ndarray):
        raise ValueError(f"max_steps must be a sequence of integers (one per task), got {max_steps!r}")
    ms = list(max_steps)
    if not ms:
        raise ValueError("max_steps must not be empty")
    if not all(_is_int(m) for m in ms):
        raise ValueError(f"max_steps must be integers, got {ms!r}")
    if any(m < 0 for m in ms):
        raise ValueError(f"max_steps must be >= 0, got {ms!r}")
    return np.array([int(m) // quantum for m in ms], dtype=np.int64)


def bit_layout(max_steps: Sequence[int], quantum: int) -> list[int]:
    """Bits per task: enough to encode ``0 .. max_steps[i] // quantum``.

    Parameters
    ----------
    max_steps
        Maximum learning steps per task.
    quantum
        Learning steps per duration unit.

    Returns
    -------
    list of int
        ``(max_steps[i] // quantum).bit_length()`` for every task (0 bits for a task whose
        maximum is below one quantum: its duration is always 0).
    """
    return [int(k).bit_length() for k in _check_layout(max_steps, quantum)]


def encode_durations(durations: Sequence[int], max_steps: Sequence[int], quantum: int) -> np.ndarray:
    """Bit vector (MSB first per task, tasks concatenated) of task durations.

    Parameters
    ----------
    durations
        Learning steps per task, multiples of ``quantum`` in ``[0, max_steps[i]]``.
    max_steps
        Maximum learning steps per task.
    quantum
        Learning steps per duration unit.

    Returns
    -------
    numpy.ndarray
        ``int8`` bits, length ``sum(bit_layout(max_steps, quantum))``.

    Raises
    ------
    ValueError
        On wrong lengths, non-multiples of ``quantum`` or durations out of range.
    """
    kmax = _check_layout(max_steps, quantum)
    d = list(durations)
    if len(d) != len(kmax):
        raise ValueError(f"got {len(d)} durations for {len(kmax)} tasks")
    if not all(_is_int(x) for x in d):
        raise ValueError(f"durations must be integers, got {d!r}")
    bits: list[int] = []
    for i, (x, k) in enumerate(zip(d, kmax, strict=True)):
        if x % quantum:
            raise ValueError(f"duration {x} of task {i} is not a multiple of quantum={quantum}")
        units = x // quantum
        if not 0 <= units <= k:
            raise ValueError(f"duration {x} of task {i} is outside [0, {int(k) * quantum}]")
        n = int(k).bit_length()
        bits.extend((units >> (n - 1 - j)) & 1 for j in range(n))
    return np.array(bits, dtype=np.int8)


def decode_durations(bits: Sequence[int] | np.ndarray, max_steps: Sequence[int], quantum: int) -> np.ndarray:
    """Task durations (learning steps) of bit vectors; patterns above a maximum give the maximum.

    Parameters
    ----------
    bits
        One bit vector ``(n_bits,)`` or a batch ``(N, n_bits)`` of 0/1 values.
    max_steps
        Maximum learning steps per task.
    quantum
        Learning steps per duration unit.

    Returns
    -------
    numpy.ndarray
        ``int64`` durations, shape ``(n_tasks,)`` or ``(N, n_tasks)``; multiples of ``quantum``.

    Raises
    ------
    ValueError
        On a wrong number of bits or values other than 0/1.
    """
    kmax = _check_layout(max_steps, quantum)
    b = np.asarray(bits)
    single = b.ndim == 1
    b2 = np.atleast_2d(b)
    n_bits = [int(k).bit_length() for k in kmax]
    if b2.ndim != 2 or b2.shape[1] != sum(n_bits):
        raise ValueError(f"bits must have {sum(n_bits)} entries per vector (layout {n_bits}), got shape {b.shape}")
    if not np.all((b2 == 0) | (b2 == 1)):
        raise ValueError("bits must be 0 or 1")
    b2 = b2.astype(np.int64)
    out = np.zeros((b2.shape[0], len(kmax)), dtype=np.int64)
    start = 0
    for i, (n, k) in enumerate(zip(n_bits, kmax, strict=True)):
        weights = 1 << np.arange(n - 1, -1, -1, dtype=np.int64)
        units = b2[:, start : start + n] @ weights if n else np.zeros(b2.shape[0], dtype=np.int64)
        out[:, i] = np.minimum(units, k) * quantum
        start += n
    return out[0] if single else out


def cross_entropy_durations(
    score: Callable[[list[int]], float | None],
    max_steps: Sequence[int],
    config: CEConfig | None = None,
) -> dict:
    """Cross-entropy search of TIM task durations maximising ``score``.

    Parameters
    ----------
    score
        ``score(durations) -> float | None`` for a list of learning steps per task (e.g. the
        negative number of steps until a TIM run reached the target); ``None`` excludes the run
        from the update (it did not reach the target).
    max_steps
        Maximum learning steps per task (e.g. ``[max_balance, max_walk]`` - for a curriculum
        whose last task runs to the end of the budget, list only the switched tasks).
    config
        Settings; ``CEConfig()`` (the thesis's) by default.

    Returns
    -------
    dict
        ``runs`` - every evaluated run as ``{"durations": [...], "score": float | None,
        "iteration": i, "bits": [...]}``; ``p`` - the Bernoulli parameters, ``p[i]`` the one
        iteration ``i`` sampled from and ``p[-1]`` the final one (``iterations + 1`` lists);
        ``elite_threshold`` - per iteration the worst elite score (``None`` when no run was
        scored); ``mode_durations`` - the durations of the most probable bit vector of the
        final ``p``; ``layout`` - bits per task; ``config`` - the settings as a dict.

    Raises
    ------
    ValueError
        On a bad layout or a score that is neither ``None`` nor a finite number.
    """
    config = CEConfig() if config is None else config
    if not isinstance(config, CEConfig):
        raise ValueError(f"config must be a CEConfig, got {type(config).__name__}")
    if not callable(score):
        raise ValueError("score must be callable: score(durations) -> float | None")
    layout = bit_layout(max_steps, config.quantum)
    n_bits = sum(layout)
    rng = np.random.default_rng(config.seed)
    p = np.full(n_bits, 0.5)
    history = [p.tolist()]
    runs: list[dict] = []
    thresholds: list[float | None] = []
    for it in range(config.iterations):
        bits = (rng.random((config.n_runs, n_bits)) < p).astype(np.int8)
        durations = decode_durations(bits, max_steps, config.quantum)
        scores: list[float | None] = []
        for b, d in zip(bits, durations, strict=True):
            d_list = [int(x) for x in d]
            s = score(d_list)
            if s is not None:
                if isinstance(s, bool) or not isinstance(s, Real | np.floating | np.integer) or not math.isfinite(s):
                    raise ValueError(f"score({d_list}) returned {s!r}; expected a finite number or None")
                s = float(s)
            scores.append(s)
            runs.append({"durations": d_list, "score": s, "iteration": it, "bits": b.tolist()})
        valid = [i for i, s in enumerate(scores) if s is not None]
        if valid:
            vals = np.array([scores[i] for i in valid])
            ranked = np.argsort(-vals, kind="stable")[: config.n_elite]
            elite = [valid[i] for i in ranked]
            thresholds.append(float(vals[ranked[-1]]))
            p = config.smoothing * bits[elite].mean(axis=0) + (1.0 - config.smoothing) * p
        else:
            thresholds.append(None)
        history.append(p.tolist())
    mode = decode_durations((p >= 0.5).astype(np.int8), max_steps, config.quantum)
    return {
        "runs": runs,
        "p": history,
        "elite_threshold": thresholds,
        "mode_durations": [int(x) for x in mode],
        "layout": layout,
        "config": asdict(config),
    }
