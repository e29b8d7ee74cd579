"""The study engine: resumable studies of cells on a local process pool or a Dask cluster.

A study is a grid of *cells* (e.g. method x mismatch x seed), each computed by one module-level
function in a worker process and saved the moment it finishes, so that a killed study resumes
where it stopped and a finished cell is never recomputed:

* :mod:`~ocrl.benchmarks.engine.backends`: :class:`LocalBackend` (spawned process pool, one
  BLAS thread per worker, workers end with the study process) and :class:`DaskBackend` (an
  existing ``distributed`` cluster), behind one interface;
* :mod:`~ocrl.benchmarks.engine.cells`: :func:`run_json_cells`, one JSON file per named cell;
* :mod:`~ocrl.benchmarks.engine.store`: :class:`CellStore`, an append-only CSV of cell rows with
  their trajectories and configuration hashes (refuses to mix configurations);
* :mod:`~ocrl.benchmarks.engine.stats`: means with Student-t confidence intervals;
* provenance and JSON I/O (:func:`provenance`, :func:`write_json`, :func:`write_atomic`,
  :func:`jsonable`), shared with the library as :mod:`ocrl.io`.
"""

from ocrl.benchmarks.engine.backends import DaskBackend, LocalBackend, open_backend
from ocrl.benchmarks.engine.cells import load_cell, run_json_cells
from ocrl.benchmarks.engine.stats import mean_ci, mean_ci95
from ocrl.benchmarks.engine.store import CellSchema, CellStore, ConfigMismatch, config_hash
from ocrl.io import emit_json, jsonable, package_versions, provenance, write_atomic, write_json

__all__ = [
    "LocalBackend",
    "DaskBackend",
    "open_backend",
    "run_json_cells",
    "load_cell",
    "CellSchema",
    "CellStore",
    "ConfigMismatch",
    "config_hash",
    "mean_ci",
    "mean_ci95",
    "provenance",
    "package_versions",
    "jsonable",
    "write_atomic",
    "write_json",
    "emit_json",
]
