"""RL compensators beside NMPC (Ch. 4): the compensated controller, the training environment's
rewards (CAL, MPML) and the thesis's autoregressive exploration noise."""

import numpy as np
import pytest

import ocrl.learning  # noqa: F401  (registers the environments)
from ocrl.benchmarks.studies.squat.episode import run_squat
from ocrl.learning.compensators import CompensatedController
from ocrl.ocp.problems.squat import squat_nmpc, squat_system


@pytest.fixture(scope="module")
def leo_pd():
    return squat_system()


@pytest.mark.slow
def test_zero_compensation_is_the_nominal_controller(leo_pd):
    nominal = squat_nmpc(system=leo_pd)
    plain = run_squat(nominal, "coulomb", system=leo_pd, start="lower", duration=2.0)
    zero = CompensatedController(squat_nmpc(system=leo_pd), lambda obs: np.zeros(3), mode="mpml")
    comp = run_squat(zero, "coulomb", system=leo_pd, start="lower", duration=2.0)
    np.testing.assert_allclose(comp.u, plain.u, atol=1e-9)
    np.testing.assert_allclose(comp.x, plain.x, atol=1e-9)
    st = comp.stats[-1]
    assert st["mode"] == "mpml" and st["u_rl"] == [0.0, 0.0, 0.0] and st["success"]


@pytest.mark.slow
def test_evaluate_compensator_with_a_zero_policy_is_the_nominal_nmpc():
    from ocrl.benchmarks.studies.squat.rl import compensator_config, evaluate_compensator

    out = evaluate_compensator(model=lambda obs: np.zeros(3), mode="mpml", plant="coulomb", start="upper", duration=1.0)
    ref = run_squat(squat_nmpc(), "coulomb", start="upper", duration=1.0)
    np.testing.assert_allclose(out["result"].x, ref.x, atol=1e-9)
    assert out["rmse"] > 0  # the Coulomb plant leaves the ideal trajectory
    with pytest.raises(ValueError, match="run directory, or a model"):
        evaluate_compensator(mode="mpml")
    cfg = compensator_config(mode="cal", sigma=0.1)
    assert cfg.hyperparams["ar1_noise"] == {"sigma": 0.1, "rho": 0.5} and cfg.hyperparams["gamma"] == 0.99
    assert cfg.hyperparams["n_steps"] == 5  # CAL's default: 5-step TD returns
    cfg = compensator_config(mode="mpml")
    assert cfg.hyperparams["ar1_noise"]["sigma"] == 0.05 and cfg.hyperparams["gamma"] == 0.97
    assert "n_steps" not in cfg.hyperparams
    assert compensator_config(mode="cal", gamma=0.97, n_steps=1).hyperparams["gamma"] == 0.97
    with pytest.raises(ValueError, match="mode"):
        compensator_config(mode="dpg")


@pytest.mark.slow
def test_safety_sweep_counts_falls_only_without_the_nmpc_and_resumes_from_saved_cells(tmp_path):
    """Fig. 4.4 in miniature: with the NMPC underneath the exploring learner keeps Leo up, plain RL
    (no NMPC) falls; a second call loads the finished cells instead of retraining them."""
    import json

    from ocrl.benchmarks.studies.squat.safety import safety_sweep

    kw = dict(modes=["mpml", "rl"], sigmas=[0.1], steps=200, progress=False)
    first = safety_sweep(tmp_path, **kw)
    by_mode = {c["mode"]: c for c in first["cells"]}
    assert by_mode["mpml"]["falls"] == 0 and by_mode["rl"]["falls"] >= 1
    assert all(c["u_rl_max"] == 10.0 and not c["cached"] for c in first["cells"])
    saved = json.loads((tmp_path / "safety_sweep.json").read_text())
    assert saved["config"]["steps"] == 200 and "versions" in saved["provenance"]
    assert (tmp_path / "safety_sweep.png").stat().st_size > 0
    again = safety_sweep(tmp_path, **kw)
    assert all(c["cached"] for c in again["cells"])
    assert [(c["falls"], c["violations"]) for c in again["cells"]] == [
        (c["falls"], c["violations"]) for c in first["cells"]
    ]
    with pytest.raises(ValueError, match="modes must be among"):
        safety_sweep(tmp_path, modes=["dpg"])


@pytest.mark.slow
def test_cli_squat_trains_a_compensator_once_and_reports_the_issue_keys(tmp_path, capsys):
    import json

    from ocrl.benchmarks.cli import main

    argv = ["squat", "--controller", "mpml", "--train-steps", "200", "--duration", "1.0", "--start", "upper",
            "--json", "--run-dir", str(tmp_path / "run")]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("L_up", "L_low", "squats", "rmse", "falls", "violations", "train_steps"):
        assert key in out
    assert out["plant"] == "coulomb" and out["train_steps"] == 200 and out["train_falls"] == 0
    assert out["thesis_table_4_1"]["squats"] == 3.2  # MPML on the realistic model
    mtime = (tmp_path / "run" / "model.zip").stat().st_mtime
    assert main(argv) == 0  # the trained run is loaded, not retrained
    again = json.loads(capsys.readouterr().out)
    assert (tmp_path / "run" / "model.zip").stat().st_mtime == mtime
    assert again["squats"] == out["squats"] and again["L_low"] == out["L_low"]
    assert main(["squat", "--controller", "nmpc", "--train-steps", "10"]) == 2
    assert "are for cal, mpml and rl" in capsys.readouterr().err


def test_a_failing_safety_cell_is_reported_and_the_sweep_goes_on(tmp_path):
    """A cell that raises in its worker (here: an unknown plant) is a reported failure, not a crash."""
    import json

    from ocrl.benchmarks.studies.squat.safety import safety_sweep

    res = safety_sweep(tmp_path, modes=["mpml"], sigmas=[0.1], steps=10, plant="nope", progress=False)
    assert res["cells"] == [] and len(res["failures"]) == 1
    assert "unknown squat plant 'nope'" in res["failures"][0]["error"]
    assert json.loads((tmp_path / "safety_sweep.json").read_text())["failures"] == res["failures"]
