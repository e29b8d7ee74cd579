"""``ocrl curriculum``: direct learning against curricula over seeds (Ch. 6, Table 6.4).

Every (curriculum, options, switch, seed) is one cell of the study engine
(:func:`ocrl.benchmarks.engine.cells.run_json_cells`: saved as it finishes, resumable, local pool or
Dask); a running cell writes a checkpoint every :data:`CHECKPOINT_EVERY` steps and a killed study
resumes it from there, exactly as if uninterrupted. The summary follows Table 6.4:

* the **target** is ``(1 - 1/e) ~ 63 %`` of direct learning's return: the mean over the direct
  runs of their best mean testing return over a window of 10 % of the budget (:func:`peak_return`;
  the last 10 % would not do: DDPG's walking policies on Leo learn and then collapse, and the
  thesis's "total return obtained without the curriculum" is what direct learning attains). If
  that mean is not positive, 63 % of it would lie *above* it; the target is then the 63 % rise from
  the first testing episodes' mean to it, flagged as ``target_rule = "rise"``. The same table at the
  thesis's own threshold (Leo 526, Table 6.4) is ``at_thesis_target``;
* a run reaches it at the first testing episode on the final task whose return, averaged with the
  two before it (on the final task), is at least the target; its **time** (hours of robot time,
  steps x dt) and **falls** (learning episodes ended in a fall up to then) are recorded; runs that
  never reach it are left out of those means and lower the **success** rate;
* **significance** of the falls-to-target difference against direct learning: Welch's t-test
  and the Mann-Whitney U test (two-sided), and the reduction of the mean in per cent; the success
  rates against direct learning's by Fisher's exact test (``success_vs_direct``);
* **falls per phase** (:func:`falls_budget`, cf. Table 6.5): falls between the curriculum's task
  switches and over the whole budget, against direct learning's between the same steps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.learning.curriculum.runner import CurriculumConfig, run_curriculum

__all__ = [
    "curriculum_study", "summarize", "falls_budget", "study_status", "finished_summary", "THESIS_TABLE_6_4",
    "TARGET_FRACTION", "cell_name", "testing_windows", "finished_runs",
]  # fmt: skip

TARGET_FRACTION = 1.0 - 1.0 / math.e
#: Steps between a running cell's checkpoints (``cells/<name>.ckpt``, ~50 MB for Leo's 300k-step
#: buffer, removed once the cell is saved): a killed study loses at most this many steps per run.
CHECKPOINT_EVERY = 50_000
#: Table 6.4: (return threshold, time h, falls, success %), mean +- the thesis's interval.
THESIS_TABLE_6_4: dict[str, dict[str, dict[str, Any]]] = {
    "leo": {
        "direct": {"return": 526, "time_h": (1.21, 0.19), "falls": (4132, 337), "success": 93.75},
        "2task": {"return": 526, "time_h": (1.79, 0.13), "falls": (3017, 344), "success": 93.75},
        "3task": {"return": 526, "time_h": (1.70, 0.08), "falls": (2820, 192), "success": 90.63},
    },
    "hopper": {
        "direct": {"return": 1253, "time_h": (1.31, 0.21), "falls": (2407, 300), "success": 100.0},
        "2task": {"return": 1253, "time_h": (1.56, 0.17), "falls": (1243, 174), "success": 100.0},
    },
    "halfcheetah": {
        "direct": {"return": 807, "time_h": (1.69, 0.23), "falls": (2830, 277), "success": 100.0},
        "2task": {"return": 807, "time_h": (2.10, 0.23), "falls": (2027, 337), "success": 100.0},
    },
    "walker2d": {
        "direct": {"return": 925, "time_h": (2.07, 0.43), "falls": (2345, 493), "success": 87.5},
        "2task": {"return": 925, "time_h": (3.38, 0.23), "falls": (1850, 276), "success": 87.5},
    },
}


def cell_name(curriculum: str, options: str, switch: str, seed: int) -> str:
    """File-safe name of one run."""
    if curriculum == "direct":
        return f"direct_seed{seed}"
    opts = options.replace(",", "-").replace("+", "_") or "none"
    return f"{curriculum}_{opts}_{switch}_seed{seed}"


def _task(spec: tuple[dict[str, Any], int, str, int, str]) -> dict[str, Any]:
    """One cell ``(config dict, seed, checkpoint path, checkpoint_every, adam)`` (module level, so a
    process pool or Dask can pickle it); never raises."""
    import traceback

    d, seed, checkpoint, every, adam = spec
    try:
        cfg = CurriculumConfig(**{**d, "seed": int(seed), "tim_steps": _tuple(d.get("tim_steps"))})
        name = cell_name(cfg.curriculum, cfg.options, cfg.switch, cfg.seed)
        res = run_curriculum(
            cfg, log=lambda m: print(f"curriculum [{name}] {m}", flush=True), checkpoint=checkpoint,
            checkpoint_every=every, adam=adam,
        )  # fmt: skip
        return {"status": "ok", **res}
    except Exception as exc:  # noqa: BLE001 - a failed cell is reported, not raised
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _tuple(v):
    return None if v is None else tuple(int(x) for x in v)


def _final_task_tests(run: dict[str, Any]) -> np.ndarray:
    """Testing episodes on the curriculum's last task: rows ``[step, return]``."""
    last = len(run["tasks"]) - 1
    t = [(row[0], row[2]) for row in run["tests"] if row[1] == last]
    return np.array(t, float).reshape(-1, 2)


