"""Controller protocol, simple controllers and LQR: checked against scipy and closed forms."""

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
import scipy.signal

from ocrl.models.system import System
from ocrl.ocp.closed_loop import simulate_closed_loop
from ocrl.ocp.controller import (
    STANDARD_STATS,
    ConstantController,
    Controller,
    ControllerBase,
    LinearFeedback,
    check_controller,
    wrap_angles,
)
from ocrl.ocp.lqr import LQRController, discretize, dlqr, linearize

Q_CART = np.diag([2.0, 1.0, 0.2, 0.5])
R_CART = np.array([[5e-4]])


def double_integrator(mass: float = 2.0) -> System:
    """A free point mass on a rail, ``sdd = F / m`` (no gravity along the rail)."""
    model = pin.Model()
    model.gravity = pin.Motion(np.zeros(6))
    j = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "rail")
    model.appendBodyToJoint(j, pin.Inertia(mass, np.zeros(3), 1e-3 * np.eye(3)), pin.SE3.Identity())
    return System(
        name="double_integrator",
        pin_model=model,
        actuation=lambda q, v, u, p, cat: cat([u[0]]),
        state_names=("s", "sd"),
        control_names=("F",),
        param_names=(),
        p0=np.zeros(0),
        u_min=[-10.0],
        u_max=[10.0],
        x_min=[-np.inf, -np.inf],
        x_max=[np.inf, np.inf],
    )


# ---------------------------------------------------------------------- protocol and simple controllers


def test_protocol_is_structural():
    class Plain:
        stats = {"status": "ok", "success": True, "iterations": 0, "feedback_ms": 0.0}

        def reset(self, x0):
            pass

        def __call__(self, x, t):
            return np.zeros(1)

    assert isinstance(Plain(), Controller)
    assert isinstance(ConstantController([1.0]), Controller)
    assert isinstance(LinearFeedback(np.ones((1, 2))), Controller)
    assert not isinstance(lambda x, t: x, Controller)
    check_controller(Plain())
    with pytest.raises(TypeError, match="reset.*stats"):
        check_controller(lambda x, t: x)


def test_constant_controller_and_stats_keys():
    c = ConstantController([3.0, -1.0])
    c.reset(np.zeros(4))
    assert c.stats["status"] == "reset"
    u = c(np.zeros(4), 0.0)
    np.testing.assert_array_equal(u, [3.0, -1.0])
    u[0] = 99.0  # the returned array is a copy
    np.testing.assert_array_equal(c(np.zeros(4), 0.05), [3.0, -1.0])
    st = c.stats
    assert st["status"] == "ok" and st["success"] is True and st["iterations"] == 0
    # the one stats vocabulary: a controller without a preparation phase reports it as 0
    assert set(STANDARD_STATS) <= set(st) and st["preparation_ms"] == 0.0 and st["measurement"] == "ok"
    with pytest.raises(ValueError, match="finite"):
        ConstantController([np.nan])


def test_linear_feedback_formula_clipping_and_wrap():
    K = np.array([[1.0, 2.0, 0.5]])
    lf = LinearFeedback(K, x_ref=[1.0, 0.0, 0.0], u_ref=[0.5], u_min=[-2.0], u_max=[2.0], wrap=(1,))
    x = np.array([1.2, 0.1, -0.4])
    np.testing.assert_allclose(lf(x, 0.0), 0.5 - K @ (x - [1.0, 0.0, 0.0]))
    assert lf.stats["saturated"] is False
    # a full turn of the wrapped angle changes nothing
    np.testing.assert_allclose(lf(x + [0, 2 * np.pi, 0], 0.0), lf(x, 0.0))
    np.testing.assert_allclose(lf(x + [0, -4 * np.pi, 0], 0.0), lf(x, 0.0))
    # saturation
    assert lf([10.0, 0.0, 0.0], 0.0).tolist() == [-2.0]
    assert lf.stats["saturated"] is True and lf.stats["status"] == "saturated" and lf.stats["success"] is True
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        lf([1.0, 2.0], 0.0)
    # a missing entry is data: with no model to predict it, its last finite value (10) is held
    u_nan = lf([np.nan, 0.5, 0.0], 0.0)
    assert lf.stats["measurement"] == "partial" and lf.stats["success"] is True
    np.testing.assert_array_equal(u_nan, lf([10.0, 0.5, 0.0], 0.0))
    lf.reset([1.0, 0.0, 0.0])  # nothing measured yet: the reset state is what is known
    np.testing.assert_array_equal(lf([np.inf, np.nan, -np.inf], 0.0), lf([1.0, 0.0, 0.0], 0.0))
    lf.reset()
    assert lf([np.nan, np.nan, np.nan], 0.0).tolist() == [0.0]  # nothing known: the last control (none: 0)
    assert lf.stats["status"] == "measurement_missing" and lf.stats["success"] is False


