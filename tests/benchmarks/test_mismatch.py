"""The generic mismatch study: its numbers against the swing-up study's own code, the properties a
regret must have, resumption, outputs, and errors that name the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ocrl.benchmarks.mismatch import Knob, MismatchProblem, StudySettings, get_problem, parse_values, run_mismatch


@pytest.fixture(scope="module")
def cart_study(tmp_path_factory):
    # one worker: pytest-xdist already runs a test per CPU, and two cells compiling the same NLP at
    # once would do the work twice
    out = tmp_path_factory.mktemp("cart")
    lines: list[str] = []
    summary = run_mismatch(get_problem("cart_pendulum"), "mu", [0.0, 0.1], out,
                           methods=["OC", "iNMPC", "NMPC", "NMPC-adapt"], workers=1, log=lines.append)
    return out, summary, lines


@pytest.mark.xdist_group("cart_study")  # one worker builds the shared study
def test_frozen_nmpc_cells_equal_the_swingup_studys_own_closed_loops(cart_study):
    """A second implementation: the thesis study's ``run_nmpc_swingup`` (its own OCP, plant call
    and regret) gives the same costs and OC baselines as the generic study."""
    from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup

    _, s, _ = cart_study
    for controller, method in (("rti", "NMPC"), ("inmpc", "iNMPC")):
        ref = run_nmpc_swingup(controller=controller, mu=0.1, model_mu=0.0)
        assert s["rows"][method]["cost"][1] == pytest.approx(ref["cost"], rel=1e-6)
        assert s["oc_cost"][1] == pytest.approx(ref["oc_cost"], rel=1e-5)
        assert s["rows"][method]["regret"][1] == pytest.approx(ref["regret"], rel=1e-4, abs=1e-4)


@pytest.mark.xdist_group("cart_study")  # one worker builds the shared study
def test_regret_is_zero_with_the_true_model_and_the_estimate_finds_the_plant(cart_study):
    out, s, _ = cart_study
    # the ideal NMPC with the exact model re-solves OC every sample: no regret (up to the tail)
    assert abs(s["rows"]["iNMPC"]["regret"][0]) < 1e-3 * s["oc_cost"][0]
    # OC with the plant's value is optimal for the plant's OCP: no closed loop beats it
    for m in ("iNMPC", "NMPC", "NMPC-adapt"):
        assert all(r > -1e-6 * c for r, c in zip(s["rows"][m]["regret"], s["oc_cost"], strict=True))
    # MHE recovers the plant's friction and the adaptive RTI's regret is below the frozen one's
    assert s["rows"]["NMPC-adapt"]["p_hat_final"][1][0] == pytest.approx(0.1, rel=0.1)
    assert s["rows"]["NMPC-adapt"]["regret"][1] < s["rows"]["NMPC"]["regret"][1]
    assert s["nominal"] == 0.0 and s["estimate"] == ["mu"]
    for name in ("summary.json", "regret.png", "report.md"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["provenance"]["config"]["knob"] == "mu"
    assert "| NMPC-adapt final estimate |" in (out / "report.md").read_text()


@pytest.mark.xdist_group("cart_study")  # one worker builds the shared study
def test_a_second_call_resumes_and_another_configuration_is_refused(cart_study):
    out, s, _ = cart_study
    lines: list[str] = []
    again = run_mismatch(get_problem("cart_pendulum"), "mu", [0.0, 0.1], out,
                         methods=["OC", "iNMPC", "NMPC", "NMPC-adapt"], log=lines.append)
    assert "8 cells done, 0 to run" in lines
    assert again["rows"] == s["rows"]
    with pytest.raises(ValueError, match="another configuration"):
        run_mismatch(get_problem("cart_pendulum"), "mu", [0.0], out, methods=["OC"],
                     settings=StudySettings(mhe_window=7), log=lambda _: None)


def test_plant_option_knobs_and_bad_inputs_name_the_problem(tmp_path):
    assert Knob("plant.coulomb:joint2").plant_options(0.3).coulomb == (("joint2", 0.3),)
    assert Knob("plant.delay").plant_options(0.01).delay == 0.01
    with pytest.raises(ValueError, match="plant field must be one of"):
        Knob("plant.mass").plant_options(1.0)
    cart = get_problem("cart_pendulum")
    with pytest.raises(ValueError, match=r"knob 'damping:x' is not a parameter of cart_pendulum.*\['mu'\]"):
        run_mismatch(cart, "damping:x", [0.0], tmp_path, methods=["OC"])
    with pytest.raises(ValueError, match="not a model parameter: give the parameters the adaptive methods estimate"):
        run_mismatch(cart, "plant.coulomb", [0.0], tmp_path, methods=["NMPC-adapt"])
    with pytest.raises(ValueError, match="unknown or no method"):
        run_mismatch(cart, "mu", [0.0], tmp_path, methods=["MPC"])
    with pytest.raises(ValueError, match="needs 4 entries"):
        MismatchProblem(robot="double_pendulum", actuated=("joint2",), u_max=(2.0,), x0=(0.0, 0.0)).build()
    with pytest.raises(ValueError, match="unknown problem 'ur10'"):
        get_problem("ur10")
    with pytest.raises(ValueError, match="STEP > 0"):
        parse_values("0:1:0")
    assert parse_values("0:0.1:0.05") == (0.0, 0.05, 0.1)


def test_rl_trains_once_per_seed_and_its_cells_replay_from_the_saved_policy(tmp_path):
    """The RL method with a user's configuration on the motor pendulum (a plant-option knob): one
    policy per seed, every value's cell the same policy on another plant, replayable."""
    from stable_baselines3 import SAC

    from ocrl.benchmarks.mismatch.methods import PolicyOnProblem
    from ocrl.learning.envs import make_env
    from ocrl.ocp import simulate_closed_loop

    problem = MismatchProblem(robot="inverted_pendulum", x0=(3.0, 0.0), horizon=1.0, dt=0.05)
    settings = StudySettings(rl_steps=200, rl_hyperparams={"learning_starts": 100, "batch_size": 32})
    s = run_mismatch(problem, "plant.coulomb", [0.0, 0.01], tmp_path, methods=["OC", "RL"], seeds=2,
                     settings=settings, workers=1, log=lambda _: None)
    assert s["rows"]["RL"]["n"] == [2, 2] and s["rows"]["RL"]["ci_low"][0] is not None
    policies = sorted(tmp_path.glob("policies/rl-*/model.zip"))
    assert len(policies) == 2  # one per seed, shared by the two plants
    system, ocp = problem.build("plant.coulomb")
    cell = json.loads((tmp_path / "cells" / "RL_v0.01_s0.json").read_text())
    for path in policies:
        ctrl = PolicyOnProblem(SAC.load(path, device="cpu"), make_env(system, ocp))
        res = simulate_closed_loop(system, ctrl, ocp.x0, ocp.horizon, ocp.dt, cost=ocp.cost,
                                   plant_options=Knob("plant.coulomb").plant_options(0.01))
        if np.allclose(res.x, cell["x"]):
            break
    else:
        raise AssertionError("no saved policy reproduces the RL cell")
    assert res.cost == pytest.approx(cell["cost"])


