"""Adaptive NMPC (estimator -> controller) and the EKF baseline (issue 5)."""

import json

import numpy as np
import pytest

from ocrl import models
from ocrl.benchmarks.cli import main
from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup
from ocrl.estimation.kalman import ExtendedKalmanEstimator
from ocrl.estimation.mhe import MovingHorizonEstimator
from ocrl.ocp.problems.swingup import solve_swingup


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


def test_mhe_is_no_worse_than_the_ekf_on_the_same_noisy_data():
    cart = models.get_system("cart_pendulum")
    errs = {"mhe": [], "ekf": []}
    for mu, seed in ((0.05, 0), (0.1, 1), (0.2, 2)):
        oc = solve_swingup(mu)
        rng = np.random.default_rng(seed)
        x, xs = oc.x[0].copy(), [oc.x[0].copy()]
        for k in range(30):
            x = cart.simulate(x, oc.u[k], 0.05, p=[mu])
            xs.append(x)
        ys = [xk + rng.normal(0, 1e-3, 4) for xk in xs]
        for name, est in (
            ("mhe", MovingHorizonEstimator(cart, 0.05, horizon=20, meas_std=1e-3, prior_param_std=1.0, p_init=[0.0])),
            ("ekf", ExtendedKalmanEstimator(cart, 0.05, meas_std=1e-3, param_std=3e-3, p_init=[0.0])),
        ):
            r = est.update(ys[0])
            for k in range(30):
                r = est.update(ys[k + 1], oc.u[k])
            errs[name].append(abs(r.p_hat[0] - mu))
    assert np.mean(errs["mhe"]) <= np.mean(errs["ekf"])
    assert max(errs["ekf"]) < 0.02  # the baseline itself works


def test_ukf_estimates_the_friction_and_drives_an_adaptive_loop():
    out = run_nmpc_swingup("rti", mu=0.1, qp="hpipm", estimator="ukf", noise=1e-3)
    assert abs(out["mu_hat"][30] - 0.1) < 0.01 and abs(out["mu_hat"][-1] - 0.1) < 0.01
    assert out["regret"] < 0.1 and out["failures"] == 0


def test_ekf_bad_input():
    cart = models.get_system("cart_pendulum")
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['m'\]"):
        ExtendedKalmanEstimator(cart, 0.05, estimate=("m",))
    est = ExtendedKalmanEstimator(cart, 0.05)
    est.update(np.zeros(4))
    with pytest.raises(ValueError, match="needs u_prev"):
        est.update(np.zeros(4))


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