def test_wrap_angles_interval():
    d = np.array([np.pi, -np.pi, 3 * np.pi / 2, -3 * np.pi / 2, 0.3, 7.0])
    w = wrap_angles(d, range(6))
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(d), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(d), atol=1e-12)
    np.testing.assert_allclose(w[:2], [np.pi, np.pi])


def test_controller_base_phases_and_nonfinite_control():
    class Rti(ControllerBase):
        def __init__(self):
            super().__init__(nu=1, nx=2)
            self.prepared = 0

        def _compute(self, x, t):
            self.set_status("solved", success=True, iterations=1, kkt=1e-3)
            return np.array([np.nan]) if t > 0.5 else np.array([x[0]])

        def _prepare(self, x, t, u):
            self.prepared += 1

    c = Rti()
    c.reset([0.0, 0.0])
    c([1.0, 0.0], 0.0)
    st = c.stats
    assert st["status"] == "solved" and st["iterations"] == 1 and st["kkt"] == 1e-3
    assert {"feedback_ms", "preparation_ms"} <= set(st) and c.prepared == 1
    c([1.0, 0.0], 1.0)
    assert c.stats["success"] is False and c.stats["status"] == "nonfinite_control"


# ---------------------------------------------------------------------- linearization and discretization


def test_linearize_double_integrator_closed_form():
    m = 2.0
    sys_ = double_integrator(m)
    A, B = linearize(sys_, [0.3, -1.0], [4.0])
    np.testing.assert_allclose(A, [[0, 1], [0, 0]], atol=1e-12)
    np.testing.assert_allclose(B, [[0], [1 / m]], atol=1e-12)
    dt = 0.1
    Ad, Bd = discretize(A, B, dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(Bd, [[dt**2 / (2 * m)], [dt / m]], atol=1e-12)


def test_linearize_cart_matches_finite_differences(cart):
    x, u = np.array([0.2, 0.4, -0.3, 0.7]), np.array([12.0])
    A, B = linearize(cart, x, u, p=[0.1])
    f = lambda x_, u_: np.array(cart.ode(x_, u_, [0.1])).ravel()  # noqa: E731
    h = 1e-6
    A_fd = np.column_stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(4)])
    B_fd = ((f(x, u + h) - f(x, u - h)) / (2 * h)).reshape(4, 1)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6)


