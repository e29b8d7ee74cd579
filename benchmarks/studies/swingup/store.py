"""The regret study's cell store: one ``cells.csv`` row per (method, mu, seed), its trajectory
and the configurations (the engine's :class:`~ocrl.benchmarks.engine.store.CellStore` with the
study's columns).

Each row carries ``config_hash``, the hash of the method's result-affecting configuration
(:func:`~ocrl.benchmarks.studies.swingup.methods.method_config`); opening a store whose rows for a
selected method have a different hash is refused (:class:`ConfigMismatch`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ocrl.benchmarks.engine.store import CellSchema, ConfigMismatch
from ocrl.benchmarks.engine.store import CellStore as _EngineStore
from ocrl.benchmarks.studies.swingup.methods import METHODS, mu_tag
from ocrl.io import jsonable, write_atomic

__all__ = ["COLUMNS", "SCHEMA", "CellStore", "ConfigMismatch", "cell_key"]

COLUMNS: tuple[str, ...] = (
    "method",
    "mu",
    "seed",
    "status",
    "cost",
    "oc_cost",
    "regret",
    "violated",
    "violation_samples",
    "failures",
    "r2_s",
    "r2_phi",
    "r2_sd",
    "r2_phid",
    "r2_F",
    "wall_s",
    "config_hash",
    "error",
)

#: The rows of the regret study.
SCHEMA = CellSchema(
    columns=COLUMNS,
    key=("method", "mu", "seed"),
    group="method",
    floats=("mu", "cost", "oc_cost", "regret", "r2_s", "r2_phi", "r2_sd", "r2_phid", "r2_F", "wall_s"),
    ints=("seed", "violation_samples", "failures"),
    bools=("violated",),
)


def cell_key(method: str, mu: float, seed: int) -> tuple[str, float, int]:
    """``(method, mu rounded to 6 decimals, seed)``."""
    return (method, round(float(mu), 6), int(seed))


def _trajectory_name(row: dict[str, Any]) -> str:
    return f"{row['method']}_mu{mu_tag(row['mu'])}_seed{row['seed']}"


class CellStore(_EngineStore):
    """The regret study's store in a folder: ``cells.csv``, ``cells.meta.json``, ``trajectories/``.

    Parameters
    ----------
    out_dir : path
        The study's output folder.
    """

    def __init__(self, out_dir: str | os.PathLike) -> None:
        super().__init__(out_dir, SCHEMA, _trajectory_name)

    def trajectory_path(self, method_or_row, mu: float | None = None, seed: int | None = None) -> Path:
        """``trajectories/<method>_mu<mu>_seed<seed>.npz``."""
        row = method_or_row if isinstance(method_or_row, dict) else {"method": method_or_row, "mu": mu, "seed": seed}
        return super().trajectory_path(row)

    def load_trajectory(self, method: str, mu: float, seed: int) -> dict[str, Any] | None:
        """``{"x", "u", "dt"}`` of a stored cell, or ``None`` when absent."""
        return super().load_trajectory({"method": method, "mu": mu, "seed": seed})

    def learning_path(self, method: str, mu: float, seed: int) -> Path:
        """``learning/<method>_mu<mu>_seed<seed>.json``: a learned method's learning curve."""
        return self.dir / "learning" / f"{_trajectory_name({'method': method, 'mu': mu, 'seed': seed})}.json"

    def write_learning(self, row: dict[str, Any], learning: dict[str, Any]) -> None:
        """Write a cell's learning curve (atomically) with its key and configuration hash; called
        before the cell's row is appended, so a finished row has its curve."""
        path = self.learning_path(row["method"], row["mu"], row["seed"])
        path.parent.mkdir(exist_ok=True)
        doc = {**{k: row.get(k) for k in ("method", "mu", "seed", "config_hash")}, **learning}
        write_atomic(path, (json.dumps(jsonable(doc, nonfinite="null"), indent=1) + "\n").encode())

    def load_learning(self, method: str, mu: float, seed: int, config_hash: str | None = None) -> dict | None:
        """The learning curve of a stored cell (``None`` when absent or of another configuration)."""
        path = self.learning_path(method, mu, seed)
        if not path.exists():
            return None
        doc = json.loads(path.read_text())
        if config_hash is not None and doc.get("config_hash") != config_hash:
            return None
        return doc

    def compact(self, hashes: dict[str, str] | None = None, methods: Iterable[str] = METHODS) -> None:
        """Rewrite ``cells.csv`` atomically in canonical order (method registry order, mu, seed)."""
        super().compact(order=methods)
