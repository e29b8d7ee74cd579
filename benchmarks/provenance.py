"""What every result file records: configuration, package versions, machine."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["package_versions", "provenance", "emit_json"]

_PACKAGES = (
    "ocrl",
    "casadi",
    "pin",
    "example-robot-data",
    "numpy",
    "scipy",
    "osqp",
    "proxsuite",
    "filterpy",
    "control",
    "gymnasium",
    "mujoco",
    "stable-baselines3",
    "torch",
    "dask",
    "distributed",
)


def package_versions() -> dict[str, str | None]:
    """Installed versions of the toolbox's dependencies (``None`` when absent)."""
    out: dict[str, str | None] = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parent.parent
        return subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
    except Exception:  # noqa: BLE001 - provenance is best effort
        return None


def provenance(config: dict | None = None) -> dict:
    """A dictionary to embed in result files: ``config``, versions, git commit, host, time."""
    return {
        "config": config or {},
        "versions": package_versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "git_commit": _git_commit(),
        "time_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def emit_json(result: dict, out: str | None = None) -> None:
    """Print a benchmark's result as one JSON object and, if ``out`` is given, write it there too."""
    import json

    text = json.dumps(result, indent=2)
    print(text)
    if out:
        with open(out, "w") as fh:
            fh.write(text + "\n")
