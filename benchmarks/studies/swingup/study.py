"""One study end to end: check the inputs, run the missing cells, write the output files.

Outputs in the folder (a contract read by outside scripts): ``cells.csv`` (+ ``cells.meta.json``),
``trajectories/*.npz``, ``summary.json``, ``regret.png``, ``trajectories.png``, ``report.md``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ocrl.benchmarks.engine.backends import DaskBackend, LocalBackend
from ocrl.benchmarks.studies.swingup.methods import CellContext
from ocrl.benchmarks.studies.swingup.profiles import Profile
from ocrl.benchmarks.studies.swingup.runner import (
    Cell,
    RunReport,
    execute,
    method_hashes,
    plan_cells,
    run_cells,
)
from ocrl.benchmarks.studies.swingup.store import CellStore
from ocrl.io import jsonable, provenance, write_atomic

__all__ = ["Study", "prepare_study", "open_backend", "run_study", "write_outputs"]


@dataclass
class Study:
    """A checked study, ready to run."""

    profile: Profile
    out_dir: Path
    ctx: CellContext
    cells: list[Cell]
    store: CellStore
    configs: dict[str, dict]
    hashes: dict[str, str]


def prepare_study(profile: Profile, out_dir: str | os.PathLike) -> Study:
    """Validate ``profile`` and the output folder; no computation yet.

    Raises
    ------
    ValueError
        Bad profile values, or an output folder holding cells of another configuration
        (:class:`~ocrl.benchmarks.studies.swingup.store.ConfigMismatch`).
    """
    profile.validate()
    out = Path(out_dir).resolve()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    ctx = CellContext(out_dir=str(out), duration=profile.duration, rl_steps=profile.rl_steps,
                      rl_algo=profile.rl_algo, rl_variant=profile.rl_variant, adapt_fraction=profile.adapt_fraction,
                      rl_schedule_steps=profile.rl_schedule_steps, learned_samples=profile.learned_samples)
    store = CellStore(out)
    configs, hashes = method_hashes(profile.methods, ctx)
    store.check_config(configs, hashes)
    cells = plan_cells(profile.methods, profile.mu, profile.seeds)
    return Study(profile, out, ctx, cells, store, configs, hashes)


def open_backend(workers: int | None = None, dask: str | None = None, timeout: float = 10.0):
    """A :class:`LocalBackend` (``workers``, default the CPU count) or, with ``dask``, a
    :class:`DaskBackend` connected to that scheduler address (raises ``ValueError`` if unreachable)."""
    if dask:
        return DaskBackend(dask, fn=execute, timeout=timeout)
    return LocalBackend(workers if workers is not None else (os.cpu_count() or 1), fn=execute)


def write_outputs(study: Study, rep: RunReport, backend_desc: str, t0: float, final: bool = True) -> dict[str, Any]:
    """Compute the summary from the stored cells of the selection and write ``summary.json``,
    ``regret.png``, ``trajectories.png`` and ``report.md`` (each atomically). Returns the summary.

    ``final=False`` writes the outputs of a run in progress (``summary["complete"]`` false, the
    cells so far) without recording the run in ``cells.meta.json``."""
    from ocrl.benchmarks.studies.swingup.plots import plot_learning, plot_regret, plot_trajectories
    from ocrl.benchmarks.studies.swingup.report import write_report
    from ocrl.benchmarks.studies.swingup.summary import build_summary

    store = study.store
    finished = store.finished(study.hashes)
    keys = {c.key for c in study.cells}
    rows = [r for k, r in finished.items() if k in keys]
    failed = {(r["method"], r["mu"], r["seed"]) for r in store.rows()
              if r["status"] == "failed" and r["config_hash"] == study.hashes.get(r["method"])} - set(finished)
    failed &= keys
    config = {**study.profile.to_dict(), "out_dir": str(study.out_dir), "backend": backend_desc}
    prov = provenance(config)

    def load(method, mu, seed):
        return store.load_trajectory(method, mu, seed)

    summary: dict[str, Any] = {"profile": study.profile.name}
    def load_learning(method, mu, seed):
        return store.load_learning(method, mu, seed, study.hashes.get(method))

    summary.update(build_summary(rows, study.profile.methods, list(study.profile.mu), load, load_learning))
    per_method = {m: sum(r["wall_s"] or 0.0 for r in rows if r["method"] == m) for m in study.profile.methods}
    run_wall = time.perf_counter() - t0
    entry = {
        "time_utc": prov["time_utc"], "profile": study.profile.name, "wall_s": run_wall,
        "computed": rep.done, "failed": rep.failed, "skipped": rep.skipped,
        "training_s": sum(t["wall_s"] for t in rep.training), "backend": backend_desc,
    }
    runs = store.record_run(entry) if final else [*store.meta().get("runs", []), entry]
    summary.update(
        {
            "complete": len(rows) == len(study.cells),
            "cells": {"planned": len(study.cells), "finished": len(rows), "failed": len(failed),
                      "skipped_this_run": rep.skipped, "computed_this_run": rep.done,
                      "failed_this_run": rep.failed, "interrupted": rep.interrupted or rep.stopped_early},
            "failures": rep.failures,
            "wall_s": {
                "run": run_wall,
                "all_runs": sum(r["wall_s"] for r in runs),
                "invocations": len(runs),
                "cells_total": sum(per_method.values()),
                "per_method": per_method,
                "training_this_run": sum(t["wall_s"] for t in rep.training),
                "training_all_runs": sum(r.get("training_s", 0.0) for r in runs),
                "note": "run: this invocation; all_runs: every invocation on this folder (resumed runs add up, "
                "runs of other selections in the same folder too); cells_total: summed compute time of the "
                "selected cells; per_method: the same by method",
            },
            "seeds_note": "OC and the NMPC methods are deterministic without noise: one cell (seed 0) per mu",
            "config": config,
            "config_hashes": study.hashes,
            "provenance": prov,
        }
    )
    summary["in_progress"] = not final
    summary = jsonable(summary, nonfinite="null")
    write_atomic(study.out_dir / "summary.json", (json.dumps(summary, indent=2, allow_nan=False) + "\n").encode())
    plot_regret(summary, study.out_dir / "regret.png", prov)
    plot_trajectories(summary, rows, load, study.out_dir / "trajectories.png", prov)
    plot_learning(summary, study.out_dir / "learning.png", prov)
    write_report(summary, study.out_dir / "report.md")
    return summary


def run_study(
    study: Study,
    backend,
    *,
    max_cells: int | None = None,
    progress: bool = True,
    partial_outputs: bool = True,
    log=None,
) -> tuple[RunReport, dict[str, Any] | None]:
    """Run the missing cells of ``study`` on ``backend`` and write the outputs.

    With ``partial_outputs`` the outputs are rewritten whenever a group of cells has finished (a
    method's cells, a seed's RL cells), so the curves can be looked at while the rest runs.

    Returns the run report and the summary (``None`` after a Ctrl-C: the finished cells are kept,
    the summary is written on the next, completing run).
    """
    import sys

    log = log or (lambda msg: print(msg, file=sys.stderr))
    t0 = time.perf_counter()
    desc = backend.describe()
    study.store.open()
    study.store.record_configs(study.configs, study.hashes, provenance({**study.profile.to_dict(), "backend": desc}))
    def partial(group: str, rep: RunReport) -> None:
        write_outputs(study, rep, desc, t0, final=False)
        log(f"regret: {group} done; results so far in {study.out_dir}/regret.png, report.md, summary.json")

    rep = run_cells(study.cells, study.store, study.ctx, backend, max_cells=max_cells, progress=progress,
                    on_group=partial if partial_outputs else None, log=log)
    if rep.interrupted:
        study.store.record_run({"profile": study.profile.name, "wall_s": time.perf_counter() - t0, "computed": rep.done,
                                "failed": rep.failed, "skipped": rep.skipped, "interrupted": True,
                                "training_s": sum(t["wall_s"] for t in rep.training), "backend": desc})
        return rep, None
    return rep, write_outputs(study, rep, desc, t0)
