"""NMPC closed loops: ideal NMPC and RTI against the OC solution, robustness, failure handling."""

import json

import numpy as np
import pytest

from ocrl.benchmarks.cli import main
from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup
from ocrl.ocp.nmpc import IdealNMPC
from ocrl.ocp.problems.swingup import swingup_ocp
from ocrl.ocp.rti import RealTimeIteration


@pytest.fixture(scope="module")
def rti_nominal():
    return run_nmpc_swingup("rti", mu=0.0)


def test_rti_matches_the_oc_solution_at_mu_0(rti_nominal):
    out = rti_nominal
    assert out["failures"] == 0 and out["violations"]["total"] == 0
    for comp, r2 in out["r2"].items():
        assert r2 >= 0.95, (comp, r2)  # the bar; the thesis's real-time NMPC had 48 % on F
    assert out["regret"] == pytest.approx(0.0, abs=1e-3)
    assert set(out["timing"]) >= {"feedback_ms", "preparation_ms"}
    assert set(out["timing"]["feedback_ms"]) == {"median", "p95", "max"}


def test_inmpc_matches_the_oc_solution_at_mu_0():
    out = run_nmpc_swingup("inmpc", mu=0.0)
    assert out["failures"] == 0
    for comp, r2 in out["r2"].items():
        assert r2 >= 0.999, (comp, r2)


@pytest.mark.parametrize("qp", ["hpipm", "proxsuite-sparse", "proxsuite"])
def test_rti_qp_backends_agree(rti_nominal, qp):
    out = run_nmpc_swingup("rti", mu=0.0, qp=qp)
    assert out["failures"] == 0
    assert out["cost"] == pytest.approx(rti_nominal["cost"], rel=1e-6)
    np.testing.assert_allclose(out["u"], rti_nominal["u"], atol=1e-2)


@pytest.mark.parametrize("model_mu", [0.0, 0.15])
def test_rti_swings_up_and_balances_at_mu_015_within_the_cart_limits(model_mu):
    """Frozen (model mu = 0) and informed (model mu = true mu) RTI on a plant with mu = 0.15."""
    out = run_nmpc_swingup("rti", mu=0.15, model_mu=model_mu)
    x = np.asarray(out["x"])
    assert out["violations"]["total"] == 0 and np.max(np.abs(x[:, 0])) <= 2.4
    assert np.max(np.abs(x[-1])) < 0.1  # upright and nearly at rest at the end
    if model_mu == 0.15:
        assert out["regret"] < 0.05  # knowing the friction, RTI is near-optimal


def test_bad_nmpc_input():
    with pytest.raises(ValueError, match="unknown controller 'mpc'"):
        run_nmpc_swingup("mpc")
    with pytest.raises(ValueError, match="unknown RTI QP backend 'gurobi'"):
        RealTimeIteration(swingup_ocp(0.0, horizon=3.0), qp="gurobi")
    with pytest.raises(ValueError, match="duration"):
        run_nmpc_swingup("rti", duration=-1)
    ctrl = IdealNMPC(swingup_ocp(0.0))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):  # a wrong shape is refused
        ctrl([0.0, 0.0], 0.0)
    # a NaN entry is data: before any state is known there is nothing to fill it with, so the
    # control is held (none applied yet: zero) and the call reports it, without an NLP solve
    assert ctrl([0, np.nan, 0, 0], 0.0).tolist() == [0.0]
    assert ctrl.stats["status"] == "measurement_missing" and ctrl.stats["success"] is False
    assert ctrl.stats["measurement"] == "partial" and ctrl.solution is None


def test_cli_nmpc_json_contract(capsys):
    assert main(["nmpc", "swingup", "--controller", "rti", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("t", "x", "u", "cost", "regret", "violations", "failures", "timing"):
        assert key in out
    assert len(out["x"]) == 101 and len(out["u"]) == 100
    assert set(out["timing"]) >= {"feedback_ms", "preparation_ms"}


def test_cli_nmpc_bad_input(capsys):
    assert main(["nmpc", "swingup", "--mu", "-1"]) == 2
    assert "--mu and --model-mu must be >= 0" in capsys.readouterr().err
