"""Algorithm 3 of Ch. 6: curriculum learning on SB3 DDPG/TD3 with transfer options and switching.

A run learns the tasks of a curriculum (:data:`.tasks.CURRICULA`) one after the other on one
system for a fixed budget of learning steps. At every task change the options of that change
apply (Algorithm 3):

* ``pv``: keep the policy and value networks (and their targets and optimisers); without it
  both start anew, and then (as in the thesis) the updates wait ``learning_starts`` samples again;
* ``rb``: keep the replay buffer; ``rr``: keep it with every stored reward re-evaluated for the
  new task (``r += Delta r``, :func:`.tasks.reward_difference`); neither: an empty buffer.

The replay buffer is a queue. Under TIM its length is the current task's number of steps, so the
previous task's samples leave the queue during the current task (Ch. 6.4.3); under BAL and RNN,
whose task lengths are unknown in advance, it holds the whole run.

Every 31st episode is a testing episode (Ch. 6.4.2). Here it is run on a separate instance of the
current task's environment with the deterministic policy: it adds no learning step, no fall and
no sample (the thesis counts falls of learning episodes only). After it the performance indicators
(:mod:`.indicators`) are computed and the switching strategy (:mod:`.switching`) decides whether
to change the task. Falls are the learning episodes that ended in the task's absorbing set, over
all tasks (the thesis's conservative count).

Hyper-parameters (Ch. 6.4.2): actor and critic 400-300 ReLU, actor learning rate 1e-4, critic
1e-3, ``tau`` 0.001, ``gamma`` 0.99, minibatch 64, 1000 samples before the first update (collected
by the policy plus noise, not uniformly random actions), one gradient step per time step, critic
L2 regularisation ``0.001 ||theta_c||^2`` (as Adam weight decay 0.002, on all critic parameters),
OU exploration ``sigma`` 0.15, ``theta`` 0.2 (in the normalised action space).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.learning.curriculum.tasks import (
    CURRICULA,
    SYSTEM_TASKS,
    SYSTEMS,
    TOTAL_STEPS,
    control_dt,
    make_task,
    reward_difference,
)

__all__ = ["CurriculumConfig", "run_curriculum", "parse_options", "THESIS_HYPER", "TRANSFER_OPTIONS"]

TRANSFER_OPTIONS = ("pv", "rb", "rr")
#: Ch. 6.4.2's DDPG parameters.
THESIS_HYPER: dict[str, Any] = {
    "learning_rate": 1e-4,  # actor
    "critic_learning_rate": 1e-3,
    "critic_l2": 1e-3,
    "tau": 0.001,
    "gamma": 0.99,
    "batch_size": 64,
    "learning_starts": 1000,
    "net_arch": [400, 300],
    "ou_sigma": 0.15,
    "ou_theta": 0.2,
}
#: Ch. 6.4.3: the TIM strategy's task lengths as fractions of the budget (all tasks but the last).
TIM_FRACTIONS = {"2task": (0.17,), "3task": (0.07, 0.10)}
TIM_FRACTIONS_WALKER = {"2task": (0.29,)}


def parse_options(text: str, n_changes: int) -> tuple[tuple[str, ...], ...]:
    """``"pv,rb"`` (every task change) or ``"pv,rb+pv"`` (one set per change) -> per-change option sets."""
    if n_changes == 0:
        return ()
    parts = [p for p in str(text).split("+")]
    if len(parts) == 1:
        parts = parts * n_changes
    if len(parts) != n_changes:
        raise ValueError(
            f"options {text!r} give {len(parts)} sets for {n_changes} task changes (separate sets with '+')"
        )
    out = []
    for p in parts:
        opts = tuple(o.strip().lower() for o in p.split(",") if o.strip() and o.strip().lower() != "none")
        bad = [o for o in opts if o not in TRANSFER_OPTIONS]
        if bad:
            raise ValueError(f"unknown transfer options {bad}; known: {TRANSFER_OPTIONS} (or 'none')")
        if "rb" in opts and "rr" in opts:
            raise ValueError("options rb and rr exclude each other (rr is rb with re-evaluated rewards)")
        out.append(opts)
    return tuple(out)


@dataclass(frozen=True)
class CurriculumConfig:
    """One curriculum-learning run (data; :func:`run_curriculum` executes it).

    Attributes
    ----------
    system : {"leo", "hopper", "halfcheetah", "walker2d"}
    curriculum : {"direct", "2task", "3task"}
    options : str
        Transfer options at the task changes, e.g. ``"pv,rb"`` or, per change, ``"pv,rb+pv,rb"``.
    switch : str
        ``"tim"``, ``"bal1"``/``"bal2"``/``"bal5"``/``"bal10"`` or ``"rnn"`` (needs ``rnn_model``).
    total_steps : int or None
        Learning steps of the run (default Ch. 6.4.2's: Leo 3e5, Hopper and HalfCheetah 6e5, Walker2d 7e5).
    tim_steps : tuple of int or None
        TIM: steps of every task but the last (default :data:`TIM_FRACTIONS` of the budget).
    algo : {"ddpg", "td3"}
    test_every : int
        Every ``test_every``-th episode is a testing episode (31).
    success_seconds : float
        BAL: a testing episode balanced this long without falling is a success (5 s).
    rnn_model : str or None
        Path of a trained task-switch GRU (:func:`.switching.save_task_switch_gru`).
    env_kwargs : dict
        Passed to every task's environment (Leo: ``torso_mass_scale`` for the perturbed models).
    hyper : dict
        Overrides of :data:`THESIS_HYPER`.
    seed : int
    """

    system: str = "leo"
    curriculum: str = "2task"
    options: str = "pv,rb"
    switch: str = "tim"
    total_steps: int | None = None
    tim_steps: tuple[int, ...] | None = None
    algo: str = "ddpg"
    test_every: int = 31
    success_seconds: float = 5.0
    rnn_model: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyper: dict[str, Any] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; known: {SYSTEMS}")
        if self.curriculum not in CURRICULA:
            raise ValueError(f"unknown curriculum {self.curriculum!r}; known: {tuple(CURRICULA)}")
        missing = [t for t in CURRICULA[self.curriculum] if t not in SYSTEM_TASKS[self.system]]
        if missing:
            raise ValueError(f"the {self.curriculum} curriculum needs tasks {missing}, which {self.system} lacks")
        if self.algo not in ("ddpg", "td3"):
            raise ValueError(f"algo must be 'ddpg' or 'td3', got {self.algo!r}")
        if self.total_steps is not None and int(self.total_steps) < 1:
            raise ValueError(f"total_steps must be >= 1, got {self.total_steps!r}")
        if int(self.test_every) < 2:
            raise ValueError(f"test_every must be >= 2 episodes, got {self.test_every!r}")
        unknown = set(self.hyper) - set(THESIS_HYPER)
        if unknown:
            raise ValueError(f"unknown hyper-parameters {sorted(unknown)}; known: {sorted(THESIS_HYPER)}")
        parse_options(self.options, len(self.tasks) - 1)
        if self.switch.startswith("rnn") and not self.rnn_model:
            raise ValueError("switch 'rnn' needs rnn_model, the path of a trained task-switch GRU")
        if self.tim_steps is not None:
            if len(self.tim_steps) != len(self.tasks) - 1 or any(int(s) < 0 for s in self.tim_steps):
                raise ValueError(
                    f"tim_steps needs {len(self.tasks) - 1} step counts >= 0 (one per task but the last), "
                    f"got {self.tim_steps!r}"
                )
            if sum(self.tim_steps) >= self.budget:
                raise ValueError(
                    f"tim_steps {self.tim_steps} leave no steps of the {self.budget}-step budget for walking"
                )

    @property
    def tasks(self) -> tuple[str, ...]:
        return CURRICULA[self.curriculum]

    @property
    def budget(self) -> int:
        return int(self.total_steps if self.total_steps is not None else TOTAL_STEPS[self.system])

    @property
    def tim_task_steps(self) -> tuple[int, ...]:
        """TIM's steps of every task but the last."""
        if self.tim_steps is not None:
            return tuple(int(s) for s in self.tim_steps)
        fr = (TIM_FRACTIONS_WALKER if self.system == "walker2d" else {}).get(self.curriculum) or TIM_FRACTIONS.get(
            self.curriculum, ()
        )
        return tuple(int(round(f * self.budget)) for f in fr)

    @property
    def hyperparams(self) -> dict[str, Any]:
        return {**THESIS_HYPER, **self.hyper}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["tim_steps"] = list(self.tim_steps) if self.tim_steps is not None else None
        return d


def _algo_class(name: str, critic_lr: float, critic_weight_decay: float):
    """DDPG/TD3 with the critic's own learning rate and L2 regularisation (Ch. 6.4.2), the policy
    acting from the first step, and the exploration noise kept across ``learn`` calls on request."""
    from ocrl.learning.algorithms import algorithm_class

    if name not in ("ddpg", "td3"):
        raise ValueError(f"curriculum runs use ddpg or td3, not {name!r}")
    return algorithm_class(name, critic_learning_rate=critic_lr, critic_weight_decay=critic_weight_decay,
                           warmup="policy", keep_noise_state=True)


#: Adam implementations for the actor and critic optimisers (torch's ``torch.optim.Adam`` flags).
#: ``"fused"`` (the default) and ``"single"`` compute the same update (they agree to one float32
#: ulp per step); fused is faster on the CPU (``benchmarks/perf_curriculum.py``). Not part of
#: :class:`CurriculumConfig`: like the torch version it changes rounding, not the algorithm, and is
#: recorded in each run's result (``adam``).
ADAM_IMPLEMENTATIONS = {"fused": {"fused": True}, "single": {"foreach": False}}


def _new_model(cfg: CurriculumConfig, env, buffer_size: int, seed: int, adam: str = "fused"):
    from stable_baselines3.common.logger import Logger

    from ocrl.learning.exploration import ThesisOUNoise

    h = cfg.hyperparams
    # critic L2 0.001 ||theta||^2 is Adam weight decay 0.002
    cls = _algo_class(cfg.algo, float(h["critic_learning_rate"]), 2.0 * float(h["critic_l2"]))
    n_act = int(np.prod(env.action_space.shape))
    model = cls(
        "MlpPolicy",
        env,
        learning_rate=h["learning_rate"],
        buffer_size=int(buffer_size),
        learning_starts=int(h["learning_starts"]),
        batch_size=int(h["batch_size"]),
        tau=float(h["tau"]),
        gamma=float(h["gamma"]),
        train_freq=1,
        gradient_steps=1,
        action_noise=ThesisOUNoise(sigma=h["ou_sigma"], size=n_act, theta=h["ou_theta"], seed=seed),
        policy_kwargs={"net_arch": list(h["net_arch"]), "optimizer_kwargs": dict(ADAM_IMPLEMENTATIONS[adam])},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # no log folder per learn() call
    return model


def _ordered(buf) -> dict[str, np.ndarray]:
    """The buffer's transitions, oldest first."""
    n = buf.buffer_size if buf.full else buf.pos
    idx = np.r_[buf.pos : buf.buffer_size, 0 : buf.pos] if buf.full else np.arange(n)
    return {
        k: getattr(buf, k)[idx]
        for k in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
    }


def _rebuffer(model, old, capacity: int, reward_offset: float | None, system: str):
    """A new replay buffer of ``capacity`` holding the newest transitions of ``old`` (``None``:
    empty), their rewards shifted by ``reward_offset * Delta r`` when not ``None``."""
    from stable_baselines3.common.buffers import ReplayBuffer

    new = ReplayBuffer(
        int(capacity), model.observation_space, model.action_space, device="cpu", n_envs=1,
        handle_timeout_termination=True,
    )  # fmt: skip
    if old is None:
        return new
    data = _ordered(old)
    n = len(data["rewards"])
    keep = min(n, int(capacity))
    for k, v in data.items():
        getattr(new, k)[:keep] = v[n - keep :]
    if reward_offset:
        o, a, nx = (new.observations[:keep, 0], new.actions[:keep, 0], new.next_observations[:keep, 0])
        new.rewards[:keep, 0] += (reward_offset * reward_difference(system, o, a, nx)).astype(new.rewards.dtype)
    new.pos = keep % int(capacity)
    new.full = keep == int(capacity)
    return new


def _max_steps(env) -> int:
    u = env.unwrapped
    for obj in (u, env):
        for attr in ("max_steps", "max_episode_steps"):
            m = getattr(obj, attr, None)
            if m and m > 0:
                return int(m)
    if env.spec is not None and env.spec.max_episode_steps:
        return int(env.spec.max_episode_steps)
    raise ValueError(f"cannot tell the maximum episode length of {env}")


def _test_episode(model, env, seed: int) -> dict[str, Any]:
    obs, _ = env.reset(seed=seed)
    ret, n, fell, info = 0.0, 0, False, {}
    while True:
        act, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(act)
        ret += float(r)
        n += 1
        if term or trunc:
            fell = bool(info.get("fell", term))
            break
    return {"return": ret, "length": n, "fell": fell, "distance": float(info.get("distance", np.nan))}


class _Run:
    """Mutable state of one run (counters and records)."""

    def __init__(self, cfg: CurriculumConfig, switch, dt: float, log) -> None:
        self.cfg, self.switch, self.dt, self.log = cfg, switch, dt, log
        self.step = 0
        self.falls = 0
        self.episodes: list[list] = []  # [end step, task, return, length, fell]
        self.tests: list[list] = []  # [step, task, return, length, fell, *indicators]
        self.switches: list[list] = []  # [step, from task, to task]
        self.since_test = 0
        self.next_log = 0
        self.t0, self.step0 = time.perf_counter(), 0  # for the logged rate


def _callback(run: _Run, task_index: int, model_ref: dict, test_env, max_len: int):
    from stable_baselines3.common.callbacks import BaseCallback

    from ocrl.learning.curriculum.indicators import indicator_vector

    cfg = run.cfg

    class CurriculumCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.task_index = task_index
            self.ep_return = 0.0
            self.ep_len = 0
            self.next_task: int | None = None

        def _on_step(self) -> bool:
            run.step += 1
            self.ep_return += float(self.locals["rewards"][0])
            self.ep_len += 1
            if run.step >= run.next_log:
                last = run.tests[-1][2] if run.tests else float("nan")
                rate = (run.step - run.step0) / max(1e-9, time.perf_counter() - run.t0)
                run.log(f"step {run.step}/{cfg.budget} task {cfg.tasks[task_index]}: {run.falls} falls, "
                        f"last test return {last:.1f}, {rate:.0f} steps/s")  # fmt: skip
                run.next_log += max(1, cfg.budget // 10)
            if not self.locals["dones"][0]:
                return True
            info = self.locals["infos"][0]
            fell = bool(info.get("fell", False)) and not info.get("TimeLimit.truncated", False)
            run.falls += int(fell)
            run.episodes.append([run.step, task_index, round(self.ep_return, 4), self.ep_len, int(fell)])
            self.ep_return, self.ep_len = 0.0, 0
            run.since_test += 1
            if run.since_test < cfg.test_every - 1:
                return True
            run.since_test = 0
            model = model_ref["model"]
            test = _test_episode(model, test_env, seed=cfg.seed * 100_003 + len(run.tests))
            ind = indicator_vector(model, test["length"], max_len)
            run.tests.append(
                [run.step, task_index, round(test["return"], 4), test["length"], int(test["fell"]),
                 *[float(v) for v in ind], test["distance"]]
            )  # fmt: skip
            j = run.switch.on_test_episode(task_index, self.num_timesteps_in_task, ind, test["length"] * run.dt,
                                           test["fell"])  # fmt: skip
            if j is not None and j != task_index:
                self.next_task = int(j)
                return False
            return True

        @property
        def num_timesteps_in_task(self) -> int:
            return run.step - model_ref["task_start"]

    return CurriculumCallback()


def run_curriculum(
    cfg: CurriculumConfig,
    log=None,
    checkpoint: str | Path | None = None,
    checkpoint_every: int = 50_000,
    adam: str = "fused",
) -> dict[str, Any]:
    """Execute one curriculum-learning run (Algorithm 3), optionally resumable mid-run.

    Parameters
    ----------
    cfg : CurriculumConfig
    log : callable, optional
        Receives progress lines (every tenth of the budget, task changes, checkpoints).
    checkpoint : path, optional
        File of the run's checkpoint. If it exists (and holds a run of the same ``cfg``) the run
        continues from it; while running, the whole state (networks, optimisers, replay buffer,
        environments, noise, switching strategy, records and the global random generators) is
        written there every ``checkpoint_every`` steps, so a killed run loses at most that many
        steps. A resumed run continues exactly as the uninterrupted one would have (tested). The
        file is left in place at the end; the caller removes it once the result is saved.
    checkpoint_every : int
        Steps between checkpoints (> 0).
    adam : {"fused", "single"}
        Implementation of the Adam optimisers (:data:`ADAM_IMPLEMENTATIONS`; same update, fused is
        faster). A resumed run keeps the optimisers of its checkpoint, hence their implementation.

    Returns
    -------
    dict
        ``episodes`` (per learning episode ``[end step, task index, return, length, fell]``),
        ``tests`` (per testing episode ``[step, task index, return, length, fell, length
        indicator, TD error, critic norm, distance]``), ``switches`` (``[step, from, to]``),
        ``falls``, ``tasks``, ``dt`` (s per step), ``wall_s``, ``resumed_at`` (steps at which the
        run was resumed from its checkpoint), ``provenance`` (versions, git commit, host: one entry
        for the start and one per resumption), ``adam`` (the implementation of the optimisers, read
        from them at the end: ``"fused"`` or ``"single"``) and the run's configuration (``run_config``).
    """
    from ocrl.io import provenance
    from ocrl.learning.torch_cpu import configure_torch_cpu

    flushed = configure_torch_cpu(1)
    say = log or (lambda *_: None)
    if int(checkpoint_every) < 1:
        raise ValueError(f"checkpoint_every must be >= 1 step, got {checkpoint_every!r}")
    if adam not in ADAM_IMPLEMENTATIONS:
        raise ValueError(f"unknown Adam implementation {adam!r}; known: {tuple(ADAM_IMPLEMENTATIONS)}")
    t0 = time.perf_counter()
    st = _load_checkpoint(checkpoint, cfg) if checkpoint is not None else None
    if st is None:
        st = _fresh_state(cfg, say)
    else:
        say(f"resumed from {checkpoint} at step {st['run'].step}")
        st["resumed_at"].append(st["run"].step)
    st.setdefault("provenance", []).append(provenance())  # one per process that ran a part
    run: _Run = st["run"]
    run.log, run.t0, run.step0 = say, time.perf_counter(), run.step
    tasks, budget, changes = cfg.tasks, cfg.budget, parse_options(cfg.options, len(cfg.tasks) - 1)
    timed = cfg.switch == "tim"
    offset = {t: (1.0 if t == "walk" else 0.0) for t in tasks}  # task reward = r_b + offset * Delta r
    envs, test_envs, switch, ref = st["envs"], st["test_envs"], st["switch"], st["ref"]
    while run.step < budget:
        i, prev, model = st["i"], st["prev"], st["model"]
        task = tasks[i]
        if st["cb"] is None:  # start task i
            limit = switch.step_limit(i)
            n = budget - run.step if (i == len(tasks) - 1 or limit is None) else min(int(limit), budget - run.step)
            capacity = max(1, n) if timed else budget
            if model is None:
                model = _new_model(cfg, envs[task], capacity, cfg.seed, adam)
                model.replay_buffer = _rebuffer(model, None, capacity, None, cfg.system)
            else:
                opts = changes[max(i, 1) - 1]  # the options of the change into task i
                old_buffer = model.replay_buffer
                if "pv" in opts:
                    model.set_env(envs[task])  # its episode starts anew
                else:
                    model = _new_model(cfg, envs[task], capacity, cfg.seed + 1000 * (len(run.switches) + 1), adam)
                keep = "rb" in opts or "rr" in opts
                shift = offset[task] - offset[prev] if "rr" in opts else None
                model.replay_buffer = _rebuffer(model, old_buffer if keep else None, capacity, shift, cfg.system)
                if "pv" in opts and not keep:
                    # an emptied buffer: the updates wait for learning_starts new samples, as at the start
                    # (Ch. 6.4.3; meanwhile the transferred policy acts)
                    model.learning_starts = model.num_timesteps + int(cfg.hyperparams["learning_starts"])
            ref.update(model=model, task_start=run.step)
            say(f"task {i} ({task}): up to {n} steps, replay buffer {capacity}")
            st.update(model=model, cb=_callback(run, i, ref, test_envs[task], _max_steps(test_envs[task])),
                      task_end=run.step + n, first_chunk=True)  # fmt: skip
        cb = st["cb"]
        while run.step < st["task_end"] and cb.next_task is None:
            k = st["task_end"] - run.step
            if checkpoint is not None:
                k = min(k, int(checkpoint_every) - run.step % int(checkpoint_every))
            # within a task, later chunks continue the exploration noise (SB3's learn() resets it)
            model.keep_noise_state = not st["first_chunk"]
            model.learn(k, reset_num_timesteps=False, callback=cb)
            st["first_chunk"] = False
            if checkpoint is not None and cb.next_task is None and run.step < budget:
                _save_checkpoint(checkpoint, cfg, st, elapsed=time.perf_counter() - t0)
                say(f"checkpoint at step {run.step}")
        st["cb"] = None
        if run.step >= budget or i == len(tasks) - 1 and cb.next_task is None:
            break
        nxt = i + 1 if cb.next_task is None else cb.next_task
        run.switches.append([run.step, i, int(nxt)])
        say(f"switch at step {run.step}: {tasks[i]} -> {tasks[nxt]}")
        st["prev"], st["i"] = task, int(nxt)
        run.since_test = 0
    return {
        "run_config": cfg.to_dict(),
        "tasks": list(tasks),
        "dt": run.dt,
        "falls": run.falls,
        "episodes": run.episodes,
        "tests": run.tests,
        "switches": run.switches,
        "steps": run.step,
        "wall_s": st["wall_before"] + time.perf_counter() - t0,
        "resumed_at": st["resumed_at"],
        "torch_flush_denormal": flushed,
        "adam": _adam_of(st["model"]),
        "provenance": st["provenance"],
    }


def _adam_of(model) -> str | None:
    """``"fused"`` or ``"single"``: the implementation of ``model``'s optimisers (``None``: no model)."""
    if model is None:
        return None
    optimisers = (model.actor.optimizer, model.critic.optimizer)
    kinds = {"fused" if opt.defaults.get("fused") else "single" for opt in optimisers}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _fresh_state(cfg: CurriculumConfig, say) -> dict[str, Any]:
    from ocrl.learning.curriculum.switching import make_switch

    tasks = cfg.tasks
    if cfg.switch == "tim":
        switch = make_switch("tim", steps=cfg.tim_task_steps)
    elif cfg.switch.startswith("bal"):
        switch = make_switch(cfg.switch, success_seconds=cfg.success_seconds)
    elif cfg.switch == "rnn":
        from ocrl.learning.curriculum.switching import load_task_switch_gru

        gru, gru_tasks = load_task_switch_gru(cfg.rnn_model)
        if tuple(gru_tasks) != tuple(tasks):
            raise ValueError(f"the task-switch GRU knows tasks {tuple(gru_tasks)}, the curriculum has {tasks}")
        switch = make_switch("rnn", model=gru, tasks=gru_tasks)
    else:
        raise ValueError(f"unknown switch {cfg.switch!r}; known: tim, bal1, bal2, bal5, bal10, rnn")
    switch.reset(tasks)
    envs = {t: make_task(cfg.system, t, seed=cfg.seed, **cfg.env_kwargs) for t in dict.fromkeys(tasks)}
    test_envs = {t: make_task(cfg.system, t, seed=cfg.seed + 7919, **cfg.env_kwargs) for t in envs}
    run = _Run(cfg, switch, control_dt(envs[tasks[-1]]), say)
    return {
        "run": run, "switch": switch, "envs": envs, "test_envs": test_envs, "ref": {}, "model": None,
        "i": 0, "prev": None, "cb": None, "task_end": 0, "first_chunk": True, "wall_before": 0.0,
        "resumed_at": [],
    }  # fmt: skip


#: Version of the checkpoint layout (a file of another version is refused, not misread).
_CHECKPOINT_FORMAT = 1


def _save_checkpoint(path, cfg: CurriculumConfig, st: dict[str, Any], elapsed: float) -> None:
    """Pickle the run's whole state to ``path`` atomically (write, fsync, rename); ``elapsed``:
    wall time of this process's part of the run."""
    from ocrl.io import write_atomic
    from ocrl.learning.curriculum.checkpoint import dumps_state

    run = st["run"]
    log, run.log = run.log, None
    cb = st["cb"]
    state = {
        **{k: v for k, v in st.items() if k != "cb"},
        "cb": None if cb is None else {"task_index": cb.task_index, "ep_return": cb.ep_return, "ep_len": cb.ep_len},
        "wall_before": st["wall_before"] + float(elapsed),
    }
    envs = [*st["envs"].values(), *st["test_envs"].values()]
    try:
        blob = dumps_state({"format": _CHECKPOINT_FORMAT, "config": cfg.to_dict(), "state": state}, envs)
    finally:
        run.log = log
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_atomic(Path(path), blob)
    # a small sidecar for progress reports (``ocrl curriculum-status``) without unpickling
    info = {"step": run.step, "budget": cfg.budget, "falls": run.falls, "task": cfg.tasks[st["i"]],
            "wall_s": state["wall_before"], "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}  # fmt: skip
    write_atomic(Path(f"{path}.json"), json.dumps(info).encode())


def _load_checkpoint(path, cfg: CurriculumConfig) -> dict[str, Any] | None:
    """The state saved in ``path`` (``None`` if there is no such file), with the global random
    generators restored. Raises ``ValueError`` for a checkpoint of another configuration or format."""
    from ocrl.learning.curriculum.checkpoint import loads_state

    path = Path(path)
    if not path.exists():
        return None
    data = loads_state(path.read_bytes())
    if data.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is a checkpoint of format {data.get('format')}, not {_CHECKPOINT_FORMAT}; remove it")
    if data["config"] != cfg.to_dict():
        raise ValueError(f"{path} is a checkpoint of another run ({data['config']}); remove it or use another --out")
    st = data["state"]
    cbs = st["cb"]
    if cbs is not None:
        i = cbs["task_index"]
        test_env = st["test_envs"][cfg.tasks[i]]
        cb = _callback(st["run"], i, st["ref"], test_env, _max_steps(test_env))
        cb.ep_return, cb.ep_len = cbs["ep_return"], cbs["ep_len"]
        st["cb"] = cb
    return st
