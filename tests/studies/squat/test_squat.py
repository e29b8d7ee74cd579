"""Leo squatting (Ch. 4.5): cost and poses against Pinocchio, RTI with path constraints against
IPOPT, and the NMPC closed loops on the ideal and the Coulomb plant (Table 4.1's motivation)."""

import numpy as np
import pytest

from ocrl.benchmarks.studies.squat.episode import run_squat
from ocrl.ocp.problems.squat import (
    LEO_SQUAT,
    LeoSquatTask,
    rest_pose,
    squat_functions,
    squat_nmpc,
    squat_system,
)


@pytest.fixture(scope="module")
def leo_pd():
    return squat_system()


def test_task_and_plant_input_is_checked(leo_pd):
    with pytest.raises(ValueError, match="setpoints"):
        LeoSquatTask(setpoints=(0.35, 0.28))
    with pytest.raises(ValueError, match="dt"):
        LeoSquatTask(dt=0.0)
    from ocrl.ocp.controller import ConstantController

    with pytest.raises(ValueError, match="unknown squat plant"):
        run_squat(ConstantController(np.zeros(3)), "icy", system=leo_pd)
    with pytest.raises(TypeError, match="Controller protocol"):
        run_squat(object(), "ideal", system=leo_pd)
    with pytest.raises(ValueError, match="no static pose"):
        rest_pose(0.6, leo_pd)  # taller than the stretched robot
    with pytest.raises(ValueError, match="unknown squat controller"):
        squat_nmpc("lqr")


@pytest.fixture(scope="module")
def squat_rti(leo_pd):
    return squat_nmpc("rti", system=leo_pd)


@pytest.mark.slow
def test_nmpc_squats_on_the_ideal_plant_and_stalls_on_the_coulomb_plant(leo_pd, squat_rti):
    """Ch. 4.5 / Table 4.1: NMPC realises about 3 squats in 15 s on the idealized model and
    reaches neither setpoint under Coulomb friction -0.2 tanh(2000 phid)."""
    ideal = run_squat(squat_rti, "ideal", system=leo_pd, start="lower")
    assert 2.5 <= ideal.squats <= 4.5
    assert not ideal.fell and ideal.failures == 0
    assert ideal.violations["support"] == 0 and ideal.violations["joint_limits"] == 0
    assert ideal.reached_up >= 2 and ideal.reached_low >= 2 and np.isfinite(ideal.L_up + ideal.L_low)
    coulomb = run_squat(squat_rti, "coulomb", system=leo_pd, start="lower")
    assert coulomb.squats == 0 and not coulomb.fell
    # it does move towards the setpoint but stalls short of the switching band
    h = float(squat_functions(leo_pd)["height"](coulomb.x[-1, :4]))
    assert 0.30 < h < 0.35 - LEO_SQUAT.switch_tol
    assert coulomb.L_up > ideal.L_up  # the unfinished reach costs more than a completed one


@pytest.mark.slow
def test_cli_squat_json_has_the_issue_keys_and_writes_figures(tmp_path, capsys):
    import json

    from ocrl.benchmarks.cli import main

    gif, png = tmp_path / "leo.gif", tmp_path / "leo.png"
    argv = ["squat", "--plant", "coulomb", "--duration", "1.0", "--start", "upper", "--json"]
    assert main([*argv, "--animate", str(gif), "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)  # strict JSON: an unreached setpoint's L is null, not NaN
    for key in ("L_up", "L_low", "squats", "rmse", "falls", "violations", "train_steps"):
        assert key in out
    assert out["L_up"] is None and out["L_low"] > 0 and out["squats"] == 0 and out["rmse"] > 0
    assert out["thesis_table_4_1"]["squats"] == 0.0
    assert gif.stat().st_size > 0 and png.stat().st_size > 0
    assert main(["squat", "--duration", "-1"]) == 2  # named error, exit code 2
    assert "--duration must be positive" in capsys.readouterr().err
