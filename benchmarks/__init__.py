"""Benchmarks, the study engine, the thesis's studies and the ``ocrl`` command line.

* :mod:`ocrl.benchmarks.engine`: resumable studies of cells on a process pool or Dask;
* :mod:`ocrl.benchmarks.studies`: the thesis's studies, one folder each with its README;
* ``python -m ocrl.benchmarks.perf_<name>``: speed benchmarks, each printing one JSON object with
  its configuration, the package versions and ratios against a baseline run in the same process;
* :mod:`ocrl.benchmarks.cli`: the ``ocrl`` console script.

This is the only part of ocrl that quotes the thesis's numbers.
"""

from ocrl.benchmarks.engine import (
    CellSchema,
    CellStore,
    DaskBackend,
    LocalBackend,
    mean_ci,
    mean_ci95,
    provenance,
    run_json_cells,
)

__all__ = [
    "LocalBackend",
    "DaskBackend",
    "run_json_cells",
    "CellSchema",
    "CellStore",
    "mean_ci",
    "mean_ci95",
    "provenance",
]
