"""Robots of example-robot-data as Pinocchio models (kinematics and dynamics only).

Recent ``example-robot-data`` wheels ship only the data (URDFs under the cmeel prefix),
not the ``example_robot_data`` Python loader, so the URDFs are located here directly.
"""

from __future__ import annotations

import sys
from functools import cache
from pathlib import Path

import pinocchio as pin

__all__ = ["example_robot_data_dir", "list_example_robots", "load_example_robot"]

# robot name -> URDF path below the robots/ folder, for the names that differ from the file.
_ALIASES = {
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
    "double_pendulum_simple": "double_pendulum_description/urdf/double_pendulum_simple.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
}


@cache
def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data."""
    candidates = []
    try:  # older wheels: the Python loader knows its folder
        import example_robot_data  # type: ignore[import-not-found]

        candidates.append(
            Path(example_robot_data.getModelPath("double_pendulum_description/urdf/double_pendulum.urdf"))
            / "example-robot-data/robots"
        )
    except Exception:  # noqa: BLE001 - any failure just means: look elsewhere
        pass
    for entry in sys.path:
        candidates.append(Path(entry) / "cmeel.prefix/share/example-robot-data/robots")
    candidates.append(Path(sys.prefix) / "share/example-robot-data/robots")
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError("example-robot-data is not installed (pip install example-robot-data)")


def list_example_robots() -> list[str]:
    """Names accepted by :func:`load_example_robot` (aliases and every URDF file stem)."""
    root = example_robot_data_dir()
    stems = {p.stem for p in root.glob("*/urdf/*.urdf")}
    return sorted(stems | set(_ALIASES))


def load_example_robot(name: str) -> pin.Model:
    """Load an example-robot-data robot by name (e.g. ``"double_pendulum"``, ``"ur5"``).

    Raises
    ------
    ValueError
        If no robot of that name exists.
    """
    root = example_robot_data_dir()
    if name in _ALIASES:
        path = root / _ALIASES[name]
    else:
        matches = sorted(root.glob(f"*/urdf/{name}.urdf"))
        if not matches:
            raise ValueError(f"unknown example-robot-data robot {name!r}; available: {list_example_robots()}")
        path = matches[0]
    return pin.buildModelFromUrdf(str(path))
