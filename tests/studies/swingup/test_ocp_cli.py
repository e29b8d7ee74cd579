"""Optimal control: multiple shooting, IPOPT and Gauss-Newton SQP against independent references."""

import json

import pytest

from ocrl.benchmarks.cli import main


def test_cli_swingup_json_contract(capsys, tmp_path):
    png = tmp_path / "swingup.png"
    assert main(["ocp", "swingup", "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("status", "cost", "solve_time_s", "iterations", "t", "x", "u", "regret_hanging"):
        assert key in out
    assert len(out["x"]) == 101 and len(out["u"]) == 100 and len(out["x"][0]) == 4
    assert out["regret_hanging"] == pytest.approx(11.73, rel=0.03)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--horizon", "-1"], "--horizon must be positive"),
        (["--dt", "0"], "--dt must be positive"),
        (["--mu", "-0.5"], "--mu must be >= 0"),
        (["--horizon", "5.02"], "whole number of samples"),
    ],
)


def test_cli_swingup_bad_input(capsys, argv, message):
    assert main(["ocp", "swingup", *argv]) == 2
    assert message in capsys.readouterr().err
