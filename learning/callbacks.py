"""Stable-Baselines3 callbacks: a tqdm progress bar, periodic assessment, a start-state curriculum,
best-policy selection."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

__all__ = [
    "TqdmCallback",
    "ProgressFile",
    "read_progress",
    "PeriodicAssessment",
    "StartCurriculum",
    "KeepBestPolicy",
    "policy_state",
    "set_policy_state",
]


class TqdmCallback(BaseCallback):
    """A tqdm progress bar over the environment steps of one ``learn`` call (no ``rich`` needed)."""

    def __init__(self, desc: str = "training") -> None:
        super().__init__()
        self.desc = desc
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        total = self.locals.get("total_timesteps", 0) - self.model.num_timesteps
        self.bar = tqdm(total=max(total, 0), desc=self.desc, unit="step", dynamic_ncols=True, leave=False)

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class ProgressFile(BaseCallback):
    """Write a training's progress to a small JSON file every ``every_s`` seconds (atomically).

    For trainings in other processes (a process pool, a Dask cluster on a shared file system): the
    process that waits for them reads the file (:func:`read_progress`) and shows steps, rate,
    ETA and the best assessed score so far. The file holds ``steps`` and ``total`` (of this
    ``learn`` call), ``steps_per_s`` (since its start), ``eta_s``, ``best`` (the best score of the
    run's :class:`KeepBestPolicy`, when :meth:`watch` was given one, else ``None``), ``done``
    and the wall time ``time``.
    """

    def __init__(self, path, every_s: float = 2.0) -> None:
        super().__init__()
        from pathlib import Path

        if not every_s > 0:
            raise ValueError(f"every_s must be > 0, got {every_s!r}")
        self.path, self.every_s = Path(path), float(every_s)
        self.keep_best: KeepBestPolicy | None = None
        self._t0 = self._last = 0.0
        self._start = self._total = 0

    def watch(self, keep_best: KeepBestPolicy | None) -> None:
        """Report ``keep_best.best`` (the best assessed score) as ``best``."""
        self.keep_best = keep_best

    def _write(self, done: bool = False) -> None:
        import json
        import time

        from ocrl.io import write_atomic

        steps = int(self.model.num_timesteps) - self._start
        wall = time.perf_counter() - self._t0
        rate = steps / wall if wall > 0 else 0.0
        best = None if self.keep_best is None or not np.isfinite(self.keep_best.best) else float(self.keep_best.best)
        data = {"steps": steps, "total": self._total, "steps_per_s": rate,
                "eta_s": (self._total - steps) / rate if rate > 0 else None, "best": best, "done": done,
                "time": time.time()}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, json.dumps(data).encode())

    def _on_training_start(self) -> None:
        import time

        self._t0 = self._last = time.perf_counter()
        self._start = int(self.model.num_timesteps)
        self._total = int(self.locals.get("total_timesteps", 0)) - self._start
        self._write()

    def _on_step(self) -> bool:
        import time

        now = time.perf_counter()
        if now - self._last >= self.every_s:
            self._last = now
            self._write()
        return True

    def _on_training_end(self) -> None:
        self._write(done=True)


def read_progress(path) -> dict[str, Any] | None:
    """The last progress a :class:`ProgressFile` wrote to ``path`` (``None`` if none yet)."""
    import json
    from pathlib import Path

    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class PeriodicAssessment(BaseCallback):
    """Call ``assess(model) -> dict`` every ``every`` environment steps and keep the history."""

    def __init__(
        self,
        assess: Callable[[Any], dict],
        every: int,
    ) -> None:
        super().__init__()
        if int(every) < 1:
            raise ValueError(f"every must be >= 1 step, got {every!r}")
        self.assess = assess
        self.every = int(every)
        self.history: list[dict] = []
        self._next = self.every

    def _on_step(self) -> bool:
        if self.model.num_timesteps < self._next:
            return True
        self._next += self.every
        res = {"steps": int(self.model.num_timesteps), **self.assess(self.model)}
        self.history.append(res)
        return True


class StartCurriculum(BaseCallback):
    """Widen the box of random start states linearly with the learner's experience.

    At ``t`` environment steps (the model's ``num_timesteps``, so continued training goes on
    where the schedule stood) the training environments get the half-widths
    ``box_from + min(1, t / steps) * (box_to - box_from)`` through their ``set_start_box``
    method: a reverse curriculum (Florensa et al. 2017) that starts near the goal, where the
    learner first finds reward, and ends at the full set of starts.

    Parameters
    ----------
    steps : int
        Steps over which the box grows (>= 1); afterwards it stays at ``box_to``.
    box_from, box_to : array_like
        Half-widths at the start and at the end of the schedule.
    update_every : int
        Steps between updates of the environments' box.
    """

    def __init__(self, steps: int, box_from, box_to, update_every: int = 500) -> None:
        super().__init__()
        if int(steps) < 1 or int(update_every) < 1:
            raise ValueError(f"steps and update_every must be >= 1, got {steps!r}, {update_every!r}")
        self.steps = int(steps)
        self.box_from = np.asarray(box_from, float)
        self.box_to = np.asarray(box_to, float)
        if self.box_from.shape != self.box_to.shape:
            raise ValueError(f"box_from and box_to differ in shape: {self.box_from.shape} vs {self.box_to.shape}")
        self.update_every = int(update_every)
        self._last: int | None = None

    def box(self, t: int) -> np.ndarray:
        """The half-widths after ``t`` environment steps."""
        f = min(1.0, max(0.0, t / self.steps))
        return self.box_from + f * (self.box_to - self.box_from)

    def _apply(self) -> None:
        self._last = int(self.model.num_timesteps)
        self.training_env.env_method("set_start_box", self.box(self._last))

    def _on_training_start(self) -> None:
        self._apply()

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self._last >= self.update_every:
            self._apply()
        return True


#: The network states of an SBX policy (flax ``TrainState``\ s, by attribute).
_SBX_STATES = ("actor_state", "qf_state", "vf_state")


def policy_state(model) -> Any:
    """A snapshot of ``model``'s policy networks, for :func:`set_policy_state`: a copy of the
    torch ``state_dict`` (SB3), or SBX's flax train states themselves (immutable: an update
    makes new ones, so holding them is a snapshot)."""
    import copy

    policy = model.policy
    # SBX's policies are torch modules too (SB3's BasePolicy), with no torch parameters
    states = {k: getattr(policy, k) for k in _SBX_STATES if getattr(policy, k, None) is not None}
    if states:
        return states
    return copy.deepcopy(policy.state_dict())


def set_policy_state(model, state: Any) -> None:
    """Load a :func:`policy_state` snapshot back into ``model``'s policy."""
    policy = model.policy
    if set(state) <= set(_SBX_STATES):
        for k, v in state.items():
            setattr(policy, k, v)
    else:
        policy.load_state_dict(state)


