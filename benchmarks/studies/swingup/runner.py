"""Cell enumeration and execution: skip finished cells, run the rest on a process pool or Dask.

Stages: the RL policies at ``mu = 0`` (one task per seed) are submitted first; the cells that do
not need them (OC, NMPC) are submitted at the same time, and the ``RL``/``RL-adapt`` cells of a
seed are submitted as soon as that seed's training has finished. Workers only compute and return
results; the main process alone writes the store, one cell at a time as it finishes.

Local runs use :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method); with a
Dask address the same tasks go to an existing ``distributed`` cluster through
``Client.submit`` and ``distributed.wait``. The workers of a Dask cluster must see ``out_dir``
(policies are cached there).

Keep the top-level imports light: this module is imported by every worker before its
thread-count environment is set.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from ocrl.benchmarks.studies.swingup.methods import (
    METHODS,
    RL_METHODS,
    STOCHASTIC,
    CellContext,
    config_hash,
    method_config,
    run_method,
    train_policy,
)
from ocrl.benchmarks.studies.swingup.store import CellStore, cell_key

#: Sampling time of every method's trajectory (``ocrl.ocp.problems.swingup.SWINGUP.dt``; not imported here to keep
#: the main process light).
SAMPLE_TIME = 0.05

__all__ = ["Cell", "plan_cells", "RunReport", "run_cells", "execute"]


@dataclass(frozen=True, order=True)
class Cell:
    """One cell of the study: a method, a friction value and a seed."""

    method: str
    mu: float
    seed: int

    @property
    def key(self) -> tuple[str, float, int]:
        return cell_key(self.method, self.mu, self.seed)


def plan_cells(methods: Iterable[str], mu: Iterable[float], seeds: int) -> list[Cell]:
    """All cells, in canonical order: method (registry order) x mu x seed.

    Deterministic methods get seed 0 only; the stochastic ones (``RL``, ``RL-adapt`` and the
    learned NMPC methods) get seeds ``0 .. seeds-1``.
    """
    methods = [m for m in METHODS if m in set(methods)]
    mus = [round(float(m), 6) for m in mu]
    return [
        Cell(m, v, s) for m in methods for v in mus for s in (range(seeds) if m in STOCHASTIC else (0,))
    ]


# --- worker side ------------------------------------------------------------------------------


def execute(task: tuple[str, Any, CellContext]) -> dict[str, Any]:
    """Run one task in a worker; never raises (errors are returned as ``status="failed"``).

    ``task`` is ``("train", seed, ctx)`` or ``("cell", Cell, ctx)``.
    """
    kind, what, ctx = task
    t0 = time.perf_counter()
    try:
        if kind == "train":
            result: dict[str, Any] = {"run_dir": train_policy(what, ctx)}
        elif kind == "cell":
            result = run_method(what.method, what.mu, what.seed, ctx)
        else:
            raise ValueError(f"unknown task kind {kind!r}")
        result["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failing cell is recorded, not fatal
        result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    result["wall_s"] = time.perf_counter() - t0
    return result


# --- the run ----------------------------------------------------------------------------------


@dataclass
class RunReport:
    """What a run did."""

    planned: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    interrupted: bool = False
    stopped_early: bool = False
    wall_s: float = 0.0
    training: list[dict[str, Any]] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)

    @property
    def remaining(self) -> int:
        return self.planned - self.skipped - self.done


def method_hashes(methods: Iterable[str], ctx: CellContext) -> tuple[dict[str, dict], dict[str, str]]:
    """Per method: its result-affecting configuration and the hash of it."""
    configs = {m: method_config(m, ctx) for m in methods}
    return configs, {m: config_hash(c) for m, c in configs.items()}


def _row(cell: Cell, res: dict[str, Any], chash: str) -> dict[str, Any]:
    row: dict[str, Any] = {"method": cell.method, "mu": cell.mu, "seed": cell.seed, "status": res["status"],
                           "wall_s": round(float(res["wall_s"]), 3), "config_hash": chash}
    if res["status"] == "ok":
        for k in ("cost", "oc_cost", "regret"):
            row[k] = float(res[k])
        row["violated"] = bool(res["violated"])
        row["violation_samples"] = int(res["violation_samples"])
        row["failures"] = int(res["failures"])
        for k, v in res["r2"].items():
            row[f"r2_{k}"] = float(v)
    else:
        row["error"] = res.get("error", "unknown error")
    return row


def run_cells(
    cells: list[Cell],
    store: CellStore,
    ctx: CellContext,
    backend,
    *,
    max_cells: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    on_group: Callable[[str, RunReport], None] | None = None,
    poll_s: float = 2.0,
    log_every_s: float = 30.0,
) -> RunReport:
    """Run the cells that are not finished in ``store``; write each as soon as it is done.

    Parameters
    ----------
    cells : list of Cell
        The planned cells (:func:`plan_cells`).
    store : CellStore
        The output store (already checked against the configuration).
    ctx : CellContext
        Sent with every task.
    backend : LocalBackend or DaskBackend
        Where the tasks run; shut down at the end.
    max_cells : int, optional
        Stop after this many newly finished cells (the rest stays to do; for tests of resuming).
    progress : bool
        Show a tqdm progress bar (cells done, failed, remaining, and each RL training's steps,
        rate, ETA and best regret so far, relayed from the workers through
        :class:`~ocrl.learning.callbacks.ProgressFile`); without it, one log line per event
        (a cell finished, and every ``log_every_s`` seconds each training's progress).
    log : callable, optional
        Receives one-line messages (default: ``stderr``).
    on_group : callable, optional
        ``on_group(name, report)`` when a group of cells has finished (all cells of a method
        that needs no RL policy; all RL cells of a seed), e.g. to rewrite the outputs.
    poll_s : float
        How often the training progress is read while cells run.

    Returns
    -------
    RunReport
    """
    from tqdm import tqdm

    log = log or (lambda msg: print(msg, file=sys.stderr))
    t_start = time.perf_counter()
    configs, hashes = method_hashes({c.method for c in cells}, ctx)
    finished = store.finished(hashes)
    todo = [c for c in cells if c.key not in finished]
    rep = RunReport(planned=len(cells), skipped=len(cells) - len(todo))
    if rep.skipped:
        log(f"regret: {rep.skipped} of {rep.planned} cells already finished in {store.csv_path}, skipping them")

    by_seed: dict[int, list[Cell]] = {}
    independent: list[Cell] = []
    for c in todo:
        (by_seed.setdefault(c.seed, []) if c.method in RL_METHODS else independent).append(c)
    # groups whose completion is worth a rewrite of the outputs
    groups: dict[str, set] = {}
    for c in independent:
        groups.setdefault(c.method, set()).add(c.key)
    for seed, cs in by_seed.items():
        groups[f"RL seed {seed}"] = {c.key for c in cs}
    oc0 = next((r.get("cost") for k, r in finished.items() if k[0] == "OC" and k[1] == 0.0), None)
    training_now: set[int] = set()

    bar = tqdm(total=len(cells), initial=rep.skipped, desc="regret cells", unit="cell", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)

    def training_status() -> dict[int, str]:
        """Per seed in training: ``steps/total, steps/s, ETA, best regret`` from its progress file."""
        from ocrl.benchmarks.studies.swingup.methods import progress_path
        from ocrl.learning.callbacks import read_progress

        out = {}
        for seed in sorted(training_now):
            p = read_progress(progress_path(ctx, seed))
            if p is None or p.get("done"):
                continue
            e = p.get("eta_s")
            eta = "" if e is None else f", ETA {e / 60:.1f} min" if e >= 120 else f", ETA {e:.0f} s"
            best = ""
            if p.get("best") is not None:
                cost = -float(p["best"])
                best = f", best regret {cost - oc0:.2f}" if oc0 is not None else f", best cost {cost:.2f}"
            out[seed] = f"{p['steps']}/{p['total']} steps, {p['steps_per_s']:.0f}/s{eta}{best}"
        return out

    def postfix() -> None:
        training = len(by_seed) - len(rep.training)  # RL policies still being trained (or loaded from cache)
        rl = "; ".join(f"seed {s}: {v}" for s, v in training_status().items()) if progress else ""
        bar.set_postfix(done=rep.skipped + rep.done, failed=rep.failed,
                        remaining=len(cells) - rep.skipped - rep.done - rep.failed,
                        **({"training": training} if training else {}), **({"rl": rl} if rl else {}), refresh=False)

    def group_done(cell: Cell) -> None:
        for name, keys in groups.items():
            if cell.key in keys:
                keys.discard(cell.key)
                if not keys and on_group is not None:
                    try:
                        on_group(name, rep)
                    except Exception as exc:  # noqa: BLE001 - a partial write must not stop the study
                        log(f"regret: could not write the partial results after {name}: {exc}")

    postfix()
    info: dict[Any, tuple[str, Any]] = {}
    pending: set = set()

    def submit(kind: str, what: Any) -> None:
        f = backend.submit((kind, what, ctx))
        info[f] = (kind, what)
        pending.add(f)

    def record(cell: Cell, res: dict[str, Any]) -> None:
        row = _row(cell, res, hashes[cell.method])
        traj = {"x": res["x"], "u": res["u"], "dt": SAMPLE_TIME} if res["status"] == "ok" else None
        if res["status"] == "ok" and res.get("learning") is not None:
            learning = dict(res["learning"])
            if "mu_hat_final" in res:
                learning["mu_hat_final"] = res["mu_hat_final"]
            store.write_learning(row, learning)
        store.append(row, traj)
        nonlocal oc0
        if res["status"] == "ok":
            rep.done += 1
            if cell.method == "OC" and cell.mu == 0.0:
                oc0 = float(res["cost"])
            postfix()
            bar.update(1)
            if not progress:
                log(f"regret: cell {cell.method} mu={cell.mu:g} seed={cell.seed} done, regret {res['regret']:.4g} "
                    f"({res['wall_s']:.1f} s) [{rep.skipped + rep.done + rep.failed}/{len(cells)}]")
        else:
            rep.failed += 1
            rep.failures.append({"method": cell.method, "mu": cell.mu, "seed": cell.seed, "error": row["error"]})
            _log_error(store, f"{cell.method} mu={cell.mu:g} seed={cell.seed}", res)
            log(f"regret: cell {cell.method} mu={cell.mu:g} seed={cell.seed} failed: {row['error']}")
        postfix()
        bar.refresh()
        group_done(cell)

    try:
        if by_seed:
            log(f"regret: training RL at mu = 0 for seed(s) {sorted(by_seed)} ({ctx.rl_steps} steps each, cached "
                "policies reused); their RL/RL-adapt cells start when a seed's policy is ready")
        # the cells that need no RL policy first (the slowest of them, frozen NMPC at large mu,
        # first of all), then the trainings: the NMPC curves are there within minutes, and the
        # trainings take the workers as they come free
        for c in sorted(independent, key=lambda c: (-c.mu, METHODS.index(c.method))):
            submit("cell", c)
        from ocrl.benchmarks.studies.swingup.methods import progress_path

        for seed in sorted(by_seed):
            progress_path(ctx, seed).unlink(missing_ok=True)  # not a killed run's last word
            submit("train", seed)
            training_now.add(seed)
        last_log = time.perf_counter()
        while pending:
            done, pending = backend.wait(pending, timeout=poll_s)
            pending = set(pending)
            if progress:
                postfix()
                bar.refresh()
            elif training_now and time.perf_counter() - last_log >= log_every_s:
                last_log = time.perf_counter()
                for seed, text in training_status().items():
                    log(f"regret: training seed {seed}: {text}")
            for f in done:
                kind, what = info.pop(f)
                try:
                    res = backend.result(f)
                except Exception as exc:  # noqa: BLE001 - a crashed worker process
                    res = {"status": "failed", "error": f"worker crashed: {type(exc).__name__}: {exc}", "wall_s": 0.0}
                if kind == "train":
                    training_now.discard(what)
                    rep.training.append({"seed": what, "status": res["status"], "wall_s": res["wall_s"],
                                         "error": res.get("error")})
                    postfix()
                    bar.refresh()
                    if res["status"] == "ok":
                        log(f"regret: RL policy of seed {what} ready ({res['wall_s']:.0f} s)")
                        for c in by_seed[what]:
                            submit("cell", c)
                    else:
                        _log_error(store, f"training seed={what}", res)
                        for c in by_seed[what]:
                            record(c, {"status": "failed", "wall_s": 0.0,
                                       "error": f"training of seed {what} failed: {res['error']}"})
                else:
                    record(what, res)
                if max_cells is not None and rep.done + rep.failed >= max_cells:
                    rep.stopped_early = True
                    break
            if rep.stopped_early:
                for f in pending:
                    f.cancel()
                break
    except KeyboardInterrupt:
        rep.interrupted = True
        backend.shutdown(cancel=True, wait=False)
        bar.close()
        rep.wall_s = time.perf_counter() - t_start
        return rep
    bar.close()
    backend.shutdown(cancel=rep.stopped_early)
    if not rep.interrupted:
        store.compact(hashes)
    rep.wall_s = time.perf_counter() - t_start
    return rep


def _log_error(store: CellStore, what: str, res: dict[str, Any]) -> None:
    """Append the traceback of a failed task to ``errors.log`` in the output folder."""
    with open(store.dir / "errors.log", "a") as fh:
        fh.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {what}: {res.get('error')}\n")
        fh.write(res.get("traceback", "") + "\n")