def final_return(run: dict[str, Any], fraction: float = 0.1) -> float | None:
    """Mean testing return on the final task over the last ``fraction`` of the run's steps."""
    t = _final_task_tests(run)
    if not len(t):
        return None
    sel = t[t[:, 0] >= (1.0 - fraction) * run["steps"]]
    return float((sel if len(sel) else t[-1:])[:, 1].mean())


def reach(run: dict[str, Any], target: float, window: int = 3) -> dict[str, Any] | None:
    """Step, hours and falls at which the run first reaches ``target`` (``None``: never)."""
    t = _final_task_tests(run)
    if not len(t):
        return None
    r = t[:, 1]
    for k in range(len(r)):
        if r[max(0, k - window + 1) : k + 1].mean() >= target:
            step = int(t[k, 0])
            falls = sum(e[4] for e in run["episodes"] if e[0] <= step)
            return {"step": step, "time_h": step * run["dt"] / 3600.0, "falls": int(falls)}
    return None


def _group_key(run: dict[str, Any]) -> str:
    c = run["run_config"]
    return "direct" if c["curriculum"] == "direct" else f"{c['curriculum']} {c['options']} {c['switch']}"


def peak_return(run: dict[str, Any], fraction: float = 0.1) -> float | None:
    """The run's best mean testing return (final task) over a window of ``fraction`` of its steps.

    Windows start at each testing episode and must end within the run; a run too short for one
    gives the mean of all its testing returns. Unlike :func:`final_return` this is not lowered by
    a collapse late in the run (DDPG's walking policies on Leo degrade after ~150k steps here).
    """
    t = _final_task_tests(run)
    if not len(t):
        return None
    w = fraction * run["steps"]
    best = None
    for s in t[:, 0]:
        if s + w > run["steps"]:
            break
        m = float(t[(t[:, 0] >= s) & (t[:, 0] < s + w), 1].mean())
        best = m if best is None else max(best, m)
    return float(t[:, 1].mean()) if best is None else best


