"""The mismatch study's methods that learn on the plant (NMPC-learned, NMPC-learned-adapt, RL-adapt,
MPML) on a tiny budget: finite regrets, learning curves in the cells, resumption, clear errors; and
the structural knobs (per-joint factors, springs, Coulomb friction integrated implicitly)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ocrl.benchmarks.mismatch import Knob, MismatchProblem, StudySettings, run_mismatch

pytest.importorskip("torch")

# the motor pendulum, 1 s at 0.05 s: 20 plant samples per episode
PROBLEM = MismatchProblem(robot="inverted_pendulum", x0=(0.5, 0.0), horizon=1.0, dt=0.05)
TINY = StudySettings(learn_samples=40, eval_every=20, residual_hidden=(4,), residual_epochs=10, rl_steps=60,
                     rl_hyperparams={"learning_starts": 20, "batch_size": 16})
LEARNING = ["OC", "NMPC", "NMPC-learned", "RL-adapt", "MPML"]


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("OCRL_CODEGEN", "0")  # no C compilation of the residual model in a unit test
    out = tmp_path_factory.mktemp("learned")
    try:
        s = run_mismatch(PROBLEM, "plant.coulomb", [0.05], out, methods=LEARNING, seeds=1, settings=TINY,
                         workers=1, log=lambda _: None)
    finally:
        mp.undo()
    return out, s


@pytest.mark.xdist_group("learned_study")
def test_learning_methods_give_finite_regrets_and_curves(tiny_study):
    out, s = tiny_study
    assert not s.get("failed_cells")
    for m in ("NMPC-learned", "RL-adapt", "MPML"):
        col = s["rows"][m]
        assert np.isfinite(col["regret"][0]), m
        curve = col["curves"][0][0]
        assert curve["samples"] == [20, 40], m  # one point per round / chunk, up to the budget
        assert all(np.isfinite(r) for r in curve["regret"]), m
        cell = json.loads((out / "cells" / f"{m}_v0.05_s0.json").read_text())
        # the cell's cost is its final evaluation episode's
        assert cell["cost"] == pytest.approx(cell["curve"][-1]["cost"]), m
        assert cell["samples"] == 40
    cell = json.loads((out / "cells" / "NMPC-learned_v0.05_s0.json").read_text())
    assert cell["fallbacks"] == sum(not p["accepted"] for p in cell["curve"])
    assert s["rows"]["NMPC-learned"]["fallbacks"] == [[cell["fallbacks"]]]
    assert (out / "learning.png").stat().st_size > 0
    report = (out / "report.md").read_text()
    assert "| NMPC-learned | 0.05 | 40 |" in report and "learning.png" in report
    # RL-adapt continued the policy of RL's cache (trained on the nominal plant): it is on disk
    assert len(list(out.glob("policies/rl-*/model.zip"))) == 1


@pytest.mark.xdist_group("learned_study")
def test_learning_cells_resume(tiny_study):
    out, s = tiny_study
    lines: list[str] = []
    again = run_mismatch(PROBLEM, "plant.coulomb", [0.05], out, methods=LEARNING, seeds=1, settings=TINY,
                         workers=1, log=lines.append)
    assert "5 cells done, 0 to run" in lines
    assert again["rows"]["NMPC-learned"]["curves"] == s["rows"]["NMPC-learned"]["curves"]


def test_learned_adapt_estimates_the_parameter_beside_the_residual(tmp_path, monkeypatch):
    monkeypatch.setenv("OCRL_CODEGEN", "0")
    problem = MismatchProblem(robot="inverted_pendulum", x0=(0.5, 0.0), horizon=1.0, dt=0.05)
    settings = StudySettings(learn_samples=20, residual_hidden=(4,), residual_epochs=5, mhe_window=5)
    s = run_mismatch(problem, "b", [6e-6], tmp_path, methods=["OC", "NMPC-learned-adapt"],
                     settings=settings, workers=1, log=lambda _: None)
    assert not s.get("failed_cells")
    assert np.isfinite(s["rows"]["NMPC-learned-adapt"]["regret"][0])
    assert s["rows"]["NMPC-learned-adapt"]["p_hat_final"][0] is not None


def test_bad_learning_settings_and_knobs_are_refused_by_name(tmp_path):
    for bad, match in ((dict(learn_samples=0), "learn_samples"), (dict(exploration_std=-1.0), "exploration_std"),
                       (dict(residual_hidden=(0,)), "residual_hidden"), (dict(compensation=2.0), "compensation"),
                       (dict(eval_every=0), "eval_every")):
        with pytest.raises(ValueError, match=match):
            run_mismatch(PROBLEM, "plant.coulomb", [0.0], tmp_path, methods=["NMPC-learned"],
                         settings=StudySettings(**bad), log=lambda _: None)
    with pytest.raises(ValueError, match="not a model parameter"):
        run_mismatch(PROBLEM, "plant.coulomb", [0.0], tmp_path, methods=["NMPC-learned-adapt"], log=lambda _: None)
    with pytest.raises(ValueError, match="a spring needs its joint"):
        Knob("plant.spring").plant_options(1.0)
    with pytest.raises(ValueError, match="<joint>\\*<factor>"):
        Knob("plant.coulomb:cart*x").plant_options(1.0)


def test_structural_knobs_and_implicit_coulomb_friction():
    opts = Knob("plant.coulomb:cart,pendulum*0.1").plant_options(5.0)
    assert dict(opts.coulomb) == {"cart": 5.0, "pendulum": 0.5} and opts.method == "implicit-friction"
    assert Knob("plant.spring:joint2").plant_options(3.0).spring == (("joint2", 3.0, 0.0),)
    assert Knob("plant.viscous:cart*2").plant_options(0.5).viscous == (("cart", 1.0),)
    # stiff Coulomb friction (tanh(2000 v)) at the study's sampling: the implicit plant comes to rest
    # at the friction's stick instead of the explicit RK4's chatter
    from ocrl import models

    cart = models.get_system("cart_pendulum")
    x = np.array([0.0, 0.0, 0.5, 0.0])
    for _ in range(40):
        x = cart.simulate(x, np.zeros(1), 0.05, options=opts)
    assert np.all(np.isfinite(x)) and abs(x[2]) < 1e-3


@pytest.mark.xdist_group("learned_study")
def test_the_residual_study_record_collects_a_study_folder(tiny_study, tmp_path):
    from ocrl.benchmarks.studies.residual.collect import collect, main

    out, s = tiny_study
    rec = collect(out)
    entry = rec["values"][0]
    learned = entry["methods"]["NMPC-learned"]
    assert learned["regret"]["mean"] == pytest.approx(s["rows"]["NMPC-learned"]["regret"][0])
    assert learned["samples"] == 40 and learned["second_half"]["episodes"] == 1
    frozen = entry["methods"]["NMPC"]["regret"]["mean"]
    if frozen > 0:
        assert learned["cut_of_frozen_regret"] == pytest.approx(1 - learned["regret"]["mean"] / frozen)
    assert main([str(out), "--out", str(tmp_path / "rec")]) == 0
    assert (tmp_path / "rec" / "summary.json").exists()
    assert len(list((tmp_path / "rec").glob("inverted_pendulum*_learning.png"))) == 1
