"""Helpers shared by test modules of different folders (``pythonpath = ["tests"]`` in pyproject)."""

from __future__ import annotations

import json

#: Small networks and early updates: a curriculum run of a few hundred steps in seconds.
SMALL_CURRICULUM = {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 16}


class RunKilled(Exception):
    """Raised by :func:`kill_after`'s log function, as a kill of the process would end the run."""


def kill_after(step: int):
    """A log function that kills the run right after the checkpoint at ``step`` was written."""

    def log(msg: str) -> None:
        if msg == f"checkpoint at step {step}":
            raise RunKilled(msg)

    return log


def run_records(res) -> str:
    """A curriculum run's records as JSON text (so NaN distances compare equal)."""
    return json.dumps({k: res[k] for k in ("episodes", "tests", "switches", "falls", "steps")})
