"""The Ch. 2 study: how exploration strategies damage a walking robot while it learns (Table 2.2).

One cell is a (strategy, seed) pair: SARSA(lambda) with tile coding (:mod:`ocrl.learning.sarsa`)
learns to walk on ``ocrl/LeoWalk-v0`` in the symmetric 10-D state / 3-D action interface with
7 voltages per joint, choosing its actions with the strategy (:mod:`ocrl.learning.exploration`).
While it learns, :class:`ocrl.learning.damage.GearboxFatigue` accumulates the gearbox fatigue of the
hip and knee motors and the falls are counted; every ``test_every`` learning episodes a greedy
test episode (no learning, no exploration) measures the return and, over the last tests, the
fatigue rate of the final policy ("final MTBF").

The Table 2.2 columns per cell: learning fatigue (max over the hip and knee motors, the first
gear to fail), MTBF at start (learning minutes until that fatigue reaches 1), final MTBF
(minutes to 1 at the greedy policy's fatigue rate), cumulative falls, return (mean undiscounted
return of the last ``final_tests`` test episodes).

Cells run on the study engine (:mod:`ocrl.benchmarks.engine`: a local process pool or a Dask
cluster); each finished cell is written at once to ``out/cells/<strategy>_seed<k>.json``
and a re-run skips it (same configuration), so a killed study resumes. The study writes
``out/explore.csv`` (one row per cell), ``out/explore.json`` (configuration, package versions,
per-strategy means with 95 % confidence intervals beside Table 2.2) and ``out/explore.png``.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ExploreConfig",
    "run_cell",
    "exploration_study",
    "summarize",
    "calibrate_sn",
    "WALK_SN",
    "THESIS_TABLE_2_2",
    "TABLE_COLUMNS",
]

TABLE_COLUMNS = ("fatigue", "mtbf_start_min", "final_mtbf_min", "falls", "return")
_T22 = {  # (mean, 95 % CI) of: fatigue, MTBF at start (min), final MTBF (min), falls, return
    "greedy": ((68.68, 34.00), (4.38, 0.72), (12.67, 8.89), (1984, 241), (1908, 193)),
    "egreedy": ((79.13, 21.18), (4.41, 0.71), (11.68, 4.66), (3529, 351), (2109, 122)),
    "pada": ((1.86, 1.11), (338.73, 250.86), (699.20, 356.65), (5099, 399), (1824, 180)),
    "pada2": ((4.92, 1.00), (73.33, 36.32), (166.09, 57.21), (2962, 206), (1930, 150)),
    "ou": ((58.27, 2.27), (5.19, 0.48), (54.36, 27.30), (15919, 144), (3501, 110)),
    "epada": ((55.47, 22.08), (4.40, 0.60), (18.45, 10.85), (2478, 294), (2193, 129)),
    "eou": ((63.24, 30.75), (4.40, 0.68), (15.77, 12.29), (2098, 246), (2012, 154)),
    "oupada": ((2.94, 2.73), (377.67, 295.50), (1292.41, 855.44), (12435, 227), (2811, 174)),
    "acou": ((49.73, 21.66), (4.38, 0.70), (21.07, 10.87), (2348, 288), (1951, 176)),
}
#: Table 2.2 of the thesis (50 runs per strategy): column -> (mean, 95 % CI half-width).
THESIS_TABLE_2_2 = {name: dict(zip(TABLE_COLUMNS, row, strict=True)) for name, row in _T22.items()}
#: Reported beside Table 2.2's columns: the fatigue summed over the rated motors and the number of
#: gear re-engagements (torque-sign changes; independent of the assumed S-N curve).
EXTRA_COLUMNS = ("fatigue_sum", "reengagements")
#: The motors whose gears are rated: the learner drives the hips and (swing) knees.
RATED_MOTORS = ("hip_left", "knee_left", "hip_right", "knee_right")
#: Leg swap of the symmetric action [hip_stance, hip_swing, knee_swing]: the hips trade places,
#: the new swing knee (the old stance knee) was P-held, so its stored action/noise is zeroed.
SWAP_PERM, SWAP_ZERO = (1, 0, 2), (2,)


#: The S-N curve of the study: the thesis gives none, so ``learning.damage.SNCurve``'s Basquin law
#: (exponent 10, tau_ref 1 N m) with ``n_ref`` CALIBRATED so that epsilon-greedy's learning
#: fatigue reaches 1 after 4.41 learning minutes, its "MTBF at start" in Table 2.2:
#: :func:`calibrate_sn` over seeds 0-2 gave n_ref 3.67e6, 3.04e6, 5.48e6 (mean 4.06e6).
#: Every other strategy's fatigue and MTBF are then predictions relative to epsilon-greedy.
WALK_SN = {"n_ref": 4.0e6}


@dataclass(frozen=True)
class ExploreConfig:
    """Configuration of a cell (everything that affects its result)."""

    steps: int = 100_000
    episode_seconds: float = 25.0
    dt: float = 0.033
    reward: str = "ch2"  # the authors' Ch. 2 reward (see learning.envs.leo_walk.WalkReward.ch2), or "spec"
    test_every: int = 10
    final_tests: int = 5
    sn: dict[str, float] = field(default_factory=lambda: dict(WALK_SN))  # SNCurve overrides
    strategy_params: dict[str, dict[str, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps!r}")
        if int(self.test_every) < 1 or int(self.final_tests) < 1:
            raise ValueError("test_every and final_tests must be >= 1")


def _greedy(q: np.ndarray) -> int:
    return int(np.argmax(q))


def run_cell(strategy: str, seed: int, cfg: ExploreConfig, progress=None) -> dict[str, Any]:
    """Learn with one strategy and seed; returns the cell's measures (JSON-able)."""
    from ocrl.learning.damage import GearboxFatigue, SNCurve
    from ocrl.learning.envs.leo_walk import LeoWalkEnv
    from ocrl.learning.exploration import ActionGrid, make_strategy
    from ocrl.learning.sarsa import WALK_TILE_WIDTHS, SarsaLambda
    from ocrl.models.leo_walk import LEO_WALK_JOINTS

    t0 = time.perf_counter()
    env = LeoWalkEnv(state="symmetric", episode_seconds=cfg.episode_seconds, dt=cfg.dt, reward=cfg.reward)
    grid = ActionGrid(np.linspace(-env.u_max, env.u_max, 7), n_joints=3)
    agent = SarsaLambda(
        grid, WALK_TILE_WIDTHS, make_strategy(strategy, grid, **cfg.strategy_params.get(strategy, {})), seed=seed
    )
    sn = SNCurve(**cfg.sn)
    rated = [LEO_WALK_JOINTS.index(m) for m in RATED_MOTORS]
    learn_fatigue = GearboxFatigue(len(rated), sn, names=RATED_MOTORS)
    rng = np.random.default_rng(seed)
    steps = falls = episodes = 0
    tests: list[dict[str, Any]] = []
    test_fatigue: list[GearboxFatigue] = []

    def episode(learn: bool) -> dict[str, Any]:
        nonlocal steps, falls
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        fat = None if learn else GearboxFatigue(len(rated), sn, names=RATED_MOTORS)
        a = agent.begin_episode(obs) if learn else _greedy(agent.q_values(obs))
        ret, fell, n = 0.0, False, 0
        while True:
            obs, r, term, trunc, info = env.step(grid.actions[a] / env.u_max)
            ret += r
            n += 1
            (learn_fatigue if learn else fat).update(info["torque"][rated], env.dt)
            if learn:
                steps += 1
                if info["swapped"]:
                    agent.swap(SWAP_PERM, SWAP_ZERO)
                nxt = agent.step(r, obs, terminal=term)
                if term or trunc or steps >= cfg.steps:
                    break
                a = nxt
            else:
                if term or trunc:
                    break
                a = _greedy(agent.q_values(obs))
        fell = bool(info["fell"])
        if learn and fell:
            falls += 1
        out = {"return": ret, "steps": n, "fell": fell, "distance": info["distance"]}
        if fat is not None:
            test_fatigue.append(fat)
        return out

    while steps < cfg.steps:
        episode(learn=True)
        episodes += 1
        if episodes % cfg.test_every == 0 or steps >= cfg.steps:
            t = episode(learn=False)
            tests.append({"learn_steps": steps, "learn_minutes": learn_fatigue.time / 60, **t})
            if progress is not None:
                progress(strategy, seed, steps, cfg.steps, t["return"])
    last = tests[-cfg.final_tests :]
    last_fat = test_fatigue[-cfg.final_tests :]
    rate = np.sum([f.fatigue for f in last_fat], axis=0) / max(sum(f.time for f in last_fat), 1e-12)  # per second
    summ = learn_fatigue.summary()
    wall = time.perf_counter() - t0
    return {
        "strategy": strategy,
        "seed": int(seed),
        "steps": steps,
        "episodes": episodes,
        "learn_minutes": learn_fatigue.time / 60,
        "fatigue": float(np.max(learn_fatigue.fatigue)),
        "fatigue_sum": float(np.sum(learn_fatigue.fatigue)),
        "fatigue_per_motor": summ["fatigue"],
        "reengagements": int(np.sum(learn_fatigue.reengagements)),
        "mtbf_start_min": None if learn_fatigue.mtbf_start is None else learn_fatigue.mtbf_start / 60,
        "final_mtbf_min": None if rate.max() <= 0 else float(1.0 / rate.max() / 60),
        "falls": falls,
        "return": float(np.mean([t["return"] for t in last])),
        "distance": float(np.mean([t["distance"] for t in last])),
        "tests": tests,
        "wall_s": wall,
        "steps_per_s": steps / wall,
    }


