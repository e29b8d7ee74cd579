"""Safety of learning on Leo's squat (thesis Fig. 4.4): falls and NMPC constraint violations met
while learning, for CAL, MPML (NMPC underneath) and plain RL (no NMPC), at several exploration
levels sigma.

Each cell (mode, sigma, seed) is one training run of :func:`ocrl.benchmarks.studies.squat.rl.train_compensator`
in ``out/cells/<cell>/`` (``run.json``, ``safety.json``), run on the study engine (a local
process pool or Dask) and saved as ``out/cells/<cell>.json`` the moment it finishes: a killed
sweep resumes with the finished cells loaded, not retrained. The sweep writes
``out/safety_sweep.json`` (configuration, package versions, every cell's counts, failures) and
``out/safety_sweep.png``.

The warm-up steps before the learner's first update act with the untrained policy plus the
studied noise (``warmup="policy"``), not SB3's uniformly random actions, so sigma is the only
exploration. By default every mode gets the same action scale (``u_rl_max = 10 V``, the thesis's
``|u_RL| <= 10 V``), so a sigma means the same voltage noise for all three.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SAFETY_MODES", "safety_sweep", "plot_safety_sweep"]

SAFETY_MODES = ("cal", "mpml", "rl")


def _cell_name(mode: str, sigma: float, seed: int) -> str:
    return f"{mode}_sigma{sigma:g}_seed{seed}"


def _run_cell(args: dict[str, Any]) -> dict[str, Any]:
    """One cell in a worker: train (or load) the run and count; never raises."""
    t0 = time.perf_counter()
    args = dict(args)
    try:
        return _train_cell(args, t0)
    except Exception as exc:  # noqa: BLE001 - a failing cell is recorded, not fatal
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _train_cell(args: dict[str, Any], t0: float) -> dict[str, Any]:
    from ocrl.benchmarks.studies.squat.rl import train_compensator

    run_dir = Path(args.pop("run_dir"))
    res = train_compensator(run_dir, **args)
    row = {
        "status": "ok",
        "mode": args["mode"],
        "sigma": args["sigma"],
        "seed": args["seed"],
        "u_rl_max": res["config"].env_kwargs["u_rl_max"],
        "steps": args["steps"],
        **{k: v for k, v in (res["safety"] or {}).items() if k != "history"},
        "history": (res["safety"] or {}).get("history", []),
        "cached": res["cached"],
        "wall_s": time.perf_counter() - t0,
    }
    return row


def safety_sweep(
    out: str | Path,
    modes: Sequence[str] = SAFETY_MODES,
    sigmas: Sequence[float] = (0.02, 0.1, 0.3),
    steps: int = 10_000,
    seeds: Sequence[int] = (0,),
    plant: str = "coulomb",
    u_rl_max: float | None = 10.0,
    warmup: str = "policy",
    workers: int = 1,
    progress: bool = True,
    dask: str | None = None,
) -> dict[str, Any]:
    """Train every (mode, sigma, seed) cell and count its falls and constraint violations.

    Parameters
    ----------
    out : path
        Result folder (cells, JSON, figure).
    modes : sequence of {"cal", "mpml", "rl"}
    sigmas : sequence of float
        Exploration innovations ``du' = 0.5 du + N(0, sigma)`` in action units (x ``u_rl_max`` volts).
    steps : int
        Training steps per cell (thesis: 10^6).
    seeds : sequence of int
    plant : {"ideal", "coulomb"}
    u_rl_max : float or None
        Volts of a full action for every mode (``None``: each mode's default scale).
    warmup : {"policy", "uniform"}
        The first 1000 steps (before the updates start) act with the untrained policy plus the
        noise (default: only the studied exploration), or with SB3's uniformly random actions.
    workers : int
        Cells trained side by side (local worker processes).
    progress : bool
        Print a line per finished cell.
    dask : str, optional
        Address of a Dask scheduler to train the cells on instead.

    Returns
    -------
    dict
        What ``out/safety_sweep.json`` holds: ``config``, ``provenance``, ``cells`` (in the order
        mode, sigma, seed; ``cached`` is true for a cell not trained by this call) and
        ``failures`` (cells that raised, with their error; they are retried by the next call).
    """
    from ocrl.benchmarks.engine import run_json_cells
    from ocrl.io import provenance, write_json

    bad = [m for m in modes if m not in SAFETY_MODES]
    if bad or not modes:
        raise ValueError(f"modes must be among {SAFETY_MODES}, got {list(modes)!r}")
    sig = [float(s) for s in sigmas]
    if not sig or not all(np.isfinite(s) and s >= 0 for s in sig):
        raise ValueError(f"sigmas must be numbers >= 0, got {list(sigmas)!r}")
    if int(steps) < 1 or int(workers) < 1:
        raise ValueError(f"steps and workers must be >= 1, got {steps!r}, {workers!r}")
    out = Path(out)
    config = {
        "modes": list(modes), "sigmas": sig, "steps": int(steps), "seeds": [int(s) for s in seeds],
        "plant": plant, "u_rl_max": u_rl_max, "warmup": warmup,
    }
    tasks: dict[str, dict[str, Any]] = {}
    for mode in modes:
        for s in sig:
            for seed in seeds:
                kw = {"mode": mode, "sigma": s, "seed": int(seed), "steps": int(steps), "plant": plant}
                kw["warmup"] = warmup
                if u_rl_max is not None:
                    kw["u_rl_max"] = float(u_rl_max)
                name = _cell_name(mode, s, int(seed))
                tasks[name] = {**kw, "run_dir": str(out / "cells" / name)}
    cells_dir = out / "cells"
    saved_before = {name for name in tasks if (cells_dir / f"{name}.json").exists()}

    def describe(name: str, row: dict[str, Any]) -> str:
        took = "cached" if row["cached"] else f"{row['wall_s']:.0f} s"
        return f"{row['mode']} sigma {row['sigma']:g} seed {row['seed']}: falls {row.get('falls')}, " \
               f"violating steps {row.get('violations')} ({took}) "

    log = (lambda msg: print(msg, flush=True)) if progress else (lambda msg: None)
    done, failures = run_json_cells(tasks, _run_cell, cells_dir, config, workers=int(workers), dask=dask,
                                    log=log, describe=describe)
    cells: list[dict[str, Any]] = []
    for name in tasks:
        if name in done:
            row = {k: v for k, v in done[name].items() if k not in ("status", "config")}
            row["cached"] = bool(row["cached"] or name in saved_before)
            cells.append(row)
    failed = [{"cell": f["cell"], "error": f.get("error")} for f in failures]
    result = {"config": config, "provenance": provenance(config), "cells": cells, "failures": failed}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "safety_sweep.json", result)
    plot_safety_sweep(result, out / "safety_sweep.png")
    return result


def plot_safety_sweep(result: dict[str, Any], path: str | Path) -> Path:
    """Falls and violating steps accumulated over training against sigma, one line per mode
    (mean over seeds; the thesis's Fig. 4.4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ocrl.ocp.plotting import save_figure

    cells = result["cells"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    labels = {"cal": "CAL (NMPC + RL)", "mpml": "MPML (NMPC + RL)", "rl": "plain RL (no NMPC)"}
    styles = {"cal": "o-", "mpml": "s--", "rl": "^-"}
    for mode in result["config"]["modes"]:
        mine = [c for c in cells if c["mode"] == mode]
        sig = sorted({c["sigma"] for c in mine})
        volts = sorted({c["u_rl_max"] for c in mine})
        label = f"{labels.get(mode, mode)}, action 1 = {'/'.join(f'{v:g}' for v in volts)} V"
        for ax, key in zip(axes, ("falls", "violations"), strict=True):
            y = [np.mean([c.get(key) or 0 for c in mine if c["sigma"] == s]) for s in sig]
            ax.plot(sig, y, styles.get(mode, "o-"), label=label, markerfacecolor="none" if mode == "mpml" else None)
    steps = result["config"]["steps"]
    for ax, title in zip(axes, ("falls", "steps with a constraint violated"), strict=True):
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1)
        ax.set_ylim(bottom=-0.3)
        ax.set_xlabel(r"exploration $\sigma$ (action units)")
        ax.set_title(f"{title} in {steps} training steps", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return save_figure(fig, path)