def test_discretize_matches_scipy_cont2discrete(cart):
    A, B = linearize(cart, np.zeros(4), np.zeros(1))
    for dt in (0.01, 0.05, 0.3):
        Ad, Bd = discretize(A, B, dt)
        ref = scipy.signal.cont2discrete((A, B, np.eye(4), np.zeros((4, 1))), dt, method="zoh")
        np.testing.assert_allclose(Ad, ref[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Bd, ref[1], rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        discretize(A, B, 0.0)


# ---------------------------------------------------------------------- LQR


def test_dlqr_scalar_closed_form():
    a, b, q, r = 1.2, 0.5, 2.0, 0.3
    K, P = dlqr([[a]], [[b]], [[q]], [[r]])
    # P = q + a^2 P - a^2 b^2 P^2 / (r + b^2 P)  <=>  b^2 P^2 + (r (1 - a^2) - q b^2) P - q r = 0
    c1 = r * (1 - a**2) - q * b**2
    P_ref = (-c1 + np.sqrt(c1**2 + 4 * b**2 * q * r)) / (2 * b**2)
    K_ref = a * b * P_ref / (r + b**2 * P_ref)
    np.testing.assert_allclose(P, [[P_ref]], rtol=1e-10)
    np.testing.assert_allclose(K, [[K_ref]], rtol=1e-10)
    assert abs(a - b * K_ref) < 1


def test_lqr_gain_and_riccati_match_scipy(cart):
    dt = 0.05
    lqr = LQRController(cart, Q_CART, R_CART, dt, wrap=(1,))
    A, B = linearize(cart, np.zeros(4), np.zeros(1))
    Ad = scipy.linalg.expm(A * dt)
    # ZOH input matrix by quadrature of expm(A s) B over [0, dt] (independent of the block trick)
    s = np.linspace(0, dt, 2001)
    Bd = np.trapezoid(np.stack([scipy.linalg.expm(A * si) @ B for si in s]), s, axis=0)
    np.testing.assert_allclose(lqr.Bd, Bd, rtol=1e-6, atol=1e-9)
    P_ref = scipy.linalg.solve_discrete_are(lqr.Ad, lqr.Bd, Q_CART, R_CART)
    K_ref = np.linalg.solve(R_CART + lqr.Bd.T @ P_ref @ lqr.Bd, lqr.Bd.T @ P_ref @ lqr.Ad)
    np.testing.assert_allclose(lqr.P, P_ref, rtol=1e-8)
    np.testing.assert_allclose(lqr.K, K_ref, rtol=1e-8)
    np.testing.assert_allclose(lqr.Ad, Ad, rtol=1e-10, atol=1e-12)
    assert np.all(np.abs(lqr.poles) < 1)
    e = np.array([0.1, 0.2, 0.0, -0.1])
    assert lqr.cost_to_go(e) == pytest.approx(e @ P_ref @ e, rel=1e-8)


def test_lqr_balances_cart_pendulum_from_tilt(cart):
    lqr = LQRController(cart, Q_CART, R_CART, 0.05, wrap=(1,))
    res = simulate_closed_loop(cart, lqr, [0.0, 0.2, 0.0, 0.0], duration=6.0, dt=0.05)
    assert np.linalg.norm(res.x[-1]) < 1e-3
    assert np.max(np.abs(res.x[-20:, 1])) < 0.01
    assert res.violations["total"] == 0 and res.violations["controls"]["F"] == 0
    assert res.failures == 0
    assert np.all(np.abs(res.u) <= 150.0)
    # the same start a full turn later: the wrap makes LQR balance it at phi = 2 pi
    res2 = simulate_closed_loop(cart, lqr, [0.0, 0.2 + 2 * np.pi, 0.0, 0.0], duration=6.0, dt=0.05)
    np.testing.assert_allclose(res2.x[:, 1] - 2 * np.pi, res.x[:, 1], atol=1e-9)


def test_lqr_rejects_non_equilibrium_and_bad_weights(cart):
    with pytest.raises(ValueError, match="not an equilibrium"):
        LQRController(cart, Q_CART, R_CART, 0.05, x_eq=[0.0, 0.3, 0.0, 0.0])
    with pytest.raises(ValueError, match="R must be positive definite"):
        LQRController(cart, Q_CART, [[0.0]], 0.05)
    with pytest.raises(ValueError, match="Q must be"):
        LQRController(cart, np.eye(3), R_CART, 0.05)
    with pytest.raises(ValueError, match="dt"):
        LQRController(cart, Q_CART, R_CART, -0.05)
    # hanging down is an equilibrium too (stable already; LQR must still give a stable loop)
    down = LQRController(cart, Q_CART, R_CART, 0.05, x_eq=[0.0, np.pi, 0.0, 0.0], wrap=(1,))
    assert np.all(np.abs(down.poles) < 1)
