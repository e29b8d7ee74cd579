"""Task-switching strategies of thesis Ch. 6.3: when a curriculum moves on to another task.

A curriculum is a sequence of task names, e.g. ``("balance", "walk")`` or
``("upper", "balance", "walk")``, learnt in order by one agent. The runner asks the strategy

* at the start of a run: :meth:`SwitchingStrategy.reset` with the curriculum's tasks;
* on entering a task: :meth:`SwitchingStrategy.step_limit` - the learning steps allotted to it
  (``None``: until the strategy says so or the budget ends);
* after every testing episode (every 31st episode, no exploration noise):
  :meth:`SwitchingStrategy.on_test_episode` with the performance indicators
  (:mod:`ocrl.learning.curriculum.indicators`) - the index of the task to switch to, or ``None``.

Strategies:

* :class:`TimeSwitch` (TIM) - a fixed number of learning steps per task;
* :class:`BalanceSwitch` (BAL\\ *n*) - leave a balancing task after *n* successful balancing
  testing episodes (up for at least ``success_seconds``, whether or not it fell later);
* :class:`RNNSwitch` (RNN) - a GRU classifier :class:`TaskSwitchGRU` maps the run's indicator
  history to task probabilities ``p`` and switches when ``J = max p - p_current > 0``, to the
  most probable task. :func:`train_task_switch_gru` trains it on runs (e.g. collected with the
  cross-entropy search of :mod:`ocrl.learning.curriculum.cem`).

>>> s = make_switch("bal2")
>>> s.reset(("balance", "walk"))
>>> [s.on_test_episode(0, 100, [1.0, 0.1, 0.01], 6.0, False) for _ in range(2)]
[None, 1]
"""

from __future__ import annotations

import copy
import math
import re
from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Integral
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "SwitchingStrategy",
    "TimeSwitch",
    "BalanceSwitch",
    "TaskSwitchGRU",
    "train_task_switch_gru",
    "RNNSwitch",
    "make_switch",
    "save_task_switch_gru",
    "load_task_switch_gru",
]

_FORMAT = "ocrl.task_switch_gru/1"


def _check_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    if isinstance(tasks, str):
        raise ValueError(f"tasks must be a sequence of task names, not the string {tasks!r}")
    tasks = tuple(tasks)
    if not tasks:
        raise ValueError("tasks must not be empty")
    if not all(isinstance(t, str) and t for t in tasks):
        raise ValueError(f"tasks must be non-empty strings, got {tasks!r}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks must be distinct, got {tasks!r}")
    return tasks


def _is_int(x: Any) -> bool:
    return isinstance(x, Integral) and not isinstance(x, bool)


