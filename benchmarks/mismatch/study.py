"""A mismatch study end to end: plan the cells, run the missing ones, write summary, plot and report.

Outputs in the study folder (a contract for outside scripts): ``cells/<cell>.json`` (one per
finished cell, with the configuration), ``summary.json``, ``regret.png``, ``learning.png`` (with
a learning method) and ``report.md``; ``summary.json``, the plots and the report are rewritten
after each stage, so a run that stops leaves what it had.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.engine.cells import run_json_cells
from ocrl.benchmarks.mismatch.methods import (
    ADAPTIVE,
    LEARNING,
    METHODS,
    STOCHASTIC,
    CellTask,
    StudySettings,
    cell_name,
    run_cell,
)
from ocrl.benchmarks.mismatch.problem import Knob, MismatchProblem
from ocrl.io import provenance, write_json

__all__ = ["run_mismatch", "plan", "summarise", "check_methods", "parse_values"]

#: Bump when a cell's computation changes so that stored cells are not reused.
CELL_VERSION = 2  # 2: Coulomb knobs integrated implicitly; the learning methods and their settings


def check_methods(names: Sequence[str]) -> tuple[str, ...]:
    """Validate method names; ``ValueError`` listing the valid ones. Returns them in canonical order."""
    names = tuple(names)
    bad = [n for n in names if n not in METHODS]
    if bad or not names:
        raise ValueError(f"unknown or no method(s) {bad}; methods are {', '.join(METHODS)}")
    return tuple(m for m in METHODS if m in names)


def parse_values(text: str) -> tuple[float, ...]:
    """``START:STOP:STEP`` (``STOP`` included) or a comma list, as sorted unique finite floats."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if not step > 0 or stop < start:
                raise ValueError
            n = math.floor((stop - start) / step + 1e-9) + 1
            values = [round(start + i * step, 9) for i in range(n)]
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"invalid values {text!r}: use START:STOP:STEP with STEP > 0 or a comma list") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ValueError(f"invalid values {text!r}: need at least one finite number")
    return tuple(sorted(set(values)))


def plan(methods: Sequence[str], values: Sequence[float], seeds: int) -> list[tuple[str, float, int]]:
    """``(method, value, seed)`` of every cell: the stochastic methods get seeds ``0..seeds-1``, the others 0."""
    return [(m, float(v), s) for m in methods for v in values for s in (range(seeds) if m in STOCHASTIC else (0,))]


def run_mismatch(
    problem: MismatchProblem,
    knob: str,
    values: Sequence[float],
    out_dir: str | Path,
    *,
    methods: Sequence[str] = ("OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt"),
    seeds: int = 1,
    settings: StudySettings | None = None,
    workers: int = 1,
    dask: str | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or resume) a mismatch study and write its outputs; returns the summary.

    Parameters
    ----------
    problem : MismatchProblem
        The robot and the task.
    knob : str
        What the plant changes: a parameter of the System (``"damping:joint2"``) or a plant
        option (``"plant.coulomb"``, ``"plant.delay"``), see :class:`~ocrl.benchmarks.mismatch.problem.Knob`.
    values : sequence of float
        The plant's values of the knob.
    out_dir : path
        The study folder; cells already in it (of the same configuration) are not recomputed.
    methods : sequence of str
        Names of :data:`~ocrl.benchmarks.mismatch.methods.METHODS`.
    seeds : int
        Seeds of the stochastic methods (``RL``).
    settings : StudySettings, optional
        Nominal value, estimator and RL settings.
    workers, dask
        Local worker processes, or the address of a Dask scheduler.
    log : callable
        Receives one line per event.
    """
    methods = check_methods(methods)
    values = tuple(sorted({float(v) for v in values}))
    if not values:
        raise ValueError("no knob values given")
    if int(seeds) < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds!r}")
    out = Path(out_dir).resolve()
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder")
    settings = settings or StudySettings()
    settings = StudySettings(**{**settings.__dict__, "out_dir": str(out)})
    system, ocp = problem.build(knob)  # fail here, not in every worker, on a bad problem or knob
    k = Knob(knob)
    if any(m in LEARNING for m in methods):
        from ocrl.benchmarks.mismatch.learned import check_learning_settings

        check_learning_settings(settings)
    if any(m in ADAPTIVE for m in methods) and not (settings.estimate or k.is_parameter):
        raise ValueError(f"the knob {knob!r} is not a model parameter: give the parameters the adaptive methods "
                         "estimate (estimate=..., --estimate)")
    for name in settings.estimate:
        if name not in system.param_names:
            raise ValueError(f"cannot estimate {name!r}: {system.name}'s parameters are {list(system.param_names)}")
    config = {"cell_version": CELL_VERSION, "problem": problem.to_dict(), "knob": knob, "settings": settings.to_dict()}
    tasks = {cell_name(m, v, s): CellTask(m, v, s, problem, knob, settings) for m, v, s in plan(methods, values, seeds)}
    # RL trains once per seed: its first value's cells go first (with everything else), the rest and
    # RL-adapt (which continues RL's saved policy) after
    first = {n for n, t in tasks.items()
             if t.method not in ("RL", "RL-adapt") or (t.method == "RL" and t.value == values[0])
             or (t.method == "RL-adapt" and "RL" not in methods and t.value == values[0])}
    stages = [{n: tasks[n] for n in tasks if n in first}, {n: tasks[n] for n in tasks if n not in first}]
    log(f"mismatch study of {problem.name}: knob {knob}, {len(values)} values, methods {', '.join(methods)}, "
        f"{len(tasks)} cells -> {out}")
    done: dict[str, dict] = {}
    failures: list[dict] = []
    for stage in stages:
        if not stage:
            continue
        d, f = run_json_cells(stage, run_cell, out / "cells", config, workers=workers, dask=dask, log=log,
                              describe=_describe)
        done.update(d)
        failures.extend(f)
        summary = summarise(done, methods, values, seeds, problem, knob, settings, system, ocp)
        summary["failed_cells"] = [{"cell": x["cell"], "error": x.get("error")} for x in failures]
        write_outputs(summary, out, config)
    log(f"summary, regret.png and report.md in {out}")
    return summary


def _describe(name: str, res: dict[str, Any]) -> str:
    cost = res.get("cost")
    return f"cost {cost:.4g}, {res.get('failures', 0)} failed steps, {res['wall_s']:.1f} s " if cost is not None \
        else f"no cost ({res.get('solver_status', 'diverged')}), {res['wall_s']:.1f} s "


#: Largest distance of each state from the goal for "reached the goal" (at the end of the trajectory)
#: and "settled" (over the last :data:`SETTLE_WINDOW` seconds of a closed loop), in the states' units.
GOAL_TOL = 0.1
#: The final stretch (s) a closed loop must stay within :data:`GOAL_TOL` of the goal to be settled.
SETTLE_WINDOW = 1.0


def _task(x, ocp, wrap) -> dict[str, Any] | None:
    """The outcome of a stored trajectory against the problem's goal (see :func:`ocrl.ocp.task_outcome`)."""
    from ocrl.ocp import task_outcome

    if not x:
        return None
    window = min(SETTLE_WINDOW, 0.25 * ocp.horizon)
    out = task_outcome(x, ocp.dt, ocp.cost.x_ref, wrap=wrap, settle_tol=GOAL_TOL, settle_window=window)
    out["reached"] = bool(np.all(np.asarray(out["final_errors"]) <= GOAL_TOL))
    return out


