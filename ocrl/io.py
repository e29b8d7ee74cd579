"""Result files: what every one records (configuration, package versions, machine), plain-JSON
conversion and atomic writes.

The one helper of the toolbox for these (the library's training runs, the study engine and the
benchmarks all use it); it imports no other part of ocrl, so every layer may use it.

>>> import numpy as np
>>> jsonable({"x": np.arange(2), "cost": np.float64(1.5), "bad": float("inf")})
{'x': [0, 1], 'cost': 1.5, 'bad': 'inf'}
>>> jsonable([float("nan"), float("-inf")], nonfinite="null")
[None, None]
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PACKAGES", "package_versions", "provenance", "jsonable", "write_atomic", "write_json", "emit_json"]

#: Distributions whose versions every result file records.
PACKAGES = (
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
    """Installed versions of the toolbox and its dependencies (``None`` when absent)."""
    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git(*args: str) -> str | None:
    """``git args`` in the source checkout ocrl runs from (``None`` for an installed wheel)."""
    try:
        root = Path(__file__).resolve().parent.parent
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
    except Exception:  # noqa: BLE001 - provenance is best effort
        return None


def _git_commit() -> str | None:
    """The commit of the source checkout (``None`` for an installed wheel)."""
    return _git("rev-parse", "HEAD")


def _git_dirty() -> bool | None:
    """Whether tracked files differ from that commit (``None`` when unknown)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


def provenance(config: dict | None = None) -> dict[str, Any]:
    """A dictionary to embed in result files.

    Parameters
    ----------
    config : dict, optional
        The configuration that produced the result.

    Returns
    -------
    dict
        ``config``, ``versions`` (:func:`package_versions`), ``python``, ``platform``,
        ``cpu_count``, ``git_commit``, ``git_dirty`` (tracked files changed since that commit)
        and ``time_utc``.
    """
    return {
        "config": config or {},
        "versions": package_versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "git_commit": _git_commit(),
        "git_dirty": _git_dirty(),
        "time_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def jsonable(value: Any, nonfinite: str = "string") -> Any:
    """``value`` with NumPy scalars and arrays (also nested in dicts, lists, tuples) as plain Python.

    Parameters
    ----------
    value : object
    nonfinite : {"string", "null"}
        How non-finite floats are written: ``"string"`` gives ``None`` for NaN and ``"inf"`` /
        ``"-inf"`` for infinities; ``"null"`` gives ``None`` for all of them.

    Returns
    -------
    object
        Dicts (with ``str`` keys), lists, and scalars that :mod:`json` writes as strict JSON.
    """
    if nonfinite not in ("string", "null"):
        raise ValueError(f"nonfinite must be 'string' or 'null', got {nonfinite!r}")
    if isinstance(value, dict):
        return {str(k): jsonable(v, nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v, nonfinite) for v in value]
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # numpy arrays and scalars
        return jsonable(value.tolist(), nonfinite)
    if isinstance(value, float) and not math.isfinite(value):
        if nonfinite == "null" or math.isnan(value):
            return None
        return "inf" if value > 0 else "-inf"
    return value


def write_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file, ``fsync`` and ``os.replace``.

    A reader sees the old file or the new one, never a part: a study killed while writing loses
    nothing it had saved. Returns the path.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def write_json(path: str | os.PathLike, data: Any, indent: int | None = 2) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (:func:`write_atomic`), with a final newline.

    Values :mod:`json` cannot write (NumPy scalars) are written as floats.
    """
    text = json.dumps(data, indent=indent, default=float)
    return write_atomic(path, (text + "\n").encode())


def emit_json(result: dict, out: str | os.PathLike | None = None) -> None:
    """Print a result as one JSON object and, if ``out`` is given, write it there too."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(out, (text + "\n").encode())