def testing_windows(run: dict[str, Any], every: int) -> list[dict[str, Any]]:
    """A run's learning course in windows of ``every`` learning steps: per window the learning
    falls and the testing episodes' mean return, duration, share of falls and distance.

    Rows ``{"start", "end", "task", "falls", "tests", "return", "seconds", "fell_pct",
    "distance"}``; ``task`` is the task of the window's last testing episode (or of its end step,
    from the switches, when it has none) and the testing means are NaN then. ``distance`` is NaN for
    records without it. This is how to see, e.g., a walking phase that stands in place: long
    testing episodes, few falls, no distance.
    """
    every = int(every)
    if every <= 0:
        raise ValueError(f"every must be a positive number of steps, got {every!r}")
    t = np.array([row[:5] for row in run["tests"]], float).reshape(-1, 5)  # step, task, return, length, fell
    dist = np.array([row[8] if len(row) > 8 else np.nan for row in run["tests"]], float)
    ep = np.array([[e[0], e[4]] for e in run["episodes"]], float).reshape(-1, 2)  # end step, fell
    rows = []
    for start in range(0, int(run["steps"]), every):
        end = min(start + every, int(run["steps"]))
        sel = (t[:, 0] > start) & (t[:, 0] <= end)
        task = 0
        for sw in run["switches"]:
            if sw[0] < end:
                task = int(sw[2])
        if sel.any():
            task = int(t[sel][-1, 1])
        m = t[sel].mean(axis=0) if sel.any() else np.full(5, np.nan)
        rows.append({
            "start": start, "end": end, "task": run["tasks"][task],
            "falls": int(ep[(ep[:, 0] > start) & (ep[:, 0] <= end), 1].sum()), "tests": int(sel.sum()),
            "return": float(m[2]), "seconds": float(m[3] * run["dt"]), "fell_pct": float(100.0 * m[4]),
            "distance": float(dist[sel].mean()) if sel.any() else float("nan"),
        })  # fmt: skip
    return rows


def _target(direct: list[dict[str, Any]]) -> tuple[float | None, str | None, list[float]]:
    """63 % of direct learning's return (the mean of the direct runs' :func:`peak_return`); if
    that mean is not positive, 63 % of the rise from the first testing episodes to it."""
    peaks = [p for p in (peak_return(r) for r in direct) if p is not None]
    if not peaks:
        return None, None, peaks
    peak = float(np.mean(peaks))
    if peak > 0:
        return TARGET_FRACTION * peak, "fraction", peaks
    firsts = [float(_final_task_tests(r)[:3, 1].mean()) for r in direct if len(_final_task_tests(r))]
    start = float(np.mean(firsts))
    return start + TARGET_FRACTION * (peak - start), "rise", peaks


def _table(groups: dict[str, list[dict[str, Any]]], target: float | None, system: str) -> dict[str, Any]:
    from scipy import stats

    from ocrl.benchmarks.engine.stats import mean_ci95

    table: dict[str, Any] = {}
    direct_falls = None
    for key, rs in groups.items():
        hits = [reach(r, target) if target is not None else None for r in rs]
        ok = [h for h in hits if h is not None]
        entry = {
            "runs": len(rs),
            "seeds": sorted(r["run_config"]["seed"] for r in rs),
            "success_pct": 100.0 * len(ok) / len(rs) if rs else None,
            "time_h": mean_ci95([h["time_h"] for h in ok]),
            "falls_to_target": mean_ci95([h["falls"] for h in ok]),
            "falls_total": mean_ci95([r["falls"] for r in rs]),
            "peak_return": mean_ci95([peak_return(r) for r in rs]),
            "final_return": mean_ci95([final_return(r) for r in rs]),
            "falls_to_target_per_seed": {
                r["run_config"]["seed"]: (h["falls"] if h else None) for r, h in zip(rs, hits, strict=True)
            },
        }
        cur = rs[0]["run_config"]["curriculum"]
        entry["thesis"] = THESIS_TABLE_6_4.get(system, {}).get(cur)
        table[key] = entry
        if key == "direct":
            direct_falls = [h["falls"] for h in ok]
    for key, entry in table.items():
        if key == "direct" or not direct_falls:
            continue
        cf = [v for v in entry["falls_to_target_per_seed"].values() if v is not None]
        if len(cf) >= 2 and len(direct_falls) >= 2:
            welch = stats.ttest_ind(cf, direct_falls, equal_var=False)
            mw = stats.mannwhitneyu(cf, direct_falls, alternative="two-sided")
            entry["vs_direct"] = {
                "falls_reduction_pct": 100.0 * (1.0 - float(np.mean(cf)) / float(np.mean(direct_falls))),
                "welch_p": float(welch.pvalue),
                "mannwhitney_p": float(mw.pvalue),
                "significant_5pct": bool(welch.pvalue < 0.05),
            }
    if "direct" in table:
        d = table["direct"]
        d_ok = sum(v is not None for v in d["falls_to_target_per_seed"].values())
        for key, entry in table.items():
            if key == "direct":
                continue
            c_ok = sum(v is not None for v in entry["falls_to_target_per_seed"].values())
            # success is part of the result: a curriculum that rarely reaches the target is not
            # "safer" because its few successes fell less (Fisher's exact test on the 2x2 table)
            entry["success_vs_direct"] = {
                "reached": [c_ok, d_ok],
                "of": [entry["runs"], d["runs"]],
                "fisher_p": float(stats.fisher_exact([[c_ok, entry["runs"] - c_ok], [d_ok, d["runs"] - d_ok]]).pvalue),
            }
    return table