class SwitchingStrategy(ABC):
    """Decides when a curriculum run moves from one task to another.

    Subclasses set :attr:`name` and implement :meth:`on_test_episode`; :meth:`reset` must be
    called at the start of every run.
    """

    #: Short name of the strategy (``"tim"``, ``"bal2"``, ``"rnn"``, ...).
    name: str = "base"

    def __init__(self) -> None:
        self._tasks: tuple[str, ...] | None = None

    @property
    def tasks(self) -> tuple[str, ...]:
        """The curriculum of the current run (set by :meth:`reset`)."""
        if self._tasks is None:
            raise RuntimeError(f"{type(self).__name__}: call reset(tasks) at the start of a run first")
        return self._tasks

    def reset(self, tasks: Sequence[str]) -> None:
        """Start a run on the curriculum ``tasks`` (forgets everything about the previous run).

        Parameters
        ----------
        tasks
            Task names in curriculum order.

        Raises
        ------
        ValueError
            If ``tasks`` is empty, has duplicates or does not fit the strategy.
        """
        self._tasks = _check_tasks(tasks)

    def _check_index(self, task_index: int) -> int:
        n = len(self.tasks)
        if not _is_int(task_index) or not 0 <= task_index < n:
            raise ValueError(f"task_index must be an integer in [0, {n}), got {task_index!r}")
        return int(task_index)

    def step_limit(self, task_index: int) -> int | None:
        """Learning steps allotted to task ``task_index``.

        Parameters
        ----------
        task_index
            Index into :attr:`tasks`.

        Returns
        -------
        int or None
            The number of learning steps after which the runner leaves the task, or ``None``
            (until :meth:`on_test_episode` says so or the budget ends).
        """
        self._check_index(task_index)
        return None

    @abstractmethod
    def on_test_episode(
        self,
        task_index: int,
        steps_in_task: int,
        indicators: np.ndarray,
        survived_seconds: float,
        fell: bool,
    ) -> int | None:
        """Called after every testing episode; returns the task to switch to now, or ``None``.

        Parameters
        ----------
        task_index
            Index of the task being learnt.
        steps_in_task
            Learning steps done on this task so far (since entering it).
        indicators
            The indicator vector of the testing episode (:func:`~ocrl.learning.curriculum.indicators.indicator_vector`).
        survived_seconds
            How long the robot stayed up in the testing episode, in seconds.
        fell
            Whether the testing episode ended with a fall.

        Returns
        -------
        int or None
            Index of the task to switch to, or ``None`` to stay.
        """

    def _check_episode(
        self, task_index: int, steps_in_task: int, indicators: Any, survived_seconds: float
    ) -> tuple[int, np.ndarray]:
        idx = self._check_index(task_index)
        if not _is_int(steps_in_task) or steps_in_task < 0:
            raise ValueError(f"steps_in_task must be an integer >= 0, got {steps_in_task!r}")
        ind = np.asarray(indicators, dtype=float)
        if ind.ndim != 1 or ind.size == 0:
            raise ValueError(f"indicators must be a non-empty 1-D vector, got shape {ind.shape}")
        if not np.all(np.isfinite(ind)):
            raise ValueError(f"indicators contain NaN or inf: {ind.tolist()}")
        s = float(survived_seconds)
        if not math.isfinite(s) or s < 0:
            raise ValueError(f"survived_seconds must be finite and >= 0, got {survived_seconds!r}")
        return idx, ind

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class TimeSwitch(SwitchingStrategy):
    """TIM: a fixed number of learning steps per task; the last task runs to the end of the budget.

    Parameters
    ----------
    steps
        Learning steps for every task except the last (integers ``>= 0``); its length must be
        ``len(tasks) - 1`` (checked by :meth:`reset`). A task with 0 steps is skipped.

    Raises
    ------
    ValueError
        If an entry is not an integer or is negative.
    """

    name = "tim"

    def __init__(self, steps: Sequence[int]) -> None:
        super().__init__()
        if isinstance(steps, str | bytes) or not isinstance(steps, Sequence | np.ndarray):
            raise ValueError(f"steps must be a sequence of integers, got {steps!r}")
        steps = list(steps)
        bad = [s for s in steps if not _is_int(s)]
        if bad:
            raise ValueError(f"steps must be integers, got {bad!r}")
        neg = [int(s) for s in steps if s < 0]
        if neg:
            raise ValueError(f"steps must be >= 0, got negative steps {neg}")
        self.steps: tuple[int, ...] = tuple(int(s) for s in steps)

    def reset(self, tasks: Sequence[str]) -> None:
        """Start a run; ``len(steps)`` must be ``len(tasks) - 1``."""
        tasks = _check_tasks(tasks)
        if len(self.steps) != len(tasks) - 1:
            raise ValueError(
                f"TimeSwitch needs one step count per task except the last: got {len(self.steps)} "
                f"steps for {len(tasks)} tasks {tasks!r} (expected {len(tasks) - 1})"
            )
        super().reset(tasks)

    def step_limit(self, task_index: int) -> int | None:
        """``steps[task_index]``, or ``None`` for the last task."""
        idx = self._check_index(task_index)
        return None if idx == len(self.tasks) - 1 else self.steps[idx]

    def _next(self, idx: int) -> int:
        last = len(self.tasks) - 1
        j = idx + 1
        while j < last and self.steps[j] == 0:
            j += 1
        return j

    def on_test_episode(
        self,
        task_index: int,
        steps_in_task: int,
        indicators: np.ndarray,
        survived_seconds: float,
        fell: bool,
    ) -> int | None:
        """Switch to the next task with a non-zero allotment once ``steps_in_task >= steps[task]``.

        The runner normally switches on :meth:`step_limit` already; this is the same rule seen
        at a testing episode. Never switches away from the last task.
        """
        idx, _ = self._check_episode(task_index, steps_in_task, indicators, survived_seconds)
        if idx == len(self.tasks) - 1 or steps_in_task < self.steps[idx]:
            return None
        return self._next(idx)


