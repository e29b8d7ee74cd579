"""The robust MHE: chi-square gating with a lockout guard, Huber's loss, the parameter bounds the
System declares, a bounded change per sample, and the NIS / covariance it reports."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.stats import chi2
from support import double_pendulum, swingup_data

from ocrl.estimation import MovingHorizonEstimator

DT = 0.05
MHE = dict(horizon=20, estimate=("mu",), meas_std=1e-3, prior_param_std=1.0)


def _mhe(cart, mode="rti", **kw):
    return MovingHorizonEstimator(cart, DT, mode=mode, **{**MHE, "p_init": [0.1], **kw})


def _run(est, ys, us):
    return est.estimate_batch(ys, us)


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_the_gate_rejects_a_hundred_sigma_outlier_as_missing_and_accepts_a_one_sigma_one(cart, mode):
    ys, us, _ = swingup_data(cart, 0.1, steps=45)
    out = {}
    for name, offset in (("100 sigma", 100e-3), ("1 sigma", 1e-3), ("missing", np.nan)):
        y = ys.copy()
        y[40, 1] += offset
        if name == "missing":
            y[40] = np.nan  # the whole sample
        est = _mhe(cart, mode)
        out[name] = (_run(est, y, us), est)
    bad, fine, missing = out["100 sigma"][0], out["1 sigma"][0], out["missing"][0]
    threshold = chi2.ppf(0.999, 4)
    assert bad.measurement[40] == "rejected" and bad.results[40].info["gate_nis"] > threshold
    assert np.isnan(bad.nis[40]) and out["100 sigma"][1].rejections == 1
    assert fine.measurement[40] == "ok" and fine.nis[40] < threshold and out["1 sigma"][1].rejections == 0
    # a rejected sample is a missing one: the same estimates, then and after
    np.testing.assert_array_equal(bad.p_hat, missing.p_hat)
    np.testing.assert_array_equal(bad.x_hat, missing.x_hat)
    # without the gate the outlier is fitted
    ungated = _run(_mhe(cart, mode, gate=False), np.where(np.arange(46)[:, None] == 40, ys + [0, 0.1, 0, 0], ys), us)
    assert np.max(np.abs(ungated.p_hat[40:] - bad.p_hat[40:])) > 1e-3


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_a_real_parameter_jump_reopens_the_gate_and_is_tracked_where_without_the_guard_it_is_rejected_forever(
    cart, mode
):
    """The plant's friction jumps 0.05 -> 0.2 at sample 16, mid swing-up."""
    ys, us, _ = swingup_data(cart, 0.05, steps=60, mu_after=0.2, k_jump=15)
    locked = _mhe(cart, mode, p_init=[0.05], gate_reopen=10**6)
    t_locked = _run(locked, ys, us)
    assert set(t_locked.measurement[16:]) == {"rejected"} and abs(t_locked.p_hat[-1, 0] - 0.05) < 1e-3
    guarded = _mhe(cart, mode, p_init=[0.05])
    K = guarded.gate_reopen
    t = _run(guarded, ys, us)
    assert list(t.measurement[16 : 16 + K]) == ["rejected"] * K and guarded.gate_reopenings == 1
    assert t.results[16 + K].info["gate_reopened"] and t.measurement[16 + K] == "ok"
    assert np.max(np.abs(t.p_hat[21 + K :, 0] - 0.2)) < 0.01  # within 5 % a quarter second after re-opening
    # the gate re-opened with the rejected samples taken back: faster than no gate at all, whose
    # window mixes the old friction with the new for a window's length
    ungated = _run(_mhe(cart, mode, p_init=[0.05], gate=False), ys, us)
    assert abs(ungated.p_hat[21 + K, 0] - 0.2) > 0.03