def _weights(problem: MismatchProblem, ocp) -> dict[str, Any]:
    """What the cells were scored with: the task as the OCP has it (resolved defaults included)."""
    return {"x0": ocp.x0.tolist(), "goal": ocp.cost.x_ref.tolist(), "q": np.diag(ocp.cost.W).tolist(),
            "r": np.diag(ocp.cost.V).tolist(), "horizon": ocp.horizon, "dt": ocp.dt, "gamma": ocp.gamma,
            "u_max": ocp.u_max.tolist(), "rti_horizon": problem.rti_horizon,
            "goal_tol": GOAL_TOL, "settle_window": min(SETTLE_WINDOW, 0.25 * ocp.horizon)}


def _warnings(summary: dict[str, Any]) -> list[str]:
    """Plain-language warnings about cells whose task failed, whatever their solver said."""
    values, knob, out = summary["values"], summary["knob"], []
    bad_oc = [v for v, ok, c in zip(values, summary["oc_reached"], summary["oc_cost"], strict=True)
              if c is not None and ok is False]
    if bad_oc:
        out.append(f"OC did not reach the goal at {knob} = {', '.join(f'{v:g}' for v in bad_oc)} (final state more "
                   f"than {GOAL_TOL:g} from it in some state): regrets against it are not meaningful there. "
                   "Check the weights, the horizon and the control bounds (see the task above).")
    for m in summary["methods"]:
        if m == "OC":
            continue
        col = summary["rows"][m]
        missed = [v for v, r in zip(values, col["reached"], strict=True) if r is not None and r < 1]
        loose = [v for v, r, st in zip(values, col["reached"], col["settled"], strict=True)
                 if r is not None and r >= 1 and st is not None and st < 1]
        if missed:
            out.append(f"{m} did not reach the goal at {knob} = {', '.join(f'{v:g}' for v in missed)}.")
        if loose:
            out.append(f"{m} ended at the goal but did not stay within {GOAL_TOL:g} of it over the last "
                       f"{summary['weights']['settle_window']:g} s at {knob} = {', '.join(f'{v:g}' for v in loose)}.")
    return out


