"""Moving horizon estimation of the cart-pendulum friction (issue 5): ideal and real-time modes."""

import numpy as np
import pytest

from ocrl import models
from ocrl.estimation.mhe import MovingHorizonEstimator
from ocrl.ocp.problems.swingup import solve_swingup
from ocrl.ocp.qp import QPResult


@pytest.fixture(scope="module")
def cart():
    return models.get_system("cart_pendulum")


def _bar(mu: float) -> float:
    """The issue's accuracy bar for the friction estimate."""
    return max(0.1 * mu, 0.005)


def _data(cart, mu, measure="state", steps=30, seed=0, noise=1e-3):
    """The true plant driven by the OC swing-up controls (rich excitation), measured with noise.

    Returns the measurements (steps+1, ny), the controls (steps, 1) and the true states.
    """
    rng = np.random.default_rng(seed)
    oc = solve_swingup(mu)
    ny = 4 if measure == "state" else 2
    xs = [oc.x[0].copy()]
    for k in range(steps):
        xs.append(cart.simulate(xs[-1], oc.u[k], 0.05, p=[mu]))
    ys = np.array([x[:ny] + rng.normal(0, noise, ny) for x in xs])
    return ys, np.asarray(oc.u[:steps]), np.array(xs)


def _estimator(cart, measure="state", std=1e-3, **kw):
    return MovingHorizonEstimator(
        cart,
        0.05,
        horizon=20,
        estimate=("mu",),
        substeps=2,
        measure=measure,
        meas_std=std,
        p_init=[0.1],
        prior_param_std=1.0,
        **kw,
    )


def _run(cart, mu, measure="state", steps=30, seed=0, std=1e-3, noise=None, **kw):
    """Estimate mu sample by sample on :func:`_data`; the estimator, its last result and the true state."""
    ys, us, xs = _data(cart, mu, measure, steps, seed, std if noise is None else noise)
    est = _estimator(cart, measure, std, **kw)
    r = est.update(ys[0])
    for k in range(steps):
        r = est.update(ys[k + 1], us[k])
    return est, r, xs[-1]


@pytest.mark.parametrize("mu", [0.0, 0.1, 0.2])
@pytest.mark.parametrize("measure", ["state", "positions"])
def test_mhe_estimate_converges_to_the_true_friction(cart, mu, measure):
    est, r, x = _run(cart, mu, measure)
    assert r.success and est.failures == 0
    assert abs(r.p_hat[0] - mu) <= max(0.1 * mu, 0.005)  # the bar
    assert r.p_hat[0] >= -1e-8  # the bound mu >= 0 holds
    assert np.max(np.abs(r.x_hat - x)) < 0.02  # and the state estimate tracks the plant
    assert r.window == 20


@pytest.mark.parametrize("mu", [0.05, 0.15])
def test_mhe_converges_without_measurement_noise(cart, mu):
    _, r, _ = _run(cart, mu, noise=0.0)
    assert abs(r.p_hat[0] - mu) <= max(0.1 * mu, 0.005)


@pytest.mark.parametrize("mode", ["ideal", "rti"])
def test_window_grows_then_slides(cart, mode):
    est = MovingHorizonEstimator(cart, 0.05, horizon=3, estimate=("mu",), mode=mode, codegen=False)
    x = np.array([0.0, 3.0, 0.0, 0.0])
    windows = [est.update(x).window]
    for _ in range(5):
        x = cart.simulate(x, [10.0], 0.05)
        windows.append(est.update(x, [10.0]).window)
    assert windows == [0, 1, 2, 3, 3, 3]


