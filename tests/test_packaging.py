"""ocrl installs under one name: the wheel's only top-level name is ``ocrl``, every package folder
is in it, and a user's own ``models.py``, ``ocp.py`` and ``learning.py`` next to a script shadow
nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("models", "ocp", "estimation", "learning", "benchmarks")

USER_SCRIPT = """
import numpy as np
import models, ocp, learning                      # the user's own modules
assert models.MINE and ocp.MINE and learning.MINE
from ocrl import models as om
import ocrl.estimation, ocrl.learning
from ocrl.ocp import IpoptSolver, solve_multistart
from ocrl.ocp.problems import swingup_ocp
sol = solve_multistart(IpoptSolver(swingup_ocp(0.0), codegen=False))
print(om.__file__)
print(sol.status, round(sol.cost, 4))
"""


def test_every_package_folder_is_in_the_distribution():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {"ocrl"} | {
        "ocrl." + ".".join(p.parent.relative_to(ROOT).parts)
        for folder in FOLDERS
        for p in (ROOT / folder).rglob("__init__.py")
    }
    assert found == listed, f"pyproject lacks {sorted(found - listed)} and lists {sorted(listed - found)} too many"
    assert cfg["package-dir"] == {"ocrl": "ocrl", **{f"ocrl.{f}": f for f in FOLDERS}}


@pytest.mark.slow
def test_the_wheel_installs_one_name_and_a_users_own_modules_shadow_nothing(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheels), str(ROOT)], check=True, capture_output=True)
    (wheel,) = wheels.glob("ocrl-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        top = next(n for n in names if n.endswith("top_level.txt"))
        assert z.read(top).decode().split() == ["ocrl"]
        assert {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")} == {"ocrl"}
        assert "ocrl/models/urdf/leo_squat.urdf" in names
        z.extractall(tmp_path / "site")
    user = tmp_path / "user"
    user.mkdir()
    for name in ("models", "ocp", "learning"):
        (user / f"{name}.py").write_text("MINE = True\n")
    (user / "script.py").write_text(USER_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    out = subprocess.run([sys.executable, "script.py"], cwd=user, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    where, result = out.stdout.split("\n")[:2]
    assert where.startswith(str(tmp_path / "site" / "ocrl" / "models"))  # the wheel's copy, not the checkout
    status, cost = result.split()
    assert status == "Solve_Succeeded" and abs(float(cost) - 19.4891) < 1e-3
