"""Missing and partial measurements are data: each estimator against something independent of its
own bookkeeping (the pre-change MHE, an estimator that measures fewer entries, the model's own
prediction, a batch least-squares fit, filterpy on the reduced H and R)."""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy.optimize import least_squares
from support import swingup_data

from ocrl.estimation import ExtendedKalmanEstimator, MovingHorizonEstimator, UnscentedKalmanEstimator
from ocrl.estimation.mhe import MEASUREMENT_STATUS

DT = 0.05
MHE = dict(horizon=20, estimate=("mu",), substeps=2, meas_std=1e-3, prior_param_std=1.0)


def _mhe(cart, mode, **kw):
    return MovingHorizonEstimator(cart, DT, mode=mode, **{**MHE, "p_init": [0.1], **kw})


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_with_every_measurement_valid_the_mhe_is_the_one_before_missing_data_and_gating(cart, mode):
    """Recorded with the implementation of commit 93cc34f on the same data (the file says how).
    The real-time mode is the same arithmetic (bit for bit here); the ideal mode's NLP now takes
    the weights as a parameter, which changes the last bits IPOPT sees."""
    ref = json.loads((Path(__file__).parent / "data" / "mhe_reference.json").read_text())
    ys, us = np.array(ref["ys"]), np.array(ref["us"])
    for gate in (True, False):  # clean data: the gate rejects nothing and changes nothing
        est = _mhe(cart, mode, gate=gate, arrival_update="smoothed")  # the one before had only this
        traj = est.estimate_batch(ys, us)
        tol = 1e-12 if mode == "rti" else 1e-9
        np.testing.assert_allclose(traj.p_hat[:, 0], ref[mode]["p_hat"], rtol=0, atol=tol)
        np.testing.assert_allclose(traj.x_hat, ref[mode]["x_hat"], rtol=0, atol=tol)
        assert est.rejections == 0 and set(traj.measurement) == {"ok"}
        assert np.isnan(traj.nis[0]) and traj.nis_dof[0] == 0 and np.all(traj.nis_dof[1:] == 4)


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_a_partial_measurement_is_an_mhe_that_measures_only_those_entries(cart, mode):
    """Velocities missing at every sample (mask) = an MHE built with ``measure="positions"``:
    another compiled window, the same estimate."""
    ys, us, _ = swingup_data(cart, 0.1, steps=40)
    positions = _mhe(cart, mode, measure="positions").estimate_batch(ys[:, :2], us)
    masks = np.tile([True, True, False, False], (len(ys), 1))
    masked = _mhe(cart, mode).estimate_batch(ys, us, masks=masks)
    np.testing.assert_allclose(masked.p_hat, positions.p_hat, rtol=0, atol=1e-10)
    np.testing.assert_allclose(masked.x_hat, positions.x_hat, rtol=0, atol=1e-10)
    np.testing.assert_allclose(masked.nis[1:], positions.nis[1:], rtol=1e-9)
    assert set(masked.measurement) == {"partial"} and np.all(masked.nis_dof[1:] == 2)
    # NaN velocities are the same as a mask
    nan_v = ys.copy()
    nan_v[:, 2:] = np.nan
    np.testing.assert_array_equal(_mhe(cart, mode).estimate_batch(nan_v, us).p_hat, masked.p_hat)