class KeepBestPolicy(BaseCallback):
    """Assess the deterministic policy every ``every`` steps on its own task and keep the best.

    The assessment runs ``episodes`` deterministic episodes on ``eval_env`` (the training
    environment with its fixed start: no exploring starts) and scores them by the learner's own
    experience, nothing else: with ``objective="return"`` the discounted return
    ``sum gamma^k r_k``; with ``objective="cost"`` minus the task's own cost of the episode's
    trajectory, ``eval_env.unwrapped.trajectory_cost(x, u)`` of the states ``info["x"]`` (from
    the reset on) and controls ``info["u"]`` (no shaping, whose terminal potential can reorder
    policies that end a little off the goal; the swing-up's cost (3.6), by which the regret is
    measured), an episode that terminates before its time limit (a constraint violation)
    scoring ``-inf``. At the end
    of training the policy is assessed once more and the best of all assessed policies is loaded
    back into the model (SAC's policy keeps moving by a few per cent of the cost from one
    assessment to the next at a constant learning rate; SB3's ``EvalCallback`` does the same
    selection on disk). ``history`` lists ``(steps, return)``; ``best_steps`` says which was kept.

    Parameters
    ----------
    eval_env : gymnasium.Env
        Environment of the assessment episodes (true, unscaled rewards).
    every : int
        Environment steps between assessments (>= 1).
    gamma : float
        Discount of the return.
    episodes : int
        Deterministic episodes per assessment.
    assess_at_start : bool
        Assess the policy the training starts from too, so it can be kept (continued training:
        a learner moved to another system keeps its old policy unless it finds a better one
        there; without it the continued run's few assessments compete with the best of many).
    objective : {"return", "cost"}
        What an episode scores (see above).
    """

    OBJECTIVES = ("return", "cost")

    def __init__(
        self,
        eval_env,
        every: int,
        gamma: float,
        episodes: int = 1,
        assess_at_start: bool = False,
        objective: str = "return",
    ) -> None:
        super().__init__()
        if int(every) < 1 or int(episodes) < 1:
            raise ValueError(f"every and episodes must be >= 1, got {every!r}, {episodes!r}")
        if objective not in self.OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; choose one of {list(self.OBJECTIVES)}")
        self.objective = objective
        self.eval_env = eval_env
        self.every = int(every)
        self.gamma = float(gamma)
        self.episodes = int(episodes)
        self.assess_at_start = bool(assess_at_start)
        self.history: list[tuple[int, float]] = []
        self.best: float = -np.inf
        self.best_steps: int | None = None
        self.eval_steps = 0
        self._best_state = None
        self._next = 0

    def assess(self) -> float:
        """Mean score (:attr:`objective`) of the deterministic policy over ``episodes`` episodes."""
        task_cost = getattr(self.eval_env.unwrapped, "trajectory_cost", None)
        if self.objective == "cost" and task_cost is None:
            raise TypeError(f"objective='cost' needs a trajectory_cost(x, u) method of the environment {self.eval_env}")
        total = 0.0
        for i in range(self.episodes):
            obs, info = self.eval_env.reset(seed=i)
            ret, disc, term, trunc = 0.0, 1.0, False, False
            xs, us = [info.get("x")], []
            while not (term or trunc):
                action, _ = self.model.predict(obs, deterministic=True)
                obs, r, term, trunc, info = self.eval_env.step(action)
                ret += disc * float(r)
                disc *= self.gamma
                xs.append(info.get("x"))
                us.append(info.get("u"))
                self.eval_steps += 1
            if self.objective == "cost":
                if term:
                    return -np.inf
                ret = -float(task_cost(xs, us))
            total += ret
        return total / self.episodes

    def _check(self) -> None:
        score = self.assess()
        t = int(self.model.num_timesteps)
        self.history.append((t, score))
        if score > self.best:
            self.best, self.best_steps = score, t
            self._best_state = policy_state(self.model)

    def _on_training_start(self) -> None:
        self._next = int(self.model.num_timesteps) + self.every
        if self.assess_at_start:
            self._check()

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self._next:
            self._next += self.every
            self._check()
        return True

    def _on_training_end(self) -> None:
        if not self.history or self.history[-1][0] != self.model.num_timesteps:
            self._check()
        if self._best_state is not None:
            set_policy_state(self.model, self._best_state)

    def summary(self) -> dict:
        """What the selection did (for the run's record)."""
        return {
            "best_steps": self.best_steps,
            "best_return": self.best,
            "history": [[t, r] for t, r in self.history],
            "assessment_env_steps": self.eval_steps,
        }


