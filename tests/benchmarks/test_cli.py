"""The ``ocrl`` command line (a contract for outside scripts)."""

import json
import subprocess
import sys

from ocrl.benchmarks.cli import main


def test_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "ocrl.benchmarks.cli", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("models", "ocp", "nmpc"):
        assert command in out.stdout


def test_models_check_reports_json(capsys):
    assert main(["models", "check", "--systems", "cart_pendulum", "--robots", "double_pendulum", "--samples", "3"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True
    assert set(report["systems"]) == {"cart_pendulum", "example-robot-data:double_pendulum"}
    assert report["systems"]["cart_pendulum"]["aba"] < 1e-9


def test_unknown_system_is_a_clean_error(capsys):
    assert main(["models", "check", "--systems", "nope", "--robots"]) == 2
    assert "unknown system 'nope'" in capsys.readouterr().err


def test_explore_and_diffmodel_reject_bad_arguments_cleanly(capsys, tmp_path):
    assert main(["explore", "--steps", "0", "--out", str(tmp_path)]) == 2
    assert "--steps" in capsys.readouterr().err
    assert main(["explore", "--strategy", "softmax", "--steps", "10", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "unknown strategies" in capsys.readouterr().err
    assert main(["diffmodel", "--budget", "0", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "budget" in capsys.readouterr().err