def test_the_gate_waits_while_the_prediction_is_inconsistent_and_then_rejects_outliers():
    """The double pendulum driven at both joints (damping-dominated, up to 14 rad/s here), its
    damping estimated from half the true value. Predicted with a coarse RK4 (5 substeps against
    the plant's 10) every innovation is tens to thousands of times its variance: the gate is
    never armed and the estimator is least squares, outlier included. With the plant's own RK4
    only the first innovations are (the damping still wrong); once they have left the window the
    gate is armed and rejects a 100-sigma outlier."""
    s = double_pendulum(actuated=("joint1", "joint2"), u_max=2.0, damping=0.05)
    rng = np.random.default_rng(0)
    x, xs, us = np.array([np.pi, 0.0, 0.0, 0.0]), [], []
    for k in range(80):
        xs.append(x)
        us.append(np.array([1.5 * np.sin(0.3 * k), np.cos(0.2 * k)]))
        x = s.simulate(x, us[-1], DT, p=[0.1])
    ys = np.array(xs) + rng.normal(0, 1e-3, (80, 4))
    ys[70, 0] += 0.1
    us = np.array(us[:-1])
    kw = dict(horizon=20, estimate=("damping",), meas_std=1e-3, prior_param_std=1.0, mode="rti")
    coarse = MovingHorizonEstimator(s, DT, substeps=5, **kw).estimate_batch(ys, us)
    plain = MovingHorizonEstimator(s, DT, substeps=5, gate=False, **kw).estimate_batch(ys, us)
    assert not any(r.info["gate_armed"] for r in coarse.results[1:])
    assert max(r.info["gate_nis"] for r in coarse.results[1:]) > 1e3
    np.testing.assert_array_equal(coarse.p_hat, plain.p_hat)
    exact = MovingHorizonEstimator(s, DT, **kw).estimate_batch(ys, us)  # 10 substeps: the plant's
    armed = [r.info["gate_armed"] for r in exact.results[1:]]
    assert not any(armed[:20]) and all(armed[25:])
    assert exact.measurement[70] == "rejected" and set(exact.measurement[1:70]) == {"ok"}
    assert abs(exact.p_hat[-1, 0] - 0.1) < 0.005


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_hubers_loss_bounds_the_pull_of_one_bad_entry(cart, mode):
    """An outlier of 30 or of 3000 standard deviations on one entry (gate off): least squares
    follows its size, Huber's estimate hardly differs between the two (bounded influence)."""
    ys, us, _ = swingup_data(cart, 0.1, steps=45)
    est = {}
    for loss in ("l2", "huber"):
        for size in (30e-3, 3.0):
            y = ys.copy()
            y[35, 1] += size
            est[loss, size] = _run(_mhe(cart, mode, gate=False, loss=loss), y, us).p_hat[:, 0]
    l2_spread = np.max(np.abs(est["l2", 3.0][35:] - est["l2", 30e-3][35:]))
    huber_spread = np.max(np.abs(est["huber", 3.0][35:] - est["huber", 30e-3][35:]))
    assert l2_spread > 0.05 and huber_spread < 0.01 * l2_spread
    assert np.max(np.abs(est["huber", 3.0][36:] - 0.1)) < 0.01
    # on clean data Huber's estimate is least squares' (threshold 3 sigma)
    clean = {loss: _run(_mhe(cart, mode, loss=loss), ys, us).p_hat[:, 0] for loss in ("l2", "huber")}
    assert np.max(np.abs(clean["huber"][20:] - clean["l2"][20:])) < 1e-3


def test_the_real_time_hubers_mhe_converges_to_the_ideal_one(cart):
    """One reweighting and one Gauss-Newton step per sample (RTI) against IPOPT on the exact Huber
    loss, with an outlier in the data."""
    ys, us, _ = swingup_data(cart, 0.1, steps=60)
    ys[35, 1] += 0.05
    ideal = _run(_mhe(cart, "ideal", gate=False, loss="huber"), ys, us)
    rti = _run(_mhe(cart, "rti", gate=False, loss="huber"), ys, us)
    assert np.max(np.abs(rti.p_hat[40:] - ideal.p_hat[40:])) < 5e-4
    assert np.max(np.abs(rti.x_hat[40:] - ideal.x_hat[40:])) < 2e-4


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_parameter_bounds_come_from_the_system_and_explicit_ones_win(cart, mode):
    """Frictionless plant, noisy data: an estimator of a System without declared bounds goes
    below zero; the cart-pendulum's mu >= 0 holds exactly; explicit bounds win."""
    ys, us, _ = swingup_data(cart, 0.0, steps=40, noise=3e-3, seed=2)
    kw = dict(p_init=[0.0], meas_std=3e-3)
    free = _run(_mhe(replace(cart, p_min=None), mode, **kw), ys, us).p_hat[:, 0]
    bounded = _run(_mhe(cart, mode, **kw), ys, us).p_hat[:, 0]
    assert free.min() < 0 and bounded.min() == 0.0
    y1, u1, _ = swingup_data(cart, 0.1, steps=40)
    box = _run(_mhe(cart, mode, p_bounds={"mu": (0.0, 0.08)}, p_init=[0.0]), y1, u1).p_hat[:, 0]
    assert box.max() == 0.08 and box.min() >= 0.0
    with pytest.raises(ValueError, match="outside the bounds"):
        _mhe(cart, mode, p_bounds={"mu": (0.2, 1.0)})
    with pytest.raises(ValueError, match=r"p_bounds names \['kappa'\], which are not estimated"):
        _mhe(cart, mode, p_bounds={"kappa": (0, 1)})


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_param_rate_max_bounds_every_step_of_the_estimate(cart, mode):
    ys, us, _ = swingup_data(cart, 0.1, steps=40)
    ys[30] = ys[29]  # a stale sample (gate off: it is fitted)
    rate = 0.005
    p = _run(_mhe(cart, mode, p_init=[0.0], gate=False, param_rate_max=rate), ys, us).p_hat[:, 0]
    free = _run(_mhe(cart, mode, p_init=[0.0], gate=False), ys, us).p_hat[:, 0]
    assert np.max(np.abs(np.diff(p))) <= rate * (1 + 1e-9)
    assert np.max(np.abs(np.diff(free))) > 10 * rate  # without the limit it jumps
    with pytest.raises(ValueError, match="param_rate_max must be 1 positive"):
        _mhe(cart, mode, param_rate_max=0.0)