class BalanceSwitch(SwitchingStrategy):
    """BAL\\ *n*: leave a balancing task after *n* successful balancing testing episodes.

    A testing episode is a *successful balancing* one when the robot stayed up for at least
    ``success_seconds`` (Ch. 6.5.2's "successful balancing duration over 5 s"; a fall later in
    the episode does not undo it). Successes are counted per task, cumulatively from
    entering it (not necessarily consecutive). Tasks not in ``balance_tasks`` are never left
    (they run to the end of the budget), nor is the last task.

    Parameters
    ----------
    n_successes
        Number of successful balancing testing episodes before switching (thesis: 1, 2, 5, 10).
    success_seconds
        Minimum time up, in seconds (thesis: 5 s).
    balance_tasks
        Names of the balancing tasks.

    Raises
    ------
    ValueError
        On ``n_successes < 1``, non-positive/non-finite ``success_seconds`` or bad task names.
    """

    def __init__(
        self,
        n_successes: int = 2,
        success_seconds: float = 5.0,
        balance_tasks: Sequence[str] = ("upper", "balance"),
    ) -> None:
        super().__init__()
        if not _is_int(n_successes) or n_successes < 1:
            raise ValueError(f"n_successes must be an integer >= 1, got {n_successes!r}")
        s = float(success_seconds)
        if not math.isfinite(s) or s <= 0:
            raise ValueError(f"success_seconds must be finite and > 0, got {success_seconds!r}")
        if isinstance(balance_tasks, str):
            balance_tasks = (balance_tasks,)
        balance_tasks = tuple(balance_tasks)
        if not all(isinstance(t, str) and t for t in balance_tasks):
            raise ValueError(f"balance_tasks must be non-empty strings, got {balance_tasks!r}")
        self.n_successes = int(n_successes)
        self.success_seconds = s
        self.balance_tasks = balance_tasks
        self.name = f"bal{self.n_successes}"
        self.successes: list[int] = []

    def reset(self, tasks: Sequence[str]) -> None:
        """Start a run; all success counters back to 0."""
        super().reset(tasks)
        self.successes = [0] * len(self.tasks)

    def on_test_episode(
        self,
        task_index: int,
        steps_in_task: int,
        indicators: np.ndarray,
        survived_seconds: float,
        fell: bool,
    ) -> int | None:
        """Count a successful balancing episode; switch to the next task at the n-th one."""
        idx, _ = self._check_episode(task_index, steps_in_task, indicators, survived_seconds)
        if idx == len(self.tasks) - 1 or self.tasks[idx] not in self.balance_tasks:
            return None
        # "a successful balancing duration over 5 s" (Ch. 6.5.2): balanced that long, whatever
        # happened afterwards in the testing episode
        if float(survived_seconds) >= self.success_seconds:
            self.successes[idx] += 1
        return idx + 1 if self.successes[idx] >= self.n_successes else None