def _falls_between(run: dict[str, Any], lo: int, hi: int) -> int:
    """Learning falls of episodes ending at steps ``lo < step <= hi``."""
    return int(sum(e[4] for e in run["episodes"] if lo < e[0] <= hi))


def falls_budget(groups: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Falls over the whole budget and per curriculum phase, against direct learning's at the same steps.

    Table 6.5 of the thesis compares the balancing period with the same exploration of direct
    learning; here the phases are cut at the curriculum's task switches (the median switch step
    over its runs) and direct learning's falls are counted between the same steps. Per group:
    ``boundaries`` (steps), ``phases`` (per phase: ``curriculum`` / ``direct`` mean and CI of the
    falls, ``change_pct`` of the mean, Welch's and Mann-Whitney's two-sided p), and ``total`` the
    same over the budget.
    """
    from scipy import stats

    from ocrl.benchmarks.engine.stats import mean_ci95

    def compare(cur: list[int], dire: list[int]) -> dict[str, Any]:
        e: dict[str, Any] = {"curriculum": mean_ci95(cur), "direct": mean_ci95(dire)}
        if dire and np.mean(dire) > 0 and cur:
            e["change_pct"] = 100.0 * (float(np.mean(cur)) / float(np.mean(dire)) - 1.0)
        if len(cur) >= 2 and len(dire) >= 2:
            e["welch_p"] = float(stats.ttest_ind(cur, dire, equal_var=False).pvalue)
            e["mannwhitney_p"] = float(stats.mannwhitneyu(cur, dire, alternative="two-sided").pvalue)
        return e

    direct = groups.get("direct", [])
    out: dict[str, Any] = {}
    for key, rs in groups.items():
        if key == "direct" or not direct:
            continue
        n_sw = min(len(r["switches"]) for r in rs)
        bounds = [int(np.median([r["switches"][i][0] for r in rs])) for i in range(n_sw)]
        steps = int(min(r["steps"] for r in rs + direct))
        edges = [0, *bounds, steps]
        phases = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            e = compare([_falls_between(r, lo, hi) for r in rs], [_falls_between(r, lo, hi) for r in direct])
            phases.append({"steps": [lo, hi], **e})
        out[key] = {
            "boundaries": bounds,
            "phases": phases,
            "total": compare([_falls_between(r, 0, steps) for r in rs], [_falls_between(r, 0, steps) for r in direct]),
        }
    return out


def summarize(runs: list[dict[str, Any]], system: str, target: float | None = None) -> dict[str, Any]:
    """Table 6.4 from finished runs (see the module docstring): ``table`` at 63 % of direct
    learning's return, ``at_thesis_target`` at the thesis's own threshold for the system.

    ``target``, if given, replaces the 63 % target (``target_rule = "given"``): for runs compared
    with an earlier study's direct learning, whose target is known but whose runs are not here.
    """
    from ocrl.benchmarks.engine.stats import mean_ci95

    groups: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault(_group_key(r), []).append(r)
    direct = groups.get("direct", [])
    target_63, rule, peaks = _target(direct)
    if target is not None:
        if not np.isfinite(target):
            raise ValueError(f"target must be a finite return, got {target!r}")
        target, rule = float(target), "given"
    else:
        target = target_63
    thesis = THESIS_TABLE_6_4.get(system, {}).get("direct", {}).get("return")
    return {
        "target_return": target,
        "target_rule": rule,
        "direct_peak_return": mean_ci95(peaks),
        "direct_final_return": mean_ci95([final_return(r) for r in direct]),
        "table": _table(groups, target, system),
        "thesis_target_return": thesis,
        "at_thesis_target": _table(groups, float(thesis), system) if thesis is not None else None,
        "falls_budget": falls_budget(groups),
    }


def curriculum_study(
    out,
    base: CurriculumConfig,
    variants: list[tuple[str, str, str]],
    seeds: int,
    workers: int = 1,
    dask: str | None = None,
    log=print,
    first_seed: int = 0,
    checkpoint_every: int = CHECKPOINT_EVERY,
    adam: str = "fused",
) -> dict[str, Any]:
    """Run (or resume) ``variants`` = ``[(curriculum, options, switch), ...]`` for seeds
    ``first_seed .. first_seed + seeds - 1`` on ``base``'s system and budget. The summary covers
    every finished run of these variants in ``out/cells`` (also seeds another process ran: two
    processes can share one folder with disjoint seed ranges). A running cell saves a checkpoint
    every ``checkpoint_every`` steps and resumes from it when the study is run again. ``adam``: the
    optimisers' implementation (:data:`.runner.ADAM_IMPLEMENTATIONS`; cells finished before it
    existed used ``"single"``), recorded per run, not part of the cells' configuration. Writes
    ``out/curriculum.json``, ``out/curriculum.csv`` (cumulative falls and testing returns per run)
    and ``out/curriculum.png``."""
    from ocrl.benchmarks.engine.cells import run_json_cells
    from ocrl.io import provenance

    if int(seeds) < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds!r}")
    if int(checkpoint_every) < 1:
        raise ValueError(f"checkpoint_every must be >= 1 step, got {checkpoint_every!r}")
    from ocrl.learning.curriculum.runner import ADAM_IMPLEMENTATIONS

    if adam not in ADAM_IMPLEMENTATIONS:
        raise ValueError(f"unknown Adam implementation {adam!r}; known: {tuple(ADAM_IMPLEMENTATIONS)}")
    out = Path(out)
    common = {k: v for k, v in base.to_dict().items() if k not in ("curriculum", "options", "switch", "seed")}
    common = json.loads(json.dumps(common))
    specs = []
    for cur, opts, sw in variants:  # validate every variant before running any
        spec = {**common, "curriculum": cur, "options": opts if cur != "direct" else "", "switch": sw}
        if cur == "direct":
            spec["tim_steps"] = None  # one task: nothing to time
        CurriculumConfig(**{**spec, "tim_steps": _tuple(spec["tim_steps"])})
        specs.append(spec)
    tasks = {}
    if int(first_seed) < 0:
        raise ValueError(f"first_seed must be >= 0, got {first_seed!r}")
    for k in range(int(first_seed), int(first_seed) + int(seeds)):  # seed-major: an interrupted study stays balanced
        for spec in specs:
            name = cell_name(spec["curriculum"], spec["options"], spec["switch"], k)
            tasks[name] = (spec, k, str(out / "cells" / f"{name}.ckpt"), int(checkpoint_every), adam)

    def describe(name, res):
        return f"{res['falls']} falls, {res['steps']} steps, {res['wall_s'] / 60:.1f} min"

    results, failures = run_json_cells(
        tasks, _task, out / "cells", common, workers=workers, dask=dask,
        log=lambda m: log(f"curriculum: {m}"), describe=describe,
        on_saved=lambda name: _remove_checkpoint(out / "cells" / f"{name}.ckpt"),
    )  # fmt: skip
    runs = [results[n] for n in tasks if n in results]
    runs += _other_finished(out / "cells", specs, common, exclude=set(tasks))
    summary = summarize(runs, base.system)
    result = {
        "benchmark": "curriculum",
        "config": {
            **common,
            "variants": [list(v) for v in variants],
            "seeds": int(seeds),
            "first_seed": int(first_seed),
        },
        **summary,
        "failures": [{k: f.get(k) for k in ("cell", "error")} for f in failures],
        "provenance": provenance(),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "curriculum.json").write_text(json.dumps(result, indent=1))
    _write_csv(runs, out / "curriculum.csv")
    if runs:
        try:
            _plot(runs, summary, out / "curriculum.png")
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
            log(f"curriculum: plot failed: {exc}")
    return result


def _remove_checkpoint(path: Path) -> None:
    path.unlink(missing_ok=True)
    Path(f"{path}.json").unlink(missing_ok=True)


def _cells_dir(out) -> Path:
    cells = Path(out) / "cells"
    if not cells.is_dir():
        raise FileNotFoundError(f"{out} holds no study (no cells folder)")
    return cells


def _cell_records(cells: Path):
    """``(name, kind, record)`` per JSON file of a cells folder, by name: ``kind`` is ``"checkpoint"``
    for a running cell's sidecar (``<name>.ckpt.json``), ``"cell"`` for a saved cell."""
    for f in sorted(cells.glob("*.json")):
        if f.name.endswith(".ckpt.json"):
            yield f.name[: -len(".ckpt.json")], "checkpoint", json.loads(f.read_text())
        else:
            yield f.stem, "cell", json.loads(f.read_text())