class SafetyMonitor(BaseCallback):
    """Counts the safety events of training as the learner experiences them (thesis Fig. 4.4):
    falls (``info["fell"]``), steps with a constraint violation (``info["violated"]``),
    steps whose nominal controller reported a failure (``info["nominal_success"] is False``; it
    then applied its shifted previous plan) and episodes, from the environment's step infos.
    ``history`` holds ``(steps, falls, violations)`` at every episode end, for cumulative curves."""

    def __init__(self) -> None:
        super().__init__()
        self.falls = 0
        self.violations = 0
        self.nominal_failures = 0
        self.episodes = 0
        self.history: list[tuple[int, int, int]] = []

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", [])
        dones = self.locals.get("dones", [False] * len(infos))
        for info, done in zip(infos, dones, strict=False):
            self.falls += int(bool(info.get("fell", False)))
            self.violations += int(bool(info.get("violated", False)))
            self.nominal_failures += int(info.get("nominal_success", True) is False)
            if done:
                self.episodes += 1
                self.history.append((int(self.num_timesteps), self.falls, self.violations))
        return True

    def summary(self) -> dict:
        """Totals so far: falls, violating steps, nominal-controller failures, episodes, steps."""
        return {
            "falls": self.falls,
            "violations": self.violations,
            "nominal_failures": self.nominal_failures,
            "episodes": self.episodes,
            "steps": int(self.num_timesteps),
        }
