"""Resumable studies of named cells, each saved as one JSON file the moment it finishes.

A study is a set of named tasks and one module-level function that computes a task's result.
:func:`run_json_cells` skips the cells whose file already holds a result of the same
configuration, runs the others on a :mod:`~ocrl.benchmarks.engine.backends` backend and writes
each result atomically as it arrives: a killed study loses only the cells in flight, and the same
call resumes it.

>>> import tempfile
>>> from ocrl.benchmarks.engine.cells import square_cell
>>> out = tempfile.mkdtemp()
>>> done, failed = run_json_cells({"a": 2, "b": 3}, square_cell, out, {"power": 2}, log=lambda s: None)
>>> sorted((k, v["value"]) for k, v in done.items()), failed
([('a', 4), ('b', 9)], [])
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ocrl.benchmarks.engine.backends import open_backend
from ocrl.io import write_atomic

__all__ = ["run_json_cells", "load_cell", "square_cell"]


def square_cell(x: float) -> dict[str, Any]:
    """A cell function for examples and tests: ``{"status": "ok", "value": x ** 2}``."""
    return {"status": "ok", "value": x**2}


def load_cell(path: str | Path, config: dict[str, Any] | None = None) -> dict[str, Any]:
    """A saved cell; with ``config``, ``ValueError`` if it was computed with another configuration."""
    path = Path(path)
    row = json.loads(path.read_text())
    if config is not None and row.get("config") != config:
        raise ValueError(f"{path} was computed with another configuration ({row.get('config')}); use another --out")
    return row


def run_json_cells(
    tasks: dict[str, Any],
    fn: Callable[[Any], dict[str, Any]],
    cells_dir,
    config: dict[str, Any],
    workers: int = 1,
    dask: str | None = None,
    log: Callable[[str], None] = print,
    describe: Callable[[str, dict[str, Any]], str] | None = None,
    on_saved: Callable[[str], None] | None = None,
) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """Run ``fn(task)`` for every named task not finished yet, on the local pool or Dask.

    Each finished cell is written at once to ``cells_dir/<name>.json`` (atomically, with
    ``config``); a cell file of the same ``config`` is loaded instead of recomputed, one of another
    configuration raises ``ValueError``. ``fn`` returns a dict with ``status`` ``"ok"`` or
    ``"failed"`` (with ``error``) and never raises. ``on_saved(name)`` is called for every cell
    found done or just written (e.g. to remove the cell's mid-run checkpoint). Returns
    ``(results by name, failures)``.

    Parameters
    ----------
    tasks : dict
        Cell name -> the task object handed to ``fn`` (picklable).
    fn : callable
        Module-level ``fn(task) -> dict`` run by the workers.
    cells_dir : path
        Folder of the cell files (created).
    config : dict
        The study's result-affecting configuration, stored in every cell file.
    workers : int
        Local worker processes (ignored with ``dask``).
    dask : str, optional
        Address of a Dask scheduler to run on instead.
    log : callable
        Receives one line per event (cells found, each finished or failed cell).
    describe : callable, optional
        ``describe(name, result) -> str`` added to a finished cell's log line.
    on_saved : callable, optional
        Called with the name of every cell found done or just written.
    """
    cells_dir = Path(cells_dir)
    cells_dir.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[str, Any]] = {}
    todo = []
    for name in tasks:
        f = cells_dir / f"{name}.json"
        if f.exists():
            done[name] = load_cell(f, config)
            if on_saved is not None:
                on_saved(name)
        else:
            todo.append(name)
    log(f"{len(done)} cells done, {len(todo)} to run")
    failures: list[dict[str, Any]] = []
    if todo:
        backend = open_backend(fn, workers=int(workers), dask=dask)
        log(f"running on {backend.describe()}")
        pending = {backend.submit(tasks[name]): name for name in todo}
        try:
            while pending:
                finished, _ = backend.wait(pending)
                for fut in finished:
                    name = pending.pop(fut)
                    res = backend.result(fut)
                    if res.get("status") != "ok":
                        failures.append({"cell": name, **res})
                        log(f"cell {name} FAILED: {res.get('error')}")
                        continue
                    res["config"] = config
                    write_atomic(cells_dir / f"{name}.json", json.dumps(res).encode())
                    done[name] = res
                    if on_saved is not None:
                        on_saved(name)
                    extra = describe(name, res) if describe else ""
                    log(f"cell {name} done {extra}({len(done)}/{len(done) + len(pending)})")
        finally:
            backend.shutdown(cancel=True, wait=True)
    return done, failures