def study_status(out) -> list[dict[str, Any]]:
    """Progress of a study folder: one row per finished cell (``done``: falls, peak and final
    return, wall time) and per checkpointed running or killed cell (``checkpoint``: step of the
    last checkpoint, falls so far), sorted by cell name."""
    cells = _cells_dir(out)
    rows = []
    for name, kind, r in _cell_records(cells):
        if kind == "checkpoint":
            rows.append({"cell": name, "state": "checkpoint", **r})
            continue
        if r.get("status") != "ok":
            rows.append({"cell": name, "state": "failed", "error": r.get("error")})
            continue
        rows.append({
            "cell": name, "state": "done", "step": r["steps"], "budget": r["steps"], "falls": r["falls"],
            "peak_return": peak_return(r), "final_return": final_return(r), "wall_s": r["wall_s"],
        })  # fmt: skip
    for f in sorted(cells.glob("*.ckpt")):  # checkpoints written before sidecars existed
        if not Path(f"{f}.json").exists():
            rows.append({"cell": f.stem, "state": "checkpoint", "step": None, "budget": None, "falls": None,
                         "wall_s": None})  # fmt: skip
    return sorted(rows, key=lambda row: row["cell"])


def finished_runs(out) -> list[tuple[str, dict[str, Any]]]:
    """``(cell name, record)`` of each finished (``status == "ok"``) cell of a study folder, by name."""
    return [(n, r) for n, kind, r in _cell_records(_cells_dir(out)) if kind == "cell" and r.get("status") == "ok"]