@pytest.mark.slow
def test_a_study_whose_oc_never_swings_up_says_so(tmp_path):
    """The pendubot (joint1 driven, +-3 N m) with the --robot defaults (q = ones, r = 0.01, 4 s):
    OC ends hanging about 2.2 from upright, and so does the RTI. Small, tidy regrets then mean
    nothing; the report and the summary must say that, whatever the solvers reported."""
    problem = MismatchProblem(robot="double_pendulum", actuated=("joint1",), u_max=(3.0,),
                              x0=(np.pi, 0.0, 0.0, 0.0))
    s = run_mismatch(problem, "damping:joint1", [0.1], tmp_path, methods=["OC", "NMPC"], workers=1,
                     log=lambda _: None)
    oc_x = np.asarray(json.loads((tmp_path / "cells" / "OC_v0.1_s0.json").read_text())["x"])
    wrapped = np.pi - np.mod(np.pi - oc_x[-1, :2], 2 * np.pi)
    assert np.max(np.abs(wrapped)) > 1.0  # independent of the summary: the OC trajectory ends far from upright
    assert s["oc_converged"] == [True] and s["oc_reached"] == [False]
    assert s["rows"]["NMPC"]["reached"] == [0.0] and s["rows"]["NMPC"]["regret"][0] is not None
    report = (tmp_path / "report.md").read_text()
    assert "OC did not reach the goal at damping:joint1 = 0.1" in report and "not meaningful" in report
    assert "q = [1, 1, 1, 1], r = [0.01]" in report  # the weights the cells were scored with
    assert "(did not reach the goal)" in report