def summarise(done: dict[str, dict], methods, values, seeds: int, problem: MismatchProblem, knob: str,
              settings: StudySettings, system, ocp=None) -> dict[str, Any]:
    """Per method and value: mean cost and regret (cost - OC's cost at that value, Student-t 95 % CI
    over seeds), failed steps, bound violations, the final distance to the goal, whether the task
    was reached (``reached``, ``settled``: the fraction of the runs, see :data:`GOAL_TOL`), the
    estimate; ``oc_reached`` per value, ``weights`` (the task the cells were scored with) and
    ``warnings`` (cells whose task failed)."""
    from ocrl.benchmarks.engine.stats import mean_ci
    from ocrl.ocp import periodic_states

    if ocp is None:
        _, ocp = problem.build(knob)
    wrap = periodic_states(system)

    oc = [done.get(cell_name("OC", v, 0), {}).get("cost") for v in values]
    oc_task = [_task(done.get(cell_name("OC", v, 0), {}).get("x"), ocp, wrap) for v in values]
    rows: dict[str, dict[str, list]] = {}
    for m in methods:
        col: dict[str, list] = {k: [] for k in ("cost", "regret", "ci_low", "ci_high", "n", "failures",
                                                "violation_samples", "final_error", "p_hat_final", "reached",
                                                "settled")}
        for i, v in enumerate(values):
            runs = [done[n] for n in (cell_name(m, v, s) for s in range(seeds if m in STOCHASTIC else 1)) if n in done]
            costs = [r["cost"] for r in runs if r.get("cost") is not None]
            c = mean_ci(costs)
            col["cost"].append(c["mean"])
            if oc[i] is None or not costs:
                r = {"mean": None, "ci_low": None, "ci_high": None}
            else:
                r = mean_ci([x - oc[i] for x in costs])
            col["regret"].append(r["mean"])
            col["ci_low"].append(r["ci_low"])
            col["ci_high"].append(r["ci_high"])
            col["n"].append(len(runs))
            col["failures"].append(sum(int(x.get("failures", 0)) for x in runs) if runs else None)
            col["violation_samples"].append(sum(int(x.get("violation_samples", 0)) for x in runs) if runs else None)
            tasks = [t for t in (_task(x.get("x"), ocp, wrap) for x in runs) if t is not None]
            col["final_error"].append(max(t["final_error"] for t in tasks) if tasks else None)
            col["reached"].append(float(np.mean([t["reached"] for t in tasks])) if tasks else None)
            col["settled"].append(float(np.mean([t["settled"] for t in tasks])) if tasks else None)
            hats = [x["p_hat_final"] for x in runs if "p_hat_final" in x]
            col["p_hat_final"].append(hats[0] if hats else None)
            if m in LEARNING:
                col.setdefault("curves", []).append([_curve(x, oc[i]) for x in runs])
                col.setdefault("samples", []).append(max((int(x.get("samples", 0)) for x in runs), default=None))
                col.setdefault("fallbacks", []).append([x["fallbacks"] for x in runs if "fallbacks" in x] or None)
                col.setdefault("wall_s", []).append([round(float(x["wall_s"]), 1) for x in runs if "wall_s" in x])
        rows[m] = col
    nominal = settings.nominal
    if nominal is None and Knob(knob).is_parameter:
        nominal = float(system.p0[list(system.param_names).index(knob)])
    summary = {"problem": problem.name, "knob": knob, "nominal": nominal, "values": list(values),
               "methods": list(methods), "seeds": int(seeds), "oc_cost": oc,
               "oc_converged": [c is not None for c in oc],
               "oc_reached": [None if t is None else t["reached"] for t in oc_task],
               "estimate": list(settings.estimate or ((knob,) if Knob(knob).is_parameter else ())), "rows": rows,
               "break_even": break_even(rows, values), "weights": _weights(problem, ocp)}
    summary["warnings"] = _warnings(summary)
    return summary


def _curve(cell: dict[str, Any], oc: float | None) -> dict[str, list]:
    """A learning method's curve: plant samples and the evaluation episodes' regret (``None``: no cost)."""
    pts = cell.get("curve", [])
    return {"samples": [int(p["samples"]) for p in pts],
            "regret": [None if p["cost"] is None or oc is None else float(p["cost"] - oc) for p in pts]}


def break_even(rows: dict[str, dict[str, list]], values) -> dict[str, float | None]:
    """Per frozen NMPC method: the first knob value at which RL's mean regret is below it (``None``: nowhere)."""
    if "RL" not in rows:
        return {}
    out = {}
    for m in ("iNMPC", "NMPC"):
        if m not in rows:
            continue
        out[m] = next((float(v) for v, a, b in zip(values, rows["RL"]["regret"], rows[m]["regret"], strict=True)
                       if a is not None and b is not None and a < b), None)
    return out


def write_outputs(summary: dict[str, Any], out: Path, config: dict[str, Any]) -> None:
    """``summary.json`` (with provenance), ``regret.png`` and ``report.md``, each written atomically."""
    from ocrl.benchmarks.mismatch.report import plot_learning, plot_regret, write_report

    prov = provenance(config)
    write_json(out / "summary.json", {**summary, "provenance": prov})
    plot_regret(summary, out / "regret.png", prov)
    plot_learning(summary, out / "learning.png", prov)
    write_report(summary, out / "report.md")


def load_summary(out_dir: str | Path) -> dict[str, Any]:
    """The ``summary.json`` of a study folder."""
    return json.loads((Path(out_dir) / "summary.json").read_text())