def test_nis_and_the_covariance_are_the_ekf_recursion_along_the_estimates(cart):
    """Checked against the model's own prediction and Jacobian (CasADi's, of ``System.rk4``):
    ``P_pred = A P A' + Q``, ``S = H P_pred H' + R``, ``nis = nu' S^-1 nu``, then Joseph's update."""
    ys, us, _ = swingup_data(cart, 0.1, steps=30)
    est = _mhe(cart, substeps=2)
    r = est.update(ys[0])
    for k in range(25):
        r = est.update(ys[k + 1], us[k])
    P, x, p = est.covariance, r.x_hat, r.p_hat
    z, u = ca.SX.sym("z", 5), ca.SX.sym("u", 1)
    f = ca.vertcat(cart.rk4(DT, 2)(z[:4], u, z[4]), z[4])
    fz = ca.Function("f", [z, u], [f, ca.jacobian(f, z)])
    zp, A = (np.array(v) for v in fz(np.r_[x, p], us[25]))
    Q = np.diag([1e-12] * 4 + [1e-6])  # process noise floor 1e-6 and param_walk_std 1e-3, squared
    P_pred = A @ P @ A.T + Q
    S = P_pred[:4, :4] + 1e-6 * np.eye(4)
    nu = ys[26] - zp.ravel()[:4]
    r = est.update(ys[26], us[25])
    assert r.nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-6) and r.nis_dof == 4
    K = np.linalg.solve(S, P_pred[:4]).T
    IKH = np.eye(5) - K @ np.eye(5)[:4]
    np.testing.assert_allclose(est.covariance, IKH @ P_pred @ IKH.T + 1e-6 * K @ K.T, rtol=1e-6, atol=1e-18)


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_the_filtered_arrival_update_takes_the_estimate_made_when_the_node_was_the_newest(cart, mode):
    ys, us, _ = swingup_data(cart, 0.1, steps=30)
    N = 5
    est = _mhe(cart, mode, horizon=N)  # the default: filtered
    smoothed = _mhe(cart, mode, horizon=N, arrival_update="smoothed")
    made = [est.update(ys[0]).x_hat]
    smoothed.update(ys[0])
    for k in range(30):
        made.append(est.update(ys[k + 1], us[k]).x_hat)
        smoothed.update(ys[k + 1], us[k])
        if k + 1 >= N:  # the window [k+1-N, k+1] slid: its prior is at node k+2-N, as estimated then
            np.testing.assert_array_equal(est.x_prior, made[k + 2 - N])
    assert np.max(np.abs(smoothed.x_prior - est.x_prior)) > 1e-6  # the smoothed prior is another one


def test_bad_robustness_options_are_named(cart):
    with pytest.raises(ValueError, match="loss must be 'l2' or 'huber'"):
        _mhe(cart, loss="l1")
    with pytest.raises(ValueError, match="huber_threshold must be a positive number"):
        _mhe(cart, loss="huber", huber_threshold=0.0)
    with pytest.raises(ValueError, match=r"gate_probability must be in \(0, 1\)"):
        _mhe(cart, gate_probability=1.0)
    with pytest.raises(ValueError, match="gate_reopen must be a whole number"):
        _mhe(cart, gate_reopen=0)
    with pytest.raises(ValueError, match="arrival_update must be 'smoothed' or 'filtered'"):
        _mhe(cart, arrival_update="smooth")