def finished_summary(out, target: float | None = None) -> dict[str, Any]:
    """Table 6.4 (:func:`summarize`) over the finished cells of a study folder, while it runs.

    All finished cells must share one configuration (system, budget, algorithm, ...); a folder
    mixing configurations raises ``ValueError`` naming the cells that differ from the first.
    ``target``: a given target return instead of 63 % of the folder's direct learning.
    """
    done = finished_runs(out)
    names, runs = [n for n, _ in done], [r for _, r in done]
    if not runs:
        raise ValueError(f"{out} has no finished cell yet")
    odd = [n for n, r in zip(names, runs, strict=True) if r.get("config") != runs[0].get("config")]
    if odd:
        raise ValueError(f"{out} mixes configurations: {', '.join(odd)} differ from {names[0]}")
    return {"runs": len(runs), **summarize(runs, runs[0]["run_config"]["system"], target=target)}


def _other_finished(cells: Path, specs, common, exclude: set[str]) -> list[dict[str, Any]]:
    """Finished runs of the same variants and configuration under other seeds."""
    import re

    found = []
    for spec in specs:
        stem = cell_name(spec["curriculum"], spec["options"], spec["switch"], 0)[: -len("0")]
        for f in sorted(cells.glob(f"{stem}*.json")):
            if f.stem in exclude or not re.fullmatch(re.escape(stem) + r"\d+", f.stem):
                continue
            row = json.loads(f.read_text())
            if row.get("config") == common and row.get("status") == "ok":
                found.append(row)
    return found


