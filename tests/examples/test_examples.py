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
    tested = {"acrobot_swingup", "acrobot_mhe", "ur5_payload", "acrobot_regret", "cart_tracking", "acrobot_mpml",
              "acrobot_residual"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_acrobot_swingup(tmp_path):
    out = _load("acrobot_swingup").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "ocp.png").stat().st_size > 0 and (tmp_path / "nmpc.png").stat().st_size > 0
    assert out["failures"] == 0 and np.all(np.abs(out["final_angles"]) < 0.05)  # up within the 2 s


def test_acrobot_mhe(tmp_path):
    """Five times the model's damping: the frozen RTI does not hold the acrobot up, the one with MHE does."""
    out = _load("acrobot_mhe").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "acrobot_mhe.png").stat().st_size > 0
    assert abs(out["p_hat_1s"] - out["p_plant"]) < 0.1 * out["p_plant"]  # within 10 % after 1 s
    assert out["failures"] == {"frozen": 0, "with MHE": 0}
    assert np.abs(out["final_q"]["with MHE"]).max() < 0.05 < np.abs(out["final_q"]["frozen"]).max()
    assert out["cost"]["with MHE"] < 0.5 * out["cost"]["frozen"]


def test_ur5_payload(tmp_path):
    """Told the payload, or estimating it, the arm reaches the goal; the nominal model leaves the
    gravity offset."""
    out = _load("ur5_payload").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "ur5_payload.png").stat().st_size > 0
    nominal, told, mhe = out["nominal model (0 kg)"], out["model told 2 kg"], out["MHE of the payload"]
    assert nominal["failures"] == told["failures"] == mhe["failures"] == 0
    assert nominal["u_within_bounds"] and told["u_within_bounds"] and mhe["u_within_bounds"]
    assert max(told["final_error"], mhe["final_error"]) < 0.01 < nominal["final_error"]
    assert abs(out["p_hat_0.5s"] - 2.0) < 0.1  # the payload estimated within 5 % after 0.5 s


def test_acrobot_regret(tmp_path, capsys):
    """At the model's damping RTI follows OC; at twice it MHE finds the plant's damping. The same
    study from one command (``ocrl mismatch``) on the folder resumes every cell and writes the plot."""
    import json

    from ocrl.benchmarks.cli import main as ocrl_main

    s = _load("acrobot_regret").main(["--quick", "--out", str(tmp_path), "--workers", "1"])
    assert (tmp_path / "regret.png").stat().st_size > 0 and (tmp_path / "report.md").exists()
    assert s["rows"]["NMPC"]["regret"][0] < 1e-2 * s["oc_cost"][0]
    assert abs(s["rows"]["NMPC-adapt"]["p_hat_final"][1][0] - 0.1) < 0.01
    (tmp_path / "regret.png").unlink()
    rc = ocrl_main(["mismatch", "--problem", "acrobot", "--knob", "damping:joint2", "--values", "0.05,0.1",
                    "--methods", "OC", "NMPC", "NMPC-adapt", "--out", str(tmp_path)])
    assert rc == 0 and (tmp_path / "regret.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "6 cells done, 0 to run" in out, out  # nothing recomputed
    assert json.loads((tmp_path / "summary.json").read_text())["rows"] == s["rows"]


def test_cart_tracking(tmp_path):
    """Seeing the reference along the horizon tracks better than its present value; the path
    constraint (cart speed, pendulum lean) holds in both."""
    out = _load("cart_tracking").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "cart_tracking.png").stat().st_size > 0
    preview, present = out["reference along the horizon"], out["present value only"]
    assert preview["failures"] == present["failures"] == 0
    assert preview["cost"] < 0.5 * present["cost"]
    for r in (preview, present):
        assert r["max_speed"] <= 0.8 + 1e-3 and r["max_lean"] <= 0.25 + 1e-3


def test_acrobot_mpml(tmp_path):
    """300 SAC steps cannot learn the compensation: the quick run checks the pipeline (environment,
    training, the trained pair in the closed loop, the figure); the docs give the full run's numbers."""
    out = _load("acrobot_mpml").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "acrobot_mpml.png").stat().st_size > 0
    assert out["NMPC"]["failures"] == out["NMPC + MPML"]["failures"] == 0
    assert np.isfinite(out["NMPC + MPML"]["cost"]) and -1.0 <= out["corr_u_rl_friction"] <= 1.0


def test_acrobot_residual(tmp_path):
    """300 plant samples for each learner (two rounds of the residual's): the quick run checks the
    pipeline (the three controllers on one plant, the rounds' gate and evaluations, the figure and
    the JSON summary); the docs give the full run's numbers."""
    import json

    out = _load("acrobot_residual").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "acrobot_residual.png").stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text())["learning"]["rounds"] == 2
    assert out["NMPC"]["failures"] == out["NMPC + MPML"]["failures"] == 0
    for k in ("NMPC", "NMPC + MPML", "NMPC-learned"):
        assert np.isfinite(out[k]["cost"]) and len(out[k]["amplitude"]) == 2
    learning = out["learning"]
    assert learning["samples"] == 300 and 0 <= learning["fallbacks"] <= 2
    assert learning["curve"]["samples"] == [150, 300]
    # a refused fit deploys the nominal weights: its evaluation is the frozen NMPC's test episode
    for acc, c in zip(learning["curve"]["accepted"], learning["curve"]["cost"], strict=True):
        if not acc:
            assert c == pytest.approx(out["NMPC"]["cost"], rel=1e-9)
