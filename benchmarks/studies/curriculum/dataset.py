"""The RNN switching strategy's training data (Ch. 6.3.2): cross-entropy search over TIM curricula.

The cross-entropy method (:func:`.cem.cross_entropy_durations`) draws task durations of a TIM
curriculum; each draw is one learning run (:func:`.runner.run_curriculum`), scored by minus its
falls until it reaches the target return (63 % of direct learning's, :mod:`.study`); runs that
never reach it (including curricula that skip walking) take no part in the update. The dataset is
the best ``elite`` fraction of all scored runs: per run, the indicator vector of every testing
episode and the task it was learning, which :func:`.switching.train_task_switch_gru` learns to map
to the task to practise. Every run is saved as it finishes (``out/runs/<durations>.json``), so an
interrupted search resumes; the thesis's 6 x 96 runs of 3e5 steps are about 240 CPU-hours here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.studies.curriculum.study import reach
from ocrl.learning.curriculum.cem import CEConfig, cross_entropy_durations
from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum

__all__ = ["switch_dataset", "run_indicator_sequences", "train_switch_model"]


def run_indicator_sequences(run: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(indicators (T, 3), task indices (T,))`` of a run's testing episodes."""
    t = np.array([row[5:8] for row in run["tests"]], float).reshape(-1, 3)
    k = np.array([row[1] for row in run["tests"]], int)
    return t, k


def switch_dataset(
    base: CurriculumConfig,
    target: float,
    max_steps: Sequence[int],
    out,
    ce: CEConfig | None = None,
    log=print,
) -> dict[str, Any]:
    """Cross-entropy search over the TIM durations of ``base``'s curriculum (all tasks but the last).

    Parameters
    ----------
    base : CurriculumConfig
        System, curriculum (``"2task"`` or ``"3task"``), options, budget; its switch and TIM steps
        are replaced by each draw's.
    target : float
        Return a run must reach (63 % of direct learning's, e.g. ``summarize(...)["target_return"]``).
    max_steps : sequence of int
        Largest duration of each switched task; their sum must leave steps for the last task.
    out : path
        Folder of the saved runs and ``dataset.json``.
    ce : CEConfig, optional
        The search's settings (default: the thesis's 6 iterations x 96 runs, 10 % elite, 0.8).

    Returns
    -------
    dict
        ``ce`` (the search's result), ``dataset`` (``[[indicators, tasks], ...]`` as lists),
        ``tasks``.
    """
    ce = ce or CEConfig()
    tasks = base.tasks
    if len(tasks) < 2:
        raise ValueError("a switch dataset needs a curriculum of 2 or more tasks (2task or 3task)")
    if len(max_steps) != len(tasks) - 1:
        raise ValueError(f"max_steps needs {len(tasks) - 1} entries (one per task but the last), got {max_steps!r}")
    if sum(int(m) for m in max_steps) >= base.budget:
        raise ValueError(
            f"max_steps {list(max_steps)} leave no steps of the {base.budget}-step budget for the last task"
        )
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    runs: dict[tuple[int, ...], dict[str, Any]] = {}

    def score(durations: list[int]) -> float | None:
        key = tuple(int(d) for d in durations)
        f = out / "runs" / ("run_" + "_".join(map(str, key)) + ".json")
        if f.exists():
            run = json.loads(f.read_text())
        else:
            cfg = replace(base, switch="tim", tim_steps=key)
            run = run_curriculum(cfg)
            f.write_text(json.dumps(run))
        runs[key] = run
        hit = reach(run, target)
        log(f"switch dataset: durations {list(key)}: " + (f"{hit['falls']} falls to target" if hit else "no target"))
        return None if hit is None else -float(hit["falls"])

    res = cross_entropy_durations(score, [int(m) for m in max_steps], ce)
    scored = sorted((r for r in res["runs"] if r["score"] is not None), key=lambda r: -r["score"])
    unique: dict[tuple[int, ...], dict[str, Any]] = {}
    for r in scored:
        unique.setdefault(tuple(r["durations"]), r)
    n_keep = max(1, math.ceil(ce.elite * len(unique))) if unique else 0
    chosen = list(unique)[:n_keep]
    dataset = []
    for key in chosen:
        ind, k = run_indicator_sequences(runs[key])
        dataset.append([ind.tolist(), k.tolist()])
    result = {"ce": res, "dataset": dataset, "tasks": list(tasks), "target": float(target),
              "chosen_durations": [list(c) for c in chosen]}  # fmt: skip
    (out / "dataset.json").write_text(json.dumps(result))
    return result


def train_switch_model(dataset: dict[str, Any], path, **train_kw) -> dict[str, Any]:
    """Train the task-switch GRU on :func:`switch_dataset`'s result and save it to ``path``."""
    from ocrl.learning.curriculum.switching import save_task_switch_gru, train_task_switch_gru

    runs = [(np.asarray(i, float).reshape(-1, 3), np.asarray(k, int)) for i, k in dataset["dataset"]]
    if not runs:
        raise ValueError("the dataset holds no run that reached the target; nothing to train on")
    if len(runs) < 2:
        train_kw.setdefault("val_fraction", 0.0)
    model, info = train_task_switch_gru(runs, dataset["tasks"], **train_kw)
    model.tasks = tuple(dataset["tasks"])
    save_task_switch_gru(model, path)
    return info
