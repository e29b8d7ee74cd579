"""The README is a user guide that a reader finishes: its two set-up commands first, at most
12 KB, and its quick-starts run as printed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", TEXT, re.S)


def test_it_starts_with_the_two_commands_and_stays_short():
    first = TEXT.split("```")[1].strip().splitlines()
    assert first[0] == "bash" and [line.split()[:2] for line in first[1:]] == [["make", "run"], ["make", "test"]]
    assert len(TEXT.encode()) <= 12 * 1024


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, "MPLBACKEND": "Agg"}, timeout=900)


def test_quick_starts_1_and_2_run_as_printed(tmp_path):
    """The OCP reaches the swing-up's optimum and the adaptive loop estimates the plant's friction."""
    out = _run(BLOCKS[0] + "\n" + BLOCKS[1], tmp_path)
    assert out.returncode == 0, out.stderr
    ocp_line, loop_line = out.stdout.strip().splitlines()[-2:]
    assert ocp_line.startswith("Solve_Succeeded 19.489")
    cost, failures, p_hat = loop_line.split(maxsplit=2)
    assert int(failures) == 0 and abs(float(p_hat.strip("[]")) - 0.15) < 0.015


@pytest.mark.slow
def test_quick_start_3_runs_the_smoke_regret_study(tmp_path):
    out = _run(BLOCKS[2] + "\nprint(report.failed, sorted(summary))", tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1].startswith("0 [")
    for name in ("cells.csv", "summary.json", "regret.png", "report.md"):
        assert (tmp_path / "results" / "regret_smoke" / name).exists()