def calibrate_sn(
    seeds: Sequence[int] = (0, 1, 2), minutes: float = 4.41, cfg: ExploreConfig | None = None
) -> dict[str, Any]:
    """``n_ref`` that makes epsilon-greedy's learning fatigue reach 1 after ``minutes`` of learning.

    ``F`` is proportional to ``1 / n_ref``, so one run per seed with the default curve gives the
    factor: ``n_ref = n_ref_default * F(minutes)``. Returns the per-seed values and their mean.
    """
    from dataclasses import replace

    from ocrl.learning.damage import SNCurve

    cfg = replace(cfg or ExploreConfig(), sn={}, test_every=10**9)
    cfg = replace(cfg, steps=int(round(minutes * 60 / cfg.dt)))
    base = SNCurve().n_ref
    values = [base * run_cell("egreedy", int(k), cfg)["fatigue"] for k in seeds]
    return {"n_ref": float(np.mean(values)), "per_seed": values, "minutes": minutes, "exponent": SNCurve().exponent}


def _cell_name(strategy: str, seed: int) -> str:
    return f"{strategy}_seed{seed}"


def _task(task: tuple[str, int, dict[str, Any]]) -> dict[str, Any]:
    """Worker entry (picklable): never raises, errors come back as ``status="failed"``."""
    strategy, seed, cfg = task
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        res = run_cell(strategy, seed, ExploreConfig(**cfg))
        res["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failing cell is recorded, not fatal
        res = {
            "strategy": strategy,
            "seed": seed,
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
        }
    return res


def _ci95(values) -> tuple[float | None, float | None]:
    """(mean, 95 % CI half-width) of the non-None values (:func:`ocrl.benchmarks.studies.swingup.summary.mean_ci`)."""
    from ocrl.benchmarks.engine.stats import mean_ci95

    c = mean_ci95(values)
    return c["mean"], c["ci95"]


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per strategy: mean and 95 % CI half-width of each Table 2.2 column (``None`` CI for one seed;
    MTBF at start is averaged over the seeds that reached fatigue 1), beside the thesis's."""
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r["strategy"] for r in rows):
        rs = [r for r in rows if r["strategy"] == name]
        entry = {"seeds": len(rs)}
        for col in (*TABLE_COLUMNS, *EXTRA_COLUMNS):
            entry[col] = _ci95([r.get(col) for r in rs])
        entry["reached_fatigue_1"] = sum(r.get("mtbf_start_min") is not None for r in rs)
        entry["thesis"] = THESIS_TABLE_2_2.get(name)
        out[name] = entry
    return out


