"""Every script in examples/ runs with --quick, writes its figures and does what its docstring says."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
pytestmark = pytest.mark.slow


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_example_is_tested_here():
    tested = {"acrobot_swingup"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_acrobot_swingup(tmp_path):
    out = _load("acrobot_swingup").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "ocp.png").stat().st_size > 0 and (tmp_path / "nmpc.png").stat().st_size > 0
    assert out["failures"] == 0 and np.all(np.abs(out["final_angles"]) < 0.05)  # up within the 2 s