def test_bad_input_is_named(cart):
    with pytest.raises(ValueError, match=r"has no parameter\(s\) \['kappa'\]"):
        MovingHorizonEstimator(cart, 0.05, estimate=("kappa",))
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        MovingHorizonEstimator(cart, 0.05, horizon=0, estimate=("mu",))
    est = MovingHorizonEstimator(cart, 0.05, estimate=("mu",), measure="positions")
    with pytest.raises(ValueError, match=r"measurement y must have 2 entries \(positions\)"):
        est.update(np.zeros(4))
    with pytest.raises(TypeError, match=r"measurement y must be 2 numbers \(positions\), got None"):
        est.update(None)
    with pytest.raises(TypeError, match="must be 2 numbers"):
        est.update(["a", "b"])
    with pytest.raises(TypeError, match=r"mask must be 2 booleans \(True = valid\)"):
        est.update([0.0, 3.0], mask=[1, 0])
    with pytest.raises(ValueError, match="mask must have 2 entries"):
        est.update([0.0, 3.0], mask=[True, False, True])
    # nothing was measured yet: a sample without a valid entry has nothing to start from
    r = est.update([np.nan, np.inf])
    assert r.x_hat is None and r.measurement == "missing" and r.window == -1 and not est.ys
    est.update([0.0, 3.0])
    with pytest.raises(ValueError, match="needs u_prev"):
        est.update([0.0, 3.0])


# ---------------------------------------------------------------------- real-time iteration


@pytest.mark.parametrize("noise", [1e-3, 0.0], ids=["noisy", "noise-free"])
@pytest.mark.parametrize("measure", ["state", "positions"])
@pytest.mark.parametrize("mu", [0.0, 0.1, 0.2])
def test_rti_estimate_converges_to_the_true_friction(cart, mu, measure, noise):
    """One Gauss-Newton step per sample: within the bar by 1.5 s (sample 30) and it stays there."""
    ys, us, xs = _data(cart, mu, measure, steps=60, noise=noise)
    est = _estimator(cart, measure, mode="rti")
    traj = est.estimate_batch(ys, us)
    assert est.failures == 0 and traj.success.all()
    assert np.max(np.abs(traj.p_hat[30:, 0] - mu)) <= _bar(mu)
    assert traj.p_hat.min() >= -1e-8  # the bound mu >= 0 holds
    assert np.max(np.abs(traj.x_hat[30:] - xs[30:])) < 0.02  # the state estimate tracks the plant
    assert traj.window[-1] == 20


@pytest.mark.parametrize("measure", ["state", "positions"])
@pytest.mark.parametrize("mu", [0.0, 0.1, 0.2])
def test_rti_agrees_with_the_ideal_mode_after_convergence(cart, mu, measure):
    """Once converged, one step per sample follows the converged solution of every window.

    The tolerances are far below what the estimate itself can resolve: a tenth of the issue's
    accuracy bar (0.005) for mu and a fifth of the measurement noise (1e-3) for the state.
    """
    ys, us, _ = _data(cart, mu, measure, steps=60)
    ideal = _estimator(cart, measure).estimate_batch(ys, us)
    rti = _estimator(cart, measure, mode="rti").estimate_batch(ys, us)
    assert ideal.success.all() and rti.success.all()
    assert np.max(np.abs(rti.p_hat[30:] - ideal.p_hat[30:])) <= 5e-4
    assert np.max(np.abs(rti.x_hat[30:] - ideal.x_hat[30:])) <= 2e-4


def test_rti_with_process_noise_agrees_with_the_ideal_mode(cart):
    """Soft defects (process noise on the velocities) stay as variables of the condensed QP."""
    ys, us, xs = _data(cart, 0.1, steps=60)
    kw = {"process_std": [0.0, 0.0, 1e-2, 1e-2], "codegen": False}
    ideal = _estimator(cart, **kw).estimate_batch(ys, us)
    rti = _estimator(cart, mode="rti", **kw).estimate_batch(ys, us)
    assert rti.failures == 0 and np.max(np.abs(rti.p_hat[30:, 0] - 0.1)) <= _bar(0.1)
    assert np.max(np.abs(rti.p_hat[30:] - ideal.p_hat[30:])) <= 5e-4
    assert np.max(np.abs(rti.x_hat[30:] - ideal.x_hat[30:])) <= 2e-4


