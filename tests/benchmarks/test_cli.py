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


def _subparsers(parser, prefix=()):
    """Every (sub)command's parser with its command words."""
    import argparse

    yield prefix, parser
    for action in parser._actions:  # argparse has no public walk over sub-commands
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, (*prefix, name))


def test_no_help_text_shows_a_default_of_none():
    """An option without a value of its own says what it falls back to, not "(default: None)"."""
    from ocrl.benchmarks.cli import build_parser

    seen = 0
    for words, parser in _subparsers(build_parser()):
        text = parser.format_help()
        assert "default: None" not in text, f"`ocrl {' '.join(words)} --help` shows a default of None"
        seen += 1
    assert seen > 10  # the walk found the sub-commands