def _write_csv(runs, path) -> None:
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["group", "seed", "kind", "step", "task", "value"])
        for r in runs:
            g, s = _group_key(r), r["run_config"]["seed"]
            falls = 0
            for e in r["episodes"]:
                if e[4]:
                    falls += 1
                    w.writerow([g, s, "cumulative_falls", e[0], r["tasks"][e[1]], falls])
            for t in r["tests"]:
                w.writerow([g, s, "test_return", t[0], r["tasks"][t[1]], t[2]])


def _plot(runs, summary, path) -> None:
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    colors: dict[str, str] = {}
    grid = np.linspace(0, max(r["steps"] for r in runs), 200)
    curves: dict[str, list[np.ndarray]] = {}
    for r in runs:
        g = _group_key(r)
        first = g not in colors
        c = colors.setdefault(g, f"C{len(colors)}")
        ep = np.array(r["episodes"], float).reshape(-1, 5)
        if len(ep):
            a1.plot(ep[:, 0], np.cumsum(ep[:, 4]), color=c, lw=1, alpha=0.7, label=g if first else None)
        t = np.array([[x[0], x[2]] for x in r["tests"]], float).reshape(-1, 2)
        if len(t):
            k = min(5, len(t))  # moving mean over 5 testing episodes: single tests are very noisy
            smooth = np.convolve(t[:, 1], np.ones(k) / k, mode="valid")
            a2.plot(t[k - 1 :, 0], smooth, color=c, lw=0.6, alpha=0.35)
            curves.setdefault(g, []).append(np.interp(grid, t[k - 1 :, 0], smooth, left=np.nan, right=np.nan))
        for sw in r["switches"]:
            a1.axvline(sw[0], color=c, ls="--", lw=0.5, alpha=0.5)
    for g, cs in curves.items():
        with warnings.catch_warnings():  # grid points before any run's first test are all-NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(np.array(cs), axis=0) if len(cs) > 1 else cs[0]
        a2.plot(grid, med, color=colors[g], lw=2, label=f"{g} (median of {len(cs)})")
    a1.set_xlabel("learning steps")
    a1.set_ylabel("cumulative falls")
    a2.set_xlabel("learning steps")
    a2.set_ylabel("testing-episode return")
    if summary.get("target_return") is not None:
        a2.axhline(summary["target_return"], color="k", ls=":", lw=1, label="target (63 % of direct)")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    a1.set_title("falls while learning (dashed: task switches)", fontsize=9)
    a2.set_title("testing episodes (no noise; thin: runs, 5-test mean)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
