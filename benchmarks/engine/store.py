"""An append-only CSV store of study cells, with each cell's trajectory and the configurations.

One row per finished cell, flushed and ``fsync``-ed at once, so a kill loses only the cells in
flight; a row cut by a kill in the middle of a write (no final newline) is dropped when the store
is opened again. A cell is *finished* when a row with ``status == "ok"`` and its group's current
configuration hash exists; failed rows are retried by the next run. :meth:`CellStore.compact`
rewrites the file atomically at the end of a run: the last row per cell and configuration, a
failure dropped when the cell later finished, in canonical order.

Each row carries ``config_hash``, the hash of its group's (usually: its method's)
result-affecting configuration; ``cells.meta.json`` maps every hash to its configuration and
holds the provenance and a record of every invocation. Opening a store whose rows for a
requested group have another hash is refused (:class:`ConfigMismatch`) instead of silently
mixing budgets.

A study describes its rows with a :class:`CellSchema`:

>>> schema = CellSchema(columns=("method", "mu", "seed", "status", "regret", "config_hash", "error"),
...                     key=("method", "mu", "seed"), floats=("mu", "regret"), ints=("seed",))
>>> import tempfile
>>> store = CellStore(tempfile.mkdtemp(), schema).open()
>>> store.append({"method": "OC", "mu": 0.1, "seed": 0, "status": "ok", "regret": 0.0, "config_hash": "h"})
>>> [r["regret"] for r in store.rows()], list(store.finished({"OC": "h"}))
([0.0], [('OC', 0.1, 0)])
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ocrl.io import write_atomic

__all__ = ["CellSchema", "CellStore", "ConfigMismatch", "config_hash"]


class ConfigMismatch(ValueError):
    """The output folder holds cells of another configuration."""


def config_hash(config: dict[str, Any]) -> str:
    """A short, stable hash of a JSON-serialisable configuration (12 hex digits)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class CellSchema:
    """The columns of a study's cell rows.

    Parameters
    ----------
    columns : tuple of str
        Every column in file order; must include the ``key`` columns, ``group``, ``status``,
        ``config_hash`` and ``error``.
    key : tuple of str
        The columns that name a cell (e.g. method, mu, seed).
    group : str
        The column whose value selects the configuration hash (e.g. the method).
    floats, ints, bools : tuple of str
        Columns parsed as float, int and bool (``"true"``/``"false"``); the rest stay strings.
    round_digits : int
        Float key columns are rounded to this many decimals (so that 0.1 + 0.2 is the cell 0.3).
    """

    columns: tuple[str, ...]
    key: tuple[str, ...] = ("method", "mu", "seed")
    group: str = "method"
    floats: tuple[str, ...] = ()
    ints: tuple[str, ...] = ()
    bools: tuple[str, ...] = ()
    round_digits: int = 6

    def __post_init__(self) -> None:
        need = {*self.key, self.group, "status", "config_hash", "error"}
        missing = sorted(need - set(self.columns))
        if missing:
            raise ValueError(f"a cell schema needs the columns {missing}")

    def cell_key(self, row: dict[str, Any]) -> tuple:
        """The cell's key: the ``key`` columns, float ones rounded, int ones as ``int``."""
        out = []
        for k in self.key:
            v = row[k]
            if k in self.floats:
                v = round(float(v), self.round_digits)
            elif k in self.ints:
                v = int(v)
            out.append(v)
        return tuple(out)

    def format(self, value: Any) -> str:
        """A value as written to the CSV file (floats exactly, NaN as ``nan``)."""
        if value is None:
            return ""
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, float):
            if math.isnan(value):
                return "nan"
            return repr(value)  # shortest exact representation
        return str(value)

    def parse(self, row: dict[str, str]) -> dict[str, Any]:
        """A CSV row with its numbers and flags parsed (empty fields are ``None``)."""
        out: dict[str, Any] = dict(row)
        for k in self.floats:
            v = row.get(k, "")
            out[k] = float(v) if v not in ("", None) else None
        for k in self.ints:
            v = row.get(k, "")
            out[k] = int(v) if v not in ("", None) else None
        for k in self.bools:
            v = row.get(k, "")
            out[k] = None if v in ("", None) else v == "true"
        for k in self.key:
            if k in self.floats and out[k] is not None:
                out[k] = round(out[k], self.round_digits)
        return out


