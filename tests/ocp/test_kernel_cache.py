"""A cached RTI kernel that does not load (another environment's, or damaged) is built again."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ocrl.ocp.kernel import kernel_available

pytestmark = pytest.mark.skipif(not kernel_available(), reason="needs a C compiler and CasADi's HPIPM")

SCRIPT = """
import numpy as np
from ocrl import models
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration
s = models.get_system("cart_pendulum", s_max=2.0, f_max=40.0)
ocp = OCP.from_system(s, horizon=0.3, dt=0.05, x0=[0.0, 0.2, 0.0, 0.0], substeps=1,
                      cost=QuadraticCost(np.diag([1.0, 1.0, 0.1, 0.1]), np.array([[1e-3]])))
rti = RealTimeIteration(ocp, backend="kernel")
rti.reset(ocp.x0)
print(rti._kernel.path)
print(float(rti(ocp.x0, 0.0)[0]))
"""


def _run(cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OCRL_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300)


def test_unloadable_cached_kernel_is_rebuilt(tmp_path):
    first = _run(tmp_path)
    assert first.returncode == 0, first.stderr
    path, u0 = first.stdout.split()
    Path(path).write_bytes(b"not a shared library")  # e.g. cut by a crash, or linked to a removed venv
    second = _run(tmp_path)
    assert second.returncode == 0, second.stderr
    assert "does not load" in second.stderr and "building it again" in second.stderr
    assert second.stdout.split() == [path, u0]  # the same library name, the same control