def _pushed_data(cart, k_push: int, kick: float, steps: int = 50, seed: int = 3):
    """The swing-up data with the pendulum's velocity kicked by ``kick`` rad/s at sample ``k_push``
    (a push: the plant's state jumps, which exact dynamics from before it cannot follow)."""
    from ocrl.ocp.problems.swingup import solve_swingup

    u = np.asarray(solve_swingup(0.1).u)
    rng = np.random.default_rng(seed)
    xs = [np.array([0.0, np.pi, 0.0, 0.0])]
    for k in range(steps):
        xs.append(cart.simulate(xs[-1], u[k], DT, p=[0.1]))
        if k + 1 == k_push:  # the state at sample k_push is the pushed one (and so its measurement)
            xs[-1] = xs[-1] + [0.0, 0.0, 0.0, kick]
    xs = np.array(xs)
    return xs + rng.normal(0, 1e-3, xs.shape), u[:steps], xs


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_after_a_push_the_window_restarts_instead_of_fitting_the_jump_with_the_parameter(cart, mode):
    """A push of 2 rad/s mid swing-up: the gate rejects gate_reopen samples, then re-opens with the
    window restarted at the first of them, so the friction estimate stays near the plant's and the
    state estimate follows the measurements (an arrival cost kept from before the push made a
    damping of 30 times the plant's out of it)."""
    ys, us, xs = _pushed_data(cart, k_push=30, kick=2.0)
    est = _mhe(cart, mode)
    traj = est.estimate_batch(ys, us)
    assert est.gate_reopenings == 1 and est.rejections == est.gate_reopen
    assert list(traj.measurement[30 : 30 + est.gate_reopen]) == ["rejected"] * est.gate_reopen
    after = slice(30 + est.gate_reopen, None)
    assert np.max(np.abs(traj.p_hat[after, 0] - 0.1)) < 0.02
    assert np.max(np.abs(traj.x_hat[after] - xs[after])) < 0.05  # the measurements' noise is 1e-3
    assert est.restarts == 0


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_a_frozen_sensor_is_rejected_however_long_it_stays_frozen(cart, mode):
    """Ten samples equal to the last good one while the pendulum swings: a frozen sensor, not a
    changed plant, so the gate never re-opens on them; the estimator predicts through and takes
    the sensor back when it moves again."""
    ys, us, xs = swingup_data(cart, 0.1, steps=45)
    frozen = ys.copy()
    frozen[20:30] = ys[19]
    est = _mhe(cart, mode)
    traj = est.estimate_batch(frozen, us)
    assert list(traj.measurement[20:30]) == ["rejected"] * 10
    assert est.gate_reopenings == 0 and est.rejections == 10
    assert all(r.info.get("repeated") for r in traj.results[20:30])
    assert set(traj.measurement[30:]) == {"ok"}
    assert abs(traj.p_hat[-1, 0] - 0.1) < 0.01


def test_an_estimate_at_which_the_model_blows_up_is_given_up_for_the_initial_one(cart):
    """Started (reset) at a friction the model cannot integrate (RK4 at 0.05 s with mu = 1e4 is
    unstable: non-finite numbers), every Gauss-Newton step would fail; after LOST_AFTER of them the
    real-time MHE starts again from the constructor's parameters and estimates the plant's
    friction. (The ideal mode's IPOPT walks out of it by itself: 1e4 -> 2.7 -> 0.37 ... -> 0.1.)"""
    from ocrl.estimation.mhe import LOST_AFTER

    ys, us, _ = swingup_data(cart, 0.1, steps=45)
    est = _mhe(cart, "rti", substeps=1)
    est.reset(p0=[1e4])
    results = [est.update(ys[0])]
    results += [est.update(ys[k + 1], us[k]) for k in range(45)]
    assert est.restarts == 1
    k = next(i for i, r in enumerate(results) if r.info.get("restarted"))
    assert not any(r.success for r in results[k - LOST_AFTER + 1 : k + 1])  # the failures that gave it up
    assert all(r.success for r in results[k + 1 :])
    assert abs(results[-1].p_hat[0] - 0.1) < 0.01
    est.reset()  # a new run starts from the constructor's parameters, not from the last estimate
    assert est.p_hat.tolist() == [0.1] and est.restarts == 0