class TaskSwitchGRU(nn.Module):
    """GRU classifier ``f(I; theta)``: indicator history -> task logits (thesis Ch. 6.3).

    One hidden GRU layer (tanh) of ``hidden`` units, dropout with keep probability ``keep_prob``
    on its output, a linear read-out with one unit per task (softmax of the logits gives ``p``).
    Inputs are standardised with the buffers ``mean`` and ``std`` (set by
    :func:`train_task_switch_gru` from the training runs).

    Parameters
    ----------
    n_indicators
        Length of the indicator vector.
    n_tasks
        Number of tasks of the curriculum.
    hidden
        GRU units (thesis: 6).
    keep_prob
        Dropout keep probability on the hidden layer (thesis: 0.7), in ``(0, 1]``.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, n_indicators: int = 3, n_tasks: int = 3, hidden: int = 6, keep_prob: float = 0.7) -> None:
        super().__init__()
        for label, v, lo in (("n_indicators", n_indicators, 1), ("n_tasks", n_tasks, 2), ("hidden", hidden, 1)):
            if not _is_int(v) or v < lo:
                raise ValueError(f"{label} must be an integer >= {lo}, got {v!r}")
        if not 0.0 < float(keep_prob) <= 1.0:
            raise ValueError(f"keep_prob must be in (0, 1], got {keep_prob!r}")
        self.n_indicators = int(n_indicators)
        self.n_tasks = int(n_tasks)
        self.hidden = int(hidden)
        self.keep_prob = float(keep_prob)
        #: Task names, in the order of the output units (set when trained / loaded).
        self.tasks: tuple[str, ...] | None = None
        self.gru = nn.GRU(self.n_indicators, self.hidden, num_layers=1, batch_first=True)
        self.dropout = nn.Dropout(p=1.0 - self.keep_prob)
        self.readout = nn.Linear(self.hidden, self.n_tasks)
        self.register_buffer("mean", torch.zeros(self.n_indicators))
        self.register_buffer("std", torch.ones(self.n_indicators))

    def forward(self, seq: torch.Tensor) -> torch.Tensor:
        """Logits for every step of every sequence.

        Parameters
        ----------
        seq
            Raw (unstandardised) indicators, shape ``(B, T, n_indicators)``.

        Returns
        -------
        torch.Tensor
            Logits, shape ``(B, T, n_tasks)``; ``logits[:, t]`` depends on ``seq[:, : t + 1]`` only.
        """
        if seq.dim() != 3 or seq.shape[-1] != self.n_indicators:
            raise ValueError(f"seq must have shape (B, T, {self.n_indicators}), got {tuple(seq.shape)}")
        x = (seq.to(self.mean.dtype) - self.mean) / self.std
        h, _ = self.gru(x)
        return self.readout(self.dropout(h))

    def probabilities(self, history: np.ndarray) -> np.ndarray:
        """Task probabilities after every step of one indicator history (eval mode, no dropout).

        Parameters
        ----------
        history
            Shape ``(T, n_indicators)``.

        Returns
        -------
        numpy.ndarray
            Shape ``(T, n_tasks)``, rows sum to 1.
        """
        h = np.asarray(history, dtype=np.float32)
        if h.ndim != 2:
            raise ValueError(f"history must have shape (T, {self.n_indicators}), got {h.shape}")
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                p = torch.softmax(self(torch.from_numpy(h)[None]), dim=-1)[0]
        finally:
            self.train(was_training)
        return p.numpy().astype(float)


def _check_runs(runs: Any, n_tasks: int) -> list[tuple[np.ndarray, np.ndarray]]:
    if isinstance(runs, str) or not isinstance(runs, Sequence):
        raise ValueError("runs must be a sequence of (indicators (T, n), task indices (T,)) pairs")
    out = []
    n_ind = None
    for k, run in enumerate(runs):
        try:
            ind, lab = run
        except (TypeError, ValueError):
            raise ValueError(f"run {k} is not an (indicators, task indices) pair") from None
        ind = np.asarray(ind, dtype=float)
        lab_raw = np.asarray(lab)
        if ind.ndim != 2 or ind.shape[0] < 1:
            raise ValueError(f"run {k}: indicators must have shape (T >= 1, n_indicators), got {ind.shape}")
        if n_ind is None:
            n_ind = ind.shape[1]
        elif ind.shape[1] != n_ind:
            raise ValueError(f"run {k}: {ind.shape[1]} indicators per step, earlier runs have {n_ind}")
        if not np.all(np.isfinite(ind)):
            raise ValueError(f"run {k}: indicators contain NaN or inf")
        if lab_raw.shape != (ind.shape[0],):
            raise ValueError(f"run {k}: task indices must have shape ({ind.shape[0]},), got {lab_raw.shape}")
        if lab_raw.size and not np.issubdtype(lab_raw.dtype, np.integer):
            if not np.all(np.asarray(lab_raw, dtype=float) == np.round(np.asarray(lab_raw, dtype=float))):
                raise ValueError(f"run {k}: task indices must be integers")
        lab_i = np.asarray(lab_raw, dtype=np.int64)
        if np.any(lab_i < 0) or np.any(lab_i >= n_tasks):
            raise ValueError(f"run {k}: task indices must be in [0, {n_tasks}), got {sorted(set(lab_i.tolist()))}")
        out.append((ind, lab_i))
    return out


def _pad(runs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    t_max = max(len(lab) for _, lab in runs)
    n_ind = runs[0][0].shape[1]
    x = np.zeros((len(runs), t_max, n_ind), dtype=np.float32)
    y = np.zeros((len(runs), t_max), dtype=np.int64)
    m = np.zeros((len(runs), t_max), dtype=bool)
    for i, (ind, lab) in enumerate(runs):
        x[i, : len(lab)] = ind
        y[i, : len(lab)] = lab
        m[i, : len(lab)] = True
    return torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(m)


def _evaluate(model: TaskSwitchGRU, data: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> tuple[float, float]:
    x, y, m = data
    model.eval()
    with torch.no_grad():
        logits = model(x)[m]
        loss = float(nn.functional.cross_entropy(logits, y[m]))
        acc = float((logits.argmax(-1) == y[m]).double().mean())
    return loss, acc


def train_task_switch_gru(
    runs: Sequence[tuple[np.ndarray, np.ndarray]],
    tasks: Sequence[str],
    *,
    epochs: int = 300,
    lr: float = 0.01,
    val_fraction: float = 0.3,
    seed: int = 0,
    hidden: int = 6,
    keep_prob: float = 0.7,
    batch_size: int | None = None,
) -> tuple[TaskSwitchGRU, dict]:
    """Train a :class:`TaskSwitchGRU` on runs by cross-entropy (Adam).

    Runs are split at random (``seed``) into ``1 - val_fraction`` training and ``val_fraction``
    validation runs (thesis: 70/30). Indicators are standardised with the mean and standard
    deviation over all steps of the training runs (stored as the model's buffers). The loss
    is the cross-entropy of every step of every run (variable-length runs are padded and
    masked). The returned model carries the parameters of the epoch with the lowest
    validation loss (the last epoch without validation runs) and is in eval mode.

    Parameters
    ----------
    runs
        Per run: ``(indicators (T, n_indicators), task indices (T,))`` - the indicator vector of
        every testing episode and the index (into ``tasks``) of the task the run was executing.
    tasks
        The curriculum's task names, one output unit each.
    epochs
        Training epochs (passes over the training runs).
    lr
        Adam learning rate (thesis: 0.01).
    val_fraction
        Fraction of runs held out for validation, in ``[0, 1)``.
    seed
        Seed of the split, the initialisation, the dropout masks and the minibatch order.
    hidden, keep_prob
        See :class:`TaskSwitchGRU`.
    batch_size
        Runs per minibatch; ``None`` trains on all training runs at once.

    Returns
    -------
    model : TaskSwitchGRU
        The trained model (``model.tasks`` set).
    info : dict
        ``train_loss``, ``val_loss``, ``val_accuracy`` (lists, one entry per epoch; the
        validation lists are empty without validation runs), ``best_epoch``,
        ``final_val_loss``, ``final_val_accuracy``, ``train_accuracy`` (of the returned model),
        ``train_runs`` and ``val_runs`` (indices into ``runs``).

    Raises
    ------
    ValueError
        On inconsistent runs, labels outside ``[0, len(tasks))``, NaN indicators or bad
        hyper-parameters.
    """
    tasks = _check_tasks(tasks)
    if len(tasks) < 2:
        raise ValueError("a task-switching classifier needs at least 2 tasks")
    data = _check_runs(runs, len(tasks))
    if not data:
        raise ValueError("runs must not be empty")
    if not _is_int(epochs) or epochs < 1:
        raise ValueError(f"epochs must be an integer >= 1, got {epochs!r}")
    if not math.isfinite(float(lr)) or lr <= 0:
        raise ValueError(f"lr must be finite and > 0, got {lr!r}")
    if not 0.0 <= float(val_fraction) < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    if batch_size is not None and (not _is_int(batch_size) or batch_size < 1):
        raise ValueError(f"batch_size must be None or an integer >= 1, got {batch_size!r}")

    if val_fraction > 0 and len(data) < 2:
        raise ValueError(f"val_fraction={val_fraction} needs at least 2 runs (got {len(data)}); use val_fraction=0")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(data))
    n_val = min(max(int(round(val_fraction * len(data))), 1 if val_fraction > 0 else 0), len(data) - 1)
    val_idx = sorted(int(i) for i in order[:n_val])
    train_idx = sorted(int(i) for i in order[n_val:])
    train_runs = [data[i] for i in train_idx]
    val_runs = [data[i] for i in val_idx]

    all_train = np.concatenate([ind for ind, _ in train_runs], axis=0)
    mean = all_train.mean(axis=0)
    std = all_train.std(axis=0)
    std = np.where(std > 1e-8, std, 1.0)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = TaskSwitchGRU(all_train.shape[1], len(tasks), hidden=hidden, keep_prob=keep_prob)
        model.tasks = tasks
        model.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        model.std.copy_(torch.as_tensor(std, dtype=torch.float32))
        train_data = _pad(train_runs)
        val_data = _pad(val_runs) if val_runs else None
        opt = torch.optim.Adam(model.parameters(), lr=float(lr))
        n_train = len(train_runs)
        bs = n_train if batch_size is None else min(int(batch_size), n_train)
        info: dict[str, Any] = {"train_loss": [], "val_loss": [], "val_accuracy": []}
        best = (math.inf, -1, None)
        for epoch in range(int(epochs)):
            model.train()
            perm = rng.permutation(n_train) if bs < n_train else np.arange(n_train)
            total, count = 0.0, 0
            for start in range(0, n_train, bs):
                sel = torch.from_numpy(perm[start : start + bs])
                x, y, m = (t[sel] for t in train_data)
                logits = model(x)[m]
                loss = nn.functional.cross_entropy(logits, y[m])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * int(m.sum())
                count += int(m.sum())
            info["train_loss"].append(total / count)
            if val_data is not None:
                vl, va = _evaluate(model, val_data)
                info["val_loss"].append(vl)
                info["val_accuracy"].append(va)
                if vl < best[0]:
                    best = (vl, epoch, copy.deepcopy(model.state_dict()))
        if best[2] is not None:
            model.load_state_dict(best[2])
            info["best_epoch"] = best[1]
        else:
            info["best_epoch"] = int(epochs) - 1
    if val_data is not None:
        info["final_val_loss"], info["final_val_accuracy"] = _evaluate(model, val_data)
    else:
        info["final_val_loss"], info["final_val_accuracy"] = math.nan, math.nan
    info["train_accuracy"] = _evaluate(model, train_data)[1]
    info["train_runs"] = train_idx
    info["val_runs"] = val_idx
    model.eval()
    return model, info


class RNNSwitch(SwitchingStrategy):
    """RNN: switch when the GRU classifier prefers another task (thesis Ch. 6.3).

    The strategy keeps the indicator history of the current run (since :meth:`reset`); after
    every testing episode it computes ``p = softmax(f(I_1..I_t))`` at the last step and
    ``J = max p - p[current]``. When ``J > 0`` it switches to ``argmax p`` - which may be any
    task of the curriculum, not only the next one, and also away from the last task.

    Parameters
    ----------
    model
        A trained :class:`TaskSwitchGRU` (put in eval mode).
    tasks
        The curriculum, in the order of the model's output units; must match ``model.tasks``
        when the model knows its tasks.

    Attributes
    ----------
    last_probabilities : numpy.ndarray or None
        ``p`` at the last testing episode.
    last_j : float or None
        ``J`` at the last testing episode.
    """

    name = "rnn"

    def __init__(self, model: TaskSwitchGRU, tasks: Sequence[str]) -> None:
        super().__init__()
        if not isinstance(model, TaskSwitchGRU):
            raise ValueError(f"model must be a TaskSwitchGRU, got {type(model).__name__}")
        tasks = _check_tasks(tasks)
        if len(tasks) != model.n_tasks:
            raise ValueError(f"the model has {model.n_tasks} task outputs but {len(tasks)} tasks were given: {tasks!r}")
        if model.tasks is not None and tuple(model.tasks) != tasks:
            raise ValueError(f"tasks {tasks!r} differ from the tasks the model was trained on {tuple(model.tasks)!r}")
        self.model = model.eval()
        self.model_tasks = tasks
        self.history: list[np.ndarray] = []
        self.last_probabilities: np.ndarray | None = None
        self.last_j: float | None = None

    def reset(self, tasks: Sequence[str]) -> None:
        """Start a run (clears the indicator history); ``tasks`` must be the model's tasks."""
        tasks = _check_tasks(tasks)
        if tasks != self.model_tasks:
            raise ValueError(f"RNNSwitch was built for tasks {self.model_tasks!r}, not {tasks!r}")
        super().reset(tasks)
        self.history = []
        self.last_probabilities = None
        self.last_j = None

    def on_test_episode(
        self,
        task_index: int,
        steps_in_task: int,
        indicators: np.ndarray,
        survived_seconds: float,
        fell: bool,
    ) -> int | None:
        """Append the indicators to the history; switch to ``argmax p`` when ``J > 0``."""
        idx, ind = self._check_episode(task_index, steps_in_task, indicators, survived_seconds)
        if ind.shape != (self.model.n_indicators,):
            raise ValueError(f"indicators must have shape ({self.model.n_indicators},), got {ind.shape}")
        self.history.append(ind)
        p = self.model.probabilities(np.stack(self.history))[-1]
        best = int(np.argmax(p))
        j = float(p[best] - p[idx])
        self.last_probabilities, self.last_j = p, j
        return best if j > 0 else None


def save_task_switch_gru(model: TaskSwitchGRU, path: str | Path) -> Path:
    """Save a trained :class:`TaskSwitchGRU` (state dict incl. standardisation, tasks, sizes).

    Load it with :func:`load_task_switch_gru`.

    Parameters
    ----------
    model
        The model.
    path
        Target file (parent directories are created).

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    ValueError
        If ``model`` is not a :class:`TaskSwitchGRU` or ``model.tasks`` is not set.
    """
    if not isinstance(model, TaskSwitchGRU):
        raise ValueError(f"model must be a TaskSwitchGRU, got {type(model).__name__}")
    if model.tasks is None or len(model.tasks) != model.n_tasks:
        raise ValueError("the model does not know its tasks; set model.tasks (one name per output) before saving")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": _FORMAT,
            "config": {
                "n_indicators": model.n_indicators,
                "n_tasks": model.n_tasks,
                "hidden": model.hidden,
                "keep_prob": model.keep_prob,
            },
            "tasks": list(model.tasks),
            "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
        },
        path,
    )
    return path