class CellStore:
    """The cell store in a folder: ``cells.csv``, ``cells.meta.json``, ``trajectories/``.

    Parameters
    ----------
    out_dir : path
        The study's output folder (created on :meth:`open`).
    schema : CellSchema
        The rows' columns.
    trajectory_name : callable, optional
        ``row -> file stem`` of a cell's trajectory (default: the key values joined by ``_``).
    """

    def __init__(
        self, out_dir: str | os.PathLike, schema: CellSchema, trajectory_name: Callable[[dict], str] | None = None
    ) -> None:
        self.dir = Path(out_dir)
        self.schema = schema
        self.csv_path = self.dir / "cells.csv"
        self.meta_path = self.dir / "cells.meta.json"
        self.traj_dir = self.dir / "trajectories"
        self._trajectory_name = trajectory_name or (lambda row: "_".join(str(row[k]) for k in schema.key))
        if self.csv_path.exists():
            self.open()

    # -- file handling -------------------------------------------------------------------------
    def open(self) -> CellStore:
        """Create the folder and ``cells.csv`` if needed, or check an existing file's header and
        drop a partial last row (a kill during a write). Reading needs no :meth:`open`."""
        self.dir.mkdir(parents=True, exist_ok=True)
        if self.csv_path.exists() and self.csv_path.stat().st_size > 0:
            data = self.csv_path.read_bytes()
            if not data.endswith(b"\n"):
                cut = data.rfind(b"\n") + 1
                with open(self.csv_path, "r+b") as fh:
                    fh.truncate(cut)
                    fh.flush()
                    os.fsync(fh.fileno())
        columns = self.schema.columns
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            self._append_line(dict(zip(columns, columns, strict=True)))
            return self
        with open(self.csv_path, newline="") as fh:
            header = next(csv.reader(fh), None)
        if header is None or tuple(header) != columns:
            raise ValueError(
                f"{self.csv_path} is not a cell store of this version (columns {header}); use another --out"
            )
        return self

    def _append_line(self, row: dict[str, Any]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([self.schema.format(row.get(c)) for c in self.schema.columns])
        with open(self.csv_path, "a", newline="") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())

    # -- reading -------------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """All rows in file order, parsed; none without a file."""
        if not self.csv_path.exists():
            return []
        with open(self.csv_path, newline="") as fh:
            return [self.schema.parse(r) for r in csv.DictReader(fh)]

    def finished(self, hashes: dict[str, str]) -> dict[tuple, dict[str, Any]]:
        """Finished cells (``status == "ok"``) whose ``config_hash`` is ``hashes[group]``, by key."""
        g = self.schema.group
        out = {}
        for r in self.rows():
            if r["status"] == "ok" and hashes.get(r[g]) == r["config_hash"]:
                out[self.schema.cell_key(r)] = r
        return out

    def meta(self) -> dict[str, Any]:
        """Contents of ``cells.meta.json`` (``{"configs": {}}`` when absent)."""
        if not self.meta_path.exists():
            return {"configs": {}}
        return json.loads(self.meta_path.read_text())

    # -- configuration check -------------------------------------------------------------------
    def check_config(self, configs: dict[str, dict[str, Any]], hashes: dict[str, str]) -> None:
        """Refuse when stored rows of a requested group have another configuration hash.

        Parameters
        ----------
        configs, hashes : dict
            Per requested group: its result-affecting configuration and that configuration's hash.

        Raises
        ------
        ConfigMismatch
            Naming the group and the differing fields.
        """
        stored = self.meta().get("configs", {})
        g = self.schema.group
        problems = []
        seen = set()
        for r in self.rows():
            m, h = r[g], r["config_hash"]
            if m not in hashes or h == hashes[m] or (m, h) in seen:
                continue
            seen.add((m, h))
            old = stored.get(h, {})
            new = configs[m]
            diff = [f"{k}: stored {old.get(k)!r}, requested {new.get(k)!r}" for k in sorted(set(old) | set(new))
                    if old.get(k) != new.get(k)] or [f"config hash {h} (unknown configuration)"]
            problems.append(f"{m} ({'; '.join(diff)})")
        if problems:
            raise ConfigMismatch(
                f"{self.dir} holds cells computed with another configuration: {', '.join(problems)}. "
                "Use another --out folder, or remove the old one to recompute."
            )

    def record_configs(self, configs: dict[str, dict[str, Any]], hashes: dict[str, str], provenance: dict) -> None:
        """Add the configurations (by hash) to ``cells.meta.json`` and refresh its provenance."""
        meta = self.meta()
        meta.setdefault("configs", {})
        for m, h in hashes.items():
            meta["configs"][h] = configs[m]
        meta["provenance"] = provenance
        self.dir.mkdir(parents=True, exist_ok=True)
        write_atomic(self.meta_path, (json.dumps(meta, indent=2) + "\n").encode())

    def record_run(self, entry: dict[str, Any]) -> list[dict[str, Any]]:
        """Append one invocation's record (wall time, cells computed, ...) to ``cells.meta.json``;
        returns all recorded invocations."""
        meta = self.meta()
        meta.setdefault("runs", []).append(entry)
        self.dir.mkdir(parents=True, exist_ok=True)
        write_atomic(self.meta_path, (json.dumps(meta, indent=2) + "\n").encode())
        return meta["runs"]

    # -- writing -------------------------------------------------------------------------------
    def trajectory_path(self, row: dict[str, Any]) -> Path:
        """``trajectories/<trajectory_name(row)>.npz``."""
        return self.traj_dir / f"{self._trajectory_name(row)}.npz"

    def append(self, row: dict[str, Any], trajectory: dict[str, Any] | None = None) -> None:
        """Write a cell: its trajectory file first (atomically), then its CSV row (flushed, fsync-ed).

        Parameters
        ----------
        row : dict
            Values of the schema's columns (missing ones are left empty).
        trajectory : dict, optional
            ``x``, ``u`` (and ``dt``) saved as ``.npz`` with the row's key and hash.
        """
        if trajectory is not None:
            import numpy as np

            self.traj_dir.mkdir(exist_ok=True)
            buf = io.BytesIO()
            np.savez(
                buf,
                x=np.asarray(trajectory["x"], float),
                u=np.asarray(trajectory["u"], float).reshape(len(trajectory["u"]), -1),
                dt=float(trajectory.get("dt", 0.05)),
                meta=json.dumps({k: row.get(k) for k in (*self.schema.key, "config_hash")}),
            )
            write_atomic(self.trajectory_path(row), buf.getvalue())
        clean = dict(row)
        if clean.get("error"):
            clean["error"] = " | ".join(str(clean["error"]).splitlines())[:2000]
        self._append_line(clean)

    def load_trajectory(self, row: dict[str, Any]) -> dict[str, Any] | None:
        """``{"x", "u", "dt"}`` of a stored cell (given by its key columns), or ``None`` when absent."""
        import numpy as np

        p = self.trajectory_path(row)
        if not p.exists():
            return None
        with np.load(p) as z:
            return {"x": z["x"], "u": z["u"], "dt": float(z["dt"])}

    def compact(self, order: Iterable[str] = ()) -> None:
        """Rewrite ``cells.csv`` atomically: the last row per ``(key, config_hash)``, a failed row
        dropped when the same cell later finished, sorted by ``order`` of the group column (then
        by the key)."""
        g = self.schema.group
        rank = {m: i for i, m in enumerate(order)}
        last: dict[tuple, dict[str, Any]] = {}
        for r in self.rows():
            k = (*self.schema.cell_key(r), r["config_hash"])
            prev = last.get(k)
            if prev is not None and prev["status"] == "ok" and r["status"] != "ok":
                continue  # keep the finished one
            last[k] = r
        rows = sorted(last.values(), key=lambda r: (rank.get(r[g], len(rank)), *self.schema.cell_key(r),
                                                    r["config_hash"]))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.schema.columns)
        for r in rows:
            w.writerow([self.schema.format(r.get(c)) for c in self.schema.columns])
        write_atomic(self.csv_path, buf.getvalue().encode())