def test_rti_padding_gives_the_short_window_step(cart):
    """While the window grows, the padded nodes after the last measurement change nothing.

    Over the first 6 samples a 20-sample window (20 down to 15 padded nodes) and a 5-sample one
    (5 down to 0) solve the same condensed QPs, so they agree up to rounding, not just closely
    (1e-8 leaves room for rounding; here they are in fact bitwise equal).
    """
    ys, us, _ = _data(cart, 0.1, steps=20)
    short = MovingHorizonEstimator(
        cart,
        0.05,
        horizon=5,
        estimate=("mu",),
        substeps=2,
        p_init=[0.1],
        prior_param_std=1.0,
        mode="rti",
        codegen=False,
    )
    a = short.estimate_batch(ys, us)
    b = _estimator(cart, mode="rti", codegen=False).estimate_batch(ys, us)
    np.testing.assert_allclose(a.p_hat[:6], b.p_hat[:6], rtol=0, atol=1e-8)
    np.testing.assert_allclose(a.x_hat[:6], b.x_hat[:6], rtol=0, atol=1e-8)


def test_rti_qp_failure_keeps_the_previous_estimate_and_is_counted(cart, monkeypatch):
    ys, us, _ = _data(cart, 0.1, steps=40)
    est = _estimator(cart, mode="rti")
    prev = est.update(ys[0])
    for k in range(25):
        prev = est.update(ys[k + 1], us[k])
    failed = QPResult(np.full(5, np.nan), np.zeros(1), False, "PROXQP_MAX_ITER_REACHED", 200, 0.0)
    monkeypatch.setattr(est._qp, "solve", lambda *args, **kw: failed)
    r = est.update(ys[26], us[25])
    assert not r.success and r.status == "qp_failed:PROXQP_MAX_ITER_REACHED" and est.failures == 1
    np.testing.assert_array_equal(r.p_hat, prev.p_hat)
    np.testing.assert_array_equal(r.x_hat, prev.x_hat)
    np.testing.assert_array_equal(est.p, [prev.p_hat[0]])
    # a QP that claims success with a non-finite step is a failure too
    nan_step = QPResult(np.full(5, np.nan), np.zeros(1), True, "PROXQP_SOLVED", 3, 0.0)
    monkeypatch.setattr(est._qp, "solve", lambda *args, **kw: nan_step)
    r = est.update(ys[27], us[26])
    assert not r.success and r.status == "nonfinite_step" and est.failures == 2
    np.testing.assert_array_equal(r.p_hat, prev.p_hat)
    monkeypatch.undo()  # the real QP again: the estimator carries on from the kept guess
    for k in range(27, 40):
        r = est.update(ys[k + 1], us[k])
    assert r.success and est.failures == 2
    assert abs(r.p_hat[0] - 0.1) <= _bar(0.1)


# ---------------------------------------------------------------------- batch API


def test_estimate_batch_is_the_update_loop(cart):
    ys, us, _ = _data(cart, 0.1, steps=25)
    est = _estimator(cart, mode="rti")
    traj = est.estimate_batch(ys, us)
    assert traj.x_hat.shape == (26, 4) and traj.p_hat.shape == (26, 1) and traj.success.shape == (26,)
    assert traj.window.tolist() == list(range(21)) + [20] * 5
    loop = _estimator(cart, mode="rti")
    p = [loop.update(ys[0]).p_hat[0]] + [loop.update(ys[k + 1], us[k]).p_hat[0] for k in range(25)]
    np.testing.assert_array_equal(traj.p_hat[:, 0], p)
    # every call starts afresh
    np.testing.assert_array_equal(est.estimate_batch(ys, us).p_hat, traj.p_hat)


def test_estimate_batch_bad_input_is_named(cart):
    est = MovingHorizonEstimator(cart, 0.05, horizon=20, estimate=("mu",))
    with pytest.raises(ValueError, match=r"horizon N=20 samples is longer than the data \(K=5 samples\)"):
        est.estimate_batch(np.zeros((6, 4)), np.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"ys must have shape \(K\+1, 4\) \(state measurements\), got shape \(6, 2\)"):
        est.estimate_batch(np.zeros((6, 2)), np.zeros((5, 1)))
    with pytest.raises(
        ValueError, match=r"us must have shape \(K, nu\) = \(25, 1\) for ys of shape \(26, 4\), got \(24, 1\)"
    ):
        est.estimate_batch(np.zeros((26, 4)), np.zeros((24, 1)))
