"""The append-only cell store: ``cells.csv`` (one row per finished cell), trajectories, metadata.

Every finished cell is appended as one CSV row, flushed and ``fsync``-ed at once, so a kill loses
only the cells in flight. A row cut by a kill in the middle of a write (no final newline) is
dropped when the store is opened again. A cell is *finished* when a row with ``status == "ok"``
and the cell's current configuration hash exists; failed cells (``status == "failed"``) are
retried on the next run. Rows of a cell that were superseded (a failure later retried) are
removed by :meth:`CellStore.compact`, which rewrites the file atomically in canonical order at the
end of a run.

Each row carries ``config_hash``, the hash of the method's result-affecting configuration
(:func:`~ocrl.benchmarks.regret.methods.method_config`); ``cells.meta.json`` maps every hash to its
configuration and records provenance. Opening a store whose rows for a selected method have a
different hash is refused (:class:`ConfigMismatch`) instead of silently mixing budgets.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ocrl.benchmarks.regret.methods import METHODS, mu_tag

__all__ = ["COLUMNS", "CellStore", "ConfigMismatch", "cell_key", "write_atomic"]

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
_FLOATS = ("mu", "cost", "oc_cost", "regret", "r2_s", "r2_phi", "r2_sd", "r2_phid", "r2_F", "wall_s")
_INTS = ("seed", "violation_samples", "failures")


class ConfigMismatch(ValueError):
    """The output folder holds cells of another configuration."""


def cell_key(method: str, mu: float, seed: int) -> tuple[str, float, int]:
    """``(method, mu rounded to 6 decimals, seed)``."""
    return (method, round(float(mu), 6), int(seed))


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file, ``fsync`` and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value)  # shortest exact representation
    return str(value)


def _parse(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(row)
    for k in _FLOATS:
        v = row.get(k, "")
        out[k] = float(v) if v not in ("", None) else None
    for k in _INTS:
        v = row.get(k, "")
        out[k] = int(v) if v not in ("", None) else None
    v = row.get("violated", "")
    out["violated"] = None if v == "" else v == "true"
    out["mu"] = round(out["mu"], 6)
    return out


class CellStore:
    """The cell store in a folder: ``cells.csv``, ``cells.meta.json``, ``trajectories/``.

    Parameters
    ----------
    out_dir : path
        The study's output folder (created if needed).
    """

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.dir = Path(out_dir)
        self.csv_path = self.dir / "cells.csv"
        self.meta_path = self.dir / "cells.meta.json"
        self.traj_dir = self.dir / "trajectories"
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
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            self._append_line(dict(zip(COLUMNS, COLUMNS, strict=True)))
            return self
        with open(self.csv_path, newline="") as fh:
            header = next(csv.reader(fh), None)
        if header is None or tuple(header) != COLUMNS:
            raise ValueError(
                f"{self.csv_path} is not a cell store of this version (columns {header}); use another --out"
            )
        return self

    def _append_line(self, row: dict[str, Any]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_fmt(row.get(c)) for c in COLUMNS])
        with open(self.csv_path, "a", newline="") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())

    # -- reading -------------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """All rows in file order, parsed (floats, ints, ``violated`` as bool); none without a file."""
        if not self.csv_path.exists():
            return []
        with open(self.csv_path, newline="") as fh:
            return [_parse(r) for r in csv.DictReader(fh)]

    def finished(self, hashes: dict[str, str]) -> dict[tuple[str, float, int], dict[str, Any]]:
        """Finished cells (``status == "ok"``) whose ``config_hash`` is ``hashes[method]``, by key."""
        out = {}
        for r in self.rows():
            if r["status"] == "ok" and hashes.get(r["method"]) == r["config_hash"]:
                out[cell_key(r["method"], r["mu"], r["seed"])] = r
        return out

    def meta(self) -> dict[str, Any]:
        """Contents of ``cells.meta.json`` (``{"configs": {hash: config}}`` when absent)."""
        if not self.meta_path.exists():
            return {"configs": {}}
        return json.loads(self.meta_path.read_text())

    # -- configuration check -------------------------------------------------------------------
    def check_config(self, configs: dict[str, dict[str, Any]], hashes: dict[str, str]) -> None:
        """Refuse when stored rows of a selected method have another configuration hash.

        Parameters
        ----------
        configs, hashes : dict
            Per selected method: its result-affecting configuration and that configuration's hash.

        Raises
        ------
        ConfigMismatch
            Naming the method and the differing fields.
        """
        stored = self.meta().get("configs", {})
        problems = []
        seen = set()
        for r in self.rows():
            m, h = r["method"], r["config_hash"]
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
    def trajectory_path(self, method: str, mu: float, seed: int) -> Path:
        """``trajectories/<method>_mu<mu>_seed<seed>.npz``."""
        return self.traj_dir / f"{method}_mu{mu_tag(mu)}_seed{seed}.npz"

    def append(self, row: dict[str, Any], trajectory: dict[str, Any] | None = None) -> None:
        """Write a cell: its trajectory file first (atomically), then its CSV row (flushed, fsync-ed).

        Parameters
        ----------
        row : dict
            Values of :data:`COLUMNS` (missing ones are left empty).
        trajectory : dict, optional
            ``x``, ``u`` (and ``dt``, ``config_hash``) saved as ``.npz``.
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
                meta=json.dumps({k: row.get(k) for k in ("method", "mu", "seed", "config_hash")}),
            )
            write_atomic(self.trajectory_path(row["method"], row["mu"], row["seed"]), buf.getvalue())
        clean = dict(row)
        if clean.get("error"):
            clean["error"] = " | ".join(str(clean["error"]).splitlines())[:2000]
        self._append_line(clean)

    def load_trajectory(self, method: str, mu: float, seed: int) -> dict[str, Any] | None:
        """``{"x", "u", "dt"}`` of a stored cell, or ``None`` when absent."""
        import numpy as np

        p = self.trajectory_path(method, mu, seed)
        if not p.exists():
            return None
        with np.load(p) as z:
            return {"x": z["x"], "u": z["u"], "dt": float(z["dt"])}

    def compact(self, hashes: dict[str, str] | None = None, methods: Iterable[str] = METHODS) -> None:
        """Rewrite ``cells.csv`` atomically: the last row per ``(key, config_hash)``, a failed row
        dropped when the same cell later finished, sorted by method order, mu, seed."""
        order = {m: i for i, m in enumerate(methods)}
        last: dict[tuple, dict[str, Any]] = {}
        for r in self.rows():
            k = (*cell_key(r["method"], r["mu"], r["seed"]), r["config_hash"])
            prev = last.get(k)
            if prev is not None and prev["status"] == "ok" and r["status"] != "ok":
                continue  # keep the finished one
            last[k] = r
        rows = sorted(last.values(), key=lambda r: (order.get(r["method"], len(order)), r["method"], r["mu"],
                                                    r["seed"], r["config_hash"]))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in COLUMNS])
        write_atomic(self.csv_path, buf.getvalue().encode())