def _orderings(summary: dict[str, Any]) -> dict[str, Any]:
    """The thesis's qualitative findings, checked on our means."""

    def m(name, col):
        e = summary.get(name)
        return None if e is None or e.get(col) is None or e[col][0] is None else e[col][0]

    checks = {}
    for col in ("fatigue", "fatigue_sum", "reengagements"):
        low = [m(s, col) for s in ("pada", "oupada", "pada2")]
        rest = [m(s, col) for s in ("greedy", "egreedy", "ou", "epada", "eou", "acou")]
        if all(v is not None for v in low) and any(v is not None for v in rest):
            checks[f"pada_family_lowest_{col}"] = max(low) < min(v for v in rest if v is not None)
        others = [m(s, col) for s in summary if s != "pada" and m(s, col) is not None]
        if m("pada", col) is not None and others:
            checks[f"pada_lowest_{col}"] = m("pada", col) < min(others)
    if m("pada", "falls") is not None and m("greedy", "falls") is not None:
        checks["pada_more_falls_than_greedy"] = m("pada", "falls") > m("greedy", "falls")
    rets = {s: m(s, "return") for s in summary}
    if m("ou", "return") is not None and len([v for v in rets.values() if v is not None]) > 1:
        checks["ou_highest_return"] = m("ou", "return") >= max(v for v in rets.values() if v is not None)
    if m("eou", "falls") is not None and m("egreedy", "falls") is not None:
        checks["eou_fewer_falls_than_egreedy"] = m("eou", "falls") < m("egreedy", "falls")
    return checks