def _batch_fit(cart, ys, us, k, p_init=0.0):
    """The MHE's problem while its window still holds every sample (k < N), posed independently:
    least squares in ``(x_0, mu)`` over the model's rollout (exact dynamics, RK4 with 2 substeps),
    the prior ``x_0 ~ N(y_0, 0.1^2)``, ``mu ~ N(p_init, 1)``, and the finite entries of ``y_0..y_k``."""
    F = cart.rk4(DT, 2)

    def rollout(z):
        xs = [z[:4]]
        for i in range(k):
            xs.append(np.array(F(xs[-1], us[i], [z[4]])).ravel())
        return np.array(xs)

    def residuals(z):
        X = rollout(z)
        valid = np.isfinite(ys[: k + 1])
        meas = (np.where(valid, ys[: k + 1], 0.0) - X)[valid] / 1e-3
        return np.concatenate([(z - np.r_[ys[0], p_init]) / np.r_[np.full(4, 0.1), 1.0], meas])

    sol = least_squares(residuals, np.r_[ys[0], p_init], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return rollout(sol.x)[-1], sol.x[4]


@pytest.mark.parametrize("mode", ["ideal", "rti"])
def test_a_missing_sample_is_the_models_prediction_and_stays_unweighted_in_the_window(cart, mode):
    ys, us, _ = swingup_data(cart, 0.1, steps=16)
    ys[6] = np.nan  # all missing
    ys[9, 1] = np.nan  # one entry missing
    ys[12, 2:] = np.inf
    est = MovingHorizonEstimator(cart, DT, mode=mode, **{**MHE, "p_init": [0.0]})
    F = cart.rk4(DT, 2)
    prev = est.update(ys[0])
    for k in range(1, 17):
        r = est.update(ys[k], us[k - 1])
        if k == 6:  # predict only: the model from the previous estimate, the parameter kept
            assert r.measurement == "missing" and r.success and np.isnan(r.nis) and r.nis_dof == 0
            np.testing.assert_allclose(r.x_hat, np.array(F(prev.x_hat, us[5], prev.p_hat)).ravel(), rtol=0, atol=1e-14)
            np.testing.assert_array_equal(r.p_hat, prev.p_hat)
        if k in (9, 12):
            assert r.measurement == "partial" and r.nis_dof == (3 if k == 9 else 2)
        if k in (8, 12, 16):  # the window holds the gap: the batch fit without those entries
            x_ref, mu_ref = _batch_fit(cart, ys, us, k)
            tol = 1e-8 if mode == "ideal" else 5e-7  # one Gauss-Newton step per sample converges to it
            assert abs(r.p_hat[0] - mu_ref) < tol and np.max(np.abs(r.x_hat - x_ref)) < tol
        prev = r
    # a mask of False entries is the same as NaN
    masks = np.isfinite(ys)
    again = MovingHorizonEstimator(cart, DT, mode=mode, **{**MHE, "p_init": [0.0]})
    y0 = np.where(masks, ys, 123.0)
    last = again.update(y0[0], mask=masks[0])
    for k in range(1, 17):
        last = again.update(y0[k], us[k - 1], mask=masks[k])
    np.testing.assert_array_equal(last.p_hat, r.p_hat)
    np.testing.assert_array_equal(last.x_hat, r.x_hat)


@pytest.mark.parametrize("mode", ["rti", "ideal"])
def test_missing_samples_do_not_stop_the_estimate_and_the_window_slides_over_them(cart, mode):
    ys, us, xs = swingup_data(cart, 0.1, steps=60)
    ys[[25, 26, 40]] = np.nan
    ys[33, 0] = np.nan
    traj = _mhe(cart, mode).estimate_batch(ys, us)
    assert traj.success.all() and list(traj.measurement[[25, 26, 33, 40]]) == ["missing", "missing", "partial",
                                                                             "missing"]
    assert np.max(np.abs(traj.p_hat[30:, 0] - 0.1)) <= 0.01 and np.max(np.abs(traj.x_hat[30:] - xs[30:])) < 0.02


def test_the_first_sample_needs_a_valid_entry_or_a_prior(cart):
    est = _mhe(cart, "rti")
    r = est.update(np.full(4, np.nan))
    assert r.x_hat is None and r.status == "not_started" and r.measurement == "missing" and r.window == -1
    assert est.covariance is None
    r = est.update([0.1, 3.0, np.nan, np.nan])  # starts: the missing entries' prior is 0
    assert r.window == 0 and r.measurement == "partial" and est.covariance.shape == (5, 5)
    est.reset(x0=[0.0, np.pi, 0.0, 0.0])
    r = est.update(np.full(4, np.nan))  # a prior: the window starts at it
    assert r.window == 0 and r.measurement == "missing"
    np.testing.assert_array_equal(r.x_hat, [0.0, np.pi, 0.0, 0.0])
    assert set(MEASUREMENT_STATUS) == {"ok", "partial", "missing", "rejected"}


# ---------------------------------------------------------------------- Kalman filters


def _ekf(cart, cls=ExtendedKalmanEstimator, **kw):
    return cls(cart, DT, **{"estimate": ("mu",), "substeps": 2, "meas_std": 1e-3, "param_std": 3e-3, "p_init": [0.0],
                            **kw})


def test_the_ekf_update_with_rows_dropped_is_filterpys_on_the_reduced_h_and_r(cart):
    ys, us, _ = swingup_data(cart, 0.1, steps=12)
    est = _ekf(cart)
    est.update(ys[0])
    for k in range(10):
        est.update(ys[k + 1], us[k])
    x, P = est.kf.x.copy(), est.kf.P.copy()
    mask = np.array([True, False, False, True])
    r = est.update(ys[11], us[10], mask=mask)
    # the reference: filterpy's own EKF (dim_z = 2) after the same prediction, built here
    z, u = ca.SX.sym("z", 5), ca.SX.sym("u", 1)
    f = ca.vertcat(cart.rk4(DT, 2)(z[:4], u, z[4]), z[4])
    fz = ca.Function("f", [z, u], [f, ca.jacobian(f, z)])
    ref = ExtendedKalmanFilter(dim_x=5, dim_z=2)
    xp, A = (np.array(v) for v in fz(x, us[10]))
    ref.x = xp.ravel()
    ref.P = A @ P @ A.T + est.Q
    H = np.eye(5)[[0, 3]]
    ref.update(ys[11][mask], HJacobian=lambda _x: H, Hx=lambda xx: H @ xx, R=np.diag([1e-6, 1e-6]))
    np.testing.assert_allclose(est.kf.x, ref.x, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(est.covariance, ref.P, rtol=1e-9, atol=1e-16)
    assert r.measurement == "partial" and r.nis_dof == 2
    assert r.nis == pytest.approx(float(ref.y @ np.linalg.solve(ref.S, ref.y)), rel=1e-9)


@pytest.mark.parametrize("cls", [ExtendedKalmanEstimator, UnscentedKalmanEstimator])
def test_kalman_filters_with_velocities_missing_are_the_filters_that_measure_positions(cart, cls):
    ys, us, _ = swingup_data(cart, 0.1, steps=30)
    pos, masked = _ekf(cart, cls, measure="positions"), _ekf(cart, cls)
    for k in range(31):
        u = None if k == 0 else us[k - 1]
        a, b = pos.update(ys[k, :2], u), masked.update(ys[k], u, mask=np.array([True, True, False, False]))
        np.testing.assert_allclose(b.x_hat, a.x_hat, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(b.p_hat, a.p_hat, rtol=1e-9, atol=1e-12)
        assert b.measurement == "partial" and (k == 0 or b.nis == pytest.approx(a.nis, rel=1e-7))


@pytest.mark.parametrize("cls", [ExtendedKalmanEstimator, UnscentedKalmanEstimator])
def test_a_kalman_filter_predicts_through_a_missing_sample(cart, cls):
    ys, us, _ = swingup_data(cart, 0.1, steps=12)
    est, pred = _ekf(cart, cls), _ekf(cart, cls)
    for k in range(11):
        u = None if k == 0 else us[k - 1]
        est.update(ys[k], u)
        pred.update(ys[k], u)
    r = est.update(np.full(4, np.nan), us[10])
    pred._predict(us[10])  # the filter's own prediction, no update
    assert r.measurement == "missing" and np.isnan(r.nis) and r.success
    np.testing.assert_array_equal(est.kf.x, pred.kf.x)
    np.testing.assert_array_equal(est.covariance, pred.kf.P)
    assert est.update(ys[12], us[11]).measurement == "ok"


@pytest.mark.parametrize("cls", [ExtendedKalmanEstimator, UnscentedKalmanEstimator])
def test_a_kalman_filter_starts_at_its_first_valid_entry(cart, cls):
    est = _ekf(cart, cls)
    r = est.update(np.full(4, np.nan))
    assert r.x_hat is None and r.status == "not_started" and r.measurement == "missing"
    r = est.update([0.0, np.pi, np.nan, np.nan])  # no u_prev needed: this is the first sample
    assert r.measurement == "partial" and np.isnan(r.nis) and r.nis_dof == 0
    np.testing.assert_allclose(r.x_hat[:2], [0.0, np.pi], atol=1e-12)


@pytest.mark.parametrize("cls", [ExtendedKalmanEstimator, UnscentedKalmanEstimator])
def test_kalman_filters_keep_the_estimate_inside_the_bounds(cart, cls):
    """Frictionless plant, noisy data: the unbounded filter's estimate goes below zero; the
    default one (the System's mu >= 0) stays at or above it; explicit bounds win."""
    ys, us, _ = swingup_data(cart, 0.0, steps=40, noise=3e-3, seed=2)

    def run(**kw):
        est = _ekf(cart, cls, **kw)
        return np.array([est.update(ys[k], None if k == 0 else us[k - 1]).p_hat[0] for k in range(41)])

    free, bounded = run(p_bounds={"mu": (-np.inf, np.inf)}), run()
    assert free.min() < 0 <= bounded.min()
    explicit = run(p_bounds={"mu": (0.01, 0.02)}, p_init=[0.015])
    assert explicit.min() >= 0.01 and explicit.max() <= 0.02
    with pytest.raises(ValueError, match="p_init .* outside the bounds"):
        _ekf(cart, cls, p_bounds={"mu": (0.05, 1.0)})
    with pytest.raises(TypeError, match="mask must be 4 booleans"):
        _ekf(cart, cls).update(ys[0], mask=[1, 1, 1, 1])