def load_task_switch_gru(path: str | Path) -> tuple[TaskSwitchGRU, tuple[str, ...]]:
    """Load a model written by :func:`save_task_switch_gru`.

    Parameters
    ----------
    path
        The saved file.

    Returns
    -------
    model : TaskSwitchGRU
        The model (in eval mode, ``model.tasks`` set, standardisation restored).
    tasks : tuple of str
        The tasks of its output units (``model.tasks``).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is not a saved task-switching GRU.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no saved task-switching GRU at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several unpickling error types
        raise ValueError(f"cannot read {path} as a saved task-switching GRU: {exc}") from exc
    if not isinstance(blob, dict) or blob.get("format") != _FORMAT:
        raise ValueError(f"{path} is not a saved task-switching GRU (format {_FORMAT})")
    model = TaskSwitchGRU(**blob["config"])
    model.load_state_dict(blob["state_dict"])
    model.tasks = tuple(blob["tasks"])
    return model.eval(), model.tasks


_SPECS = ("tim", "bal", "bal<n> (bal1, bal2, bal5, bal10, ...)", "rnn")


def make_switch(spec: str, **kw: Any) -> SwitchingStrategy:
    """A switching strategy by name.

    Parameters
    ----------
    spec
        ``"tim"`` (needs ``steps=...``), ``"bal"`` (``n_successes`` from ``kw``, default 2),
        ``"bal<n>"`` e.g. ``"bal1"``, ``"bal2"``, ``"bal5"``, ``"bal10"``, or ``"rnn"`` (needs
        ``model=`` a :class:`TaskSwitchGRU` or a path to a saved one; ``tasks=`` defaults to
        the model's tasks). Case-insensitive.
    **kw
        Passed to the strategy's constructor.

    Raises
    ------
    ValueError
        On an unknown spec or missing/conflicting arguments.
    """
    if not isinstance(spec, str):
        raise ValueError(f"spec must be a string, got {spec!r}")
    key = spec.strip().lower()
    if key == "tim":
        if "steps" not in kw:
            raise ValueError("switching strategy 'tim' needs steps=[steps per task except the last]")
        return TimeSwitch(**kw)
    m = re.fullmatch(r"bal(\d*)", key)
    if m:
        if m.group(1):
            n = int(m.group(1))
            if "n_successes" in kw and kw["n_successes"] != n:
                raise ValueError(f"spec {spec!r} conflicts with n_successes={kw['n_successes']!r}")
            kw = {**kw, "n_successes": n}
        return BalanceSwitch(**kw)
    if key == "rnn":
        model = kw.pop("model", None)
        if model is None:
            raise ValueError("switching strategy 'rnn' needs model=TaskSwitchGRU (or a path to a saved one)")
        if isinstance(model, str | Path):
            model, _ = load_task_switch_gru(model)
        tasks = kw.pop("tasks", None)
        if tasks is None:
            tasks = getattr(model, "tasks", None)
            if tasks is None:
                raise ValueError("switching strategy 'rnn' needs tasks=... (the model does not know its tasks)")
        if kw:
            raise ValueError(f"unexpected argument(s) for 'rnn': {sorted(kw)}")
        return RNNSwitch(model, tasks)
    raise ValueError(f"unknown switching strategy {spec!r}; choose one of {list(_SPECS)}")