def exploration_study(
    out: str | Path,
    strategies: Sequence[str] | None = None,
    seeds: int = 3,
    cfg: ExploreConfig | None = None,
    workers: int = 1,
    dask: str | None = None,
    log=print,
) -> dict[str, Any]:
    """Run (or resume) the study; returns the summary written to ``out/explore.json``."""
    from ocrl.io import provenance
    from ocrl.learning.exploration import STRATEGIES

    strategies = tuple(strategies or STRATEGIES)
    unknown = [s for s in strategies if s not in STRATEGIES]
    if unknown:
        raise ValueError(f"unknown strategies {unknown}; known: {list(STRATEGIES)}")
    if int(seeds) < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds!r}")
    cfg = cfg or ExploreConfig()
    cdict = asdict(cfg)
    out = Path(out)
    # seed-major order: a study stopped early still covers every strategy with its first seeds
    tasks = {_cell_name(s, k): (s, k, cdict) for k in range(int(seeds)) for s in strategies}
    from ocrl.benchmarks.engine.cells import run_json_cells

    def describe(name, res):
        return f"fatigue {res['fatigue']:.3g}, falls {res['falls']}, return {res['return']:.0f}, {res['wall_s']:.0f} s "

    log(f"explore: {len(tasks)} cells of {cfg.steps} steps")
    results, failures = run_json_cells(
        tasks,
        _task,
        out / "cells",
        cdict,
        workers=workers,
        dask=dask,
        log=lambda m: log(f"explore: {m}"),
        describe=describe,
    )
    done = {(r["strategy"], r["seed"]): r for r in results.values()}
    rows = [done[(s, k)] for s in strategies for k in range(int(seeds)) if (s, k) in done]
    summary = summarize(rows)
    result = {
        "benchmark": "explore",
        "config": {**cdict, "strategies": list(strategies), "seeds": int(seeds)},
        "table": summary,
        "orderings": _orderings(summary),
        "failures": [{k: f.get(k) for k in ("cell", "error")} for f in failures],
        "provenance": provenance(),
    }
    _write_csv(out / "explore.csv", rows)
    (out / "explore.json").write_text(json.dumps(result, indent=1))
    if rows:
        try:
            plot_study(rows, out / "explore.png")
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
            log(f"explore: plot failed: {exc}")
    return result


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    import csv

    cols = [
        "strategy",
        "seed",
        "steps",
        "episodes",
        "learn_minutes",
        *TABLE_COLUMNS,
        "fatigue_sum",
        "reengagements",
        "distance",
        "wall_s",
        "steps_per_s",
    ]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r.get(c) for c in cols])


def plot_study(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Learning curves (greedy test return vs learning minutes) and fatigue vs falls per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(dict.fromkeys(r["strategy"] for r in rows))
    colors = plt.cm.tab10(np.linspace(0, 1, max(len(names), 1)))
    for c, name in zip(colors, names, strict=True):
        rs = [r for r in rows if r["strategy"] == name]
        for j, r in enumerate(rs):
            t = np.array([[x["learn_minutes"], x["return"]] for x in r["tests"]])
            if t.size:
                ax1.plot(t[:, 0], t[:, 1], color=c, alpha=0.8, lw=1, label=name if j == 0 else None)
        ax2.scatter([r["falls"] for r in rs], [max(r["fatigue"], 1e-3) for r in rs], color=c, label=name)
    ax1.set_xlabel("learning time (simulated min)")
    ax1.set_ylabel("greedy test return")
    ax1.legend(fontsize=7)
    ax2.set_xscale("symlog")
    ax2.set_yscale("log")
    ax2.set_xlabel("cumulative falls while learning")
    ax2.set_ylabel("gearbox fatigue (max over hip/knee motors)")
    ax2.set_title("damage while learning (cf. Table 2.2)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
