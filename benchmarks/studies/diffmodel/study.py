"""The difference-model study (thesis Ch. 5, Tables 5.2 and 5.3): true-system samples to a target
return for the difference model, warm start and cold start, over seeds, as resumable cells.

Algorithm 1 itself is :mod:`ocrl.learning.diffmodel`.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from ocrl.learning.diffmodel import METHODS, DiffModelConfig, run_seed

__all__ = ["THESIS_DDPG", "THESIS_TABLE_5_2", "THESIS_MSE_REDUCTION", "diffmodel_study"]


#: The thesis's DDPG (Ch. 5.5.3) as ``DiffModelConfig`` fields: actor / critic learning rates 1e-4 /
#: 1e-3, target rate 0.001, gamma 0.99, 400-300 networks, OU exploration sigma 0.12, theta 0.15
#: (AR1 rho 0.85) for warm start and the difference model, "slightly higher" for cold start (ours:
#: Ch. 6.4.2's from-scratch sigma 0.15, theta 0.2). Minibatch 64 and the policy-driven warm-up are
#: ours (the chapter does not state them).
THESIS_DDPG: dict[str, Any] = {
    "algo": "ddpg",
    "hyperparams": {
        "learning_rate": 1e-4,
        "critic_learning_rate": 1e-3,
        "tau": 0.001,
        "gamma": 0.99,
        "batch_size": 64,
        "learning_starts": 1000,
        "policy_kwargs": {"net_arch": [400, 300]},
        "ar1_noise": {"sigma": 0.12, "rho": 0.85},
        "warmup": "policy",
    },
    "cold_hyperparams": {"ar1_noise": {"sigma": 0.15, "rho": 0.8}},
    "noise_sigma": 0.12,
    "noise_rho": 0.85,
}

#: Thesis Table 5.2 (pendulum): true-system samples to reach return -1000; Table 5.3: the
#: corrected model's MSE reduction.
THESIS_TABLE_5_2 = {"diffmodel": 3750, "warm": 23383, "cold": 82164}
THESIS_MSE_REDUCTION = 0.998


def _task(task: tuple[dict[str, Any], int]) -> dict[str, Any]:
    """Worker entry (picklable, never raises)."""
    import os
    import traceback

    cfg_dict, seed = task
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        cfg_dict = {**cfg_dict, "hidden": tuple(cfg_dict["hidden"])}
        res = run_seed(DiffModelConfig(**cfg_dict), seed, log=lambda m: print(f"diffmodel: {m}", flush=True))
        res["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failing cell is recorded, not fatal
        res = {
            "seed": seed,
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
        }
    return res


def diffmodel_study(out, cfg: DiffModelConfig | None = None, seeds: int = 3, workers: int = 1, dask=None, log=print):
    """Run (or resume) all methods for seeds ``0..seeds-1``; writes ``out/diffmodel.json``,
    ``out/diffmodel.csv`` (return vs true samples per method and seed) and ``out/diffmodel.png``."""
    import csv
    import json
    from pathlib import Path

    from ocrl.benchmarks.engine.cells import run_json_cells
    from ocrl.benchmarks.engine.stats import mean_ci95
    from ocrl.io import provenance

    cfg = cfg or DiffModelConfig()
    if int(seeds) < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds!r}")
    out = Path(out)
    cdict = json.loads(json.dumps(asdict(cfg)))
    for key, default in (("pretrain_target", None), ("pretrain_attempts", 1), ("noise_rho", 0.5),
                         ("cold_hyperparams", {})):  # fmt: skip
        if cdict[key] == default:  # keeps cells written before these options existed valid
            del cdict[key]
    tasks = {f"seed{k}": (cdict, k) for k in range(int(seeds))}

    def describe(name, res):
        return f"samples to target {res['samples_to_target']} "

    results, failures = run_json_cells(
        tasks,
        _task,
        out / "cells",
        cdict,
        workers=workers,
        dask=dask,
        log=lambda m: log(f"diffmodel: {m}"),
        describe=describe,
    )
    rows = [results[n] for n in tasks if n in results]
    methods = [m for m in METHODS if any(m in r["curves"] for r in rows)]
    summary = {
        m: {
            "samples_to_target": mean_ci95([r["samples_to_target"].get(m) for r in rows]),
            "final_return": mean_ci95([r["curves"][m][-1][1] for r in rows if m in r["curves"]]),
            "thesis_samples": THESIS_TABLE_5_2.get(m) if cfg.system == "inverted_pendulum" else None,
        }
        for m in methods
    }
    mse = [r["mse"]["reduction"] for r in rows if "mse" in r]
    result = {
        "benchmark": "diffmodel",
        "config": {**cdict, "seeds": int(seeds)},
        "target_return": cfg.target,
        "methods": summary,
        "mse_reduction": mean_ci95(mse),
        "mse": [r.get("mse", {}) | {"seed": r["seed"]} for r in rows],
        "thesis_mse_reduction": THESIS_MSE_REDUCTION if cfg.system == "inverted_pendulum" else None,
        "failures": [{k: f.get(k) for k in ("cell", "error")} for f in failures],
        "provenance": provenance(),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "diffmodel.json").write_text(json.dumps(result, indent=1))
    with open(out / "diffmodel.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "seed", "true_samples", "return"])
        for r in rows:
            for m, curve in r["curves"].items():
                for n, ret in curve:
                    w.writerow([m, r["seed"], n, ret])
    if rows:
        try:
            _plot(rows, cfg, out / "diffmodel.png")
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
            log(f"diffmodel: plot failed: {exc}")
    return result


def _plot(rows, cfg: DiffModelConfig, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for color, m in zip(("C0", "C1", "C2"), METHODS, strict=True):
        for j, r in enumerate(rows):
            if m in r["curves"]:
                c = np.array(r["curves"][m], float)
                ax.plot(c[:, 0], c[:, 1], "-o", ms=3, color=color, alpha=0.8, label=m if j == 0 else None)
    ax.axhline(cfg.target, color="k", ls=":", lw=1, label=f"target {cfg.target:g}")
    ax.set_xlabel("true-system samples")
    ax.set_ylabel("return on the true system")
    ax.set_title(f"difference model vs warm / cold start ({cfg.system})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
