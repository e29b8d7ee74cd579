"""Adaptive NMPC (estimator -> controller) and the EKF baseline (issue 5)."""

import json

from ocrl.benchmarks.cli import main
from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup


def test_adaptive_rti_regret_is_small_where_the_frozen_one_is_large():
    frozen = run_nmpc_swingup("rti", mu=0.15, model_mu=0.0, qp="hpipm")
    adapt = run_nmpc_swingup("rti", mu=0.15, model_mu=0.0, qp="hpipm", estimator="mhe", noise=1e-3, seed=3)
    assert frozen["regret"] > 1.0
    assert adapt["regret"] < 0.1 * frozen["regret"] and adapt["regret"] < 0.1
    assert adapt["violations"]["total"] == 0 and adapt["failures"] == 0
    # the estimate is right within 1.5 s of the swing-up and stays right while balancing
    assert abs(adapt["mu_hat"][30] - 0.15) <= 0.015
    assert abs(adapt["mu_hat"][-1] - 0.15) <= 0.015
    assert set(adapt["estimator_ms"]) == {"median", "p95", "max"}


def test_adaptive_regret_is_nearly_flat_in_mu():
    regrets = [run_nmpc_swingup("rti", mu=mu, qp="hpipm", estimator="ekf", noise=1e-3)["regret"] for mu in (0.0, 0.2)]
    assert max(regrets) < 0.1


def test_adaptive_ideal_nmpc():
    frozen = run_nmpc_swingup("inmpc", mu=0.1)
    adapt = run_nmpc_swingup("inmpc", mu=0.1, estimator="ekf", noise=1e-3)
    assert adapt["regret"] < 0.1 < frozen["regret"]
    assert adapt["failures"] == 0


def test_ukf_estimates_the_friction_and_drives_an_adaptive_loop():
    out = run_nmpc_swingup("rti", mu=0.1, qp="hpipm", estimator="ukf", noise=1e-3)
    assert abs(out["mu_hat"][30] - 0.1) < 0.01 and abs(out["mu_hat"][-1] - 0.1) < 0.01
    assert out["regret"] < 0.1 and out["failures"] == 0


def test_cli_estimator_adds_mu_hat(capsys):
    assert main(["nmpc", "swingup", "--mu", "0.1", "--estimator", "ekf", "--qp", "hpipm", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["mu_hat"]) == 100 and abs(out["mu_hat"][-1] - 0.1) < 0.01
    assert "median" in out["estimator_ms"]


def test_nmpc_adapt_with_the_real_time_mhe(capsys):
    """NMPC-adapt proper: RTI NMPC fed by the one-Gauss-Newton-step MHE, from the CLI."""
    assert main(["nmpc", "swingup", "--mu", "0.15", "--estimator", "mhe", "--mhe-mode", "rti", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    frozen = run_nmpc_swingup("rti", mu=0.15)
    assert out["mhe_mode"] == "rti" and out["failures"] == 0 and out["violations"]["total"] == 0
    assert abs(out["mu_hat"][30] - 0.15) <= 0.015  # within 10 % after 1.5 s
    assert out["regret"] < 0.05 * frozen["regret"]
