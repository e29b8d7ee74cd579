"""The real-time iteration with terminal rows on the compiled kernel: swing-ups to a terminal
equality, the kernel's QP step against the NumPy path's, the soft terminal option against a second
QP solver, and the mechanisms that keep a feedback short: no NLP solve after ``reset`` (IPOPT's
calls counted), a lost plan restored in the preparation, a deadline's iteration budget shared by
the fallback QPs. Timings are not asserted here (``benchmarks/perf_rti_terminal.py`` measures them)."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from ocrl import models
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp
from ocrl.ocp.rti import RTIStatus

#: keys every RTI call's stats carry, failed steps included
RTI_STATS = ("status", "success", "iterations", "restored", "deadline_miss", "feedback_ms", "feedback_cpu_ms",
             "preparation_ms", "preparation_cpu_ms", "state_outside_bounds", "terminal_slack_max")


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


@pytest.fixture
def ipopt_calls(monkeypatch):
    """Every IPOPT solve in this test, wherever it is started, with whether it ran inside a
    controller call (``RealTimeIteration.__call__``) or outside (``reset``)."""
    calls = []
    inside = {"depth": 0}
    solve, call = IpoptSolver.solve, RealTimeIteration.__call__

    def counting_solve(self, *args, **kwargs):
        calls.append("call" if inside["depth"] else "reset")
        return solve(self, *args, **kwargs)

    def marked_call(self, *args, **kwargs):
        inside["depth"] += 1
        try:
            return call(self, *args, **kwargs)
        finally:
            inside["depth"] -= 1

    monkeypatch.setattr(IpoptSolver, "solve", counting_solve)
    monkeypatch.setattr(RealTimeIteration, "__call__", marked_call)
    return calls


def _pendubot_ocp() -> tuple:
    """The pendubot (example-robot-data's double pendulum, the shoulder driven with +-3 N m, the
    elbow passive; q = 0 upright) swung up from hanging: 4 s horizon of 0.02 s intervals (the
    swing-up with this torque takes about 2.5 s, so the terminal equality is reachable from the
    start), angles weighted 100x the velocities and 1000x the torque (the terminal equality
    carries the goal, the cost shapes the way there)."""
    s = models.from_urdf("double_pendulum", actuated=["joint1"], u_max=[3.0])
    ocp = OCP.from_system(s, horizon=4.0, dt=0.02, x0=[np.pi, 0.0, 0.0, 0.0],
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)),
                          terminal_equality=lambda x: x - ca.DM.zeros(4))
    return s, ocp


def _cart_terminal_ocp(horizon: float = 3.0) -> OCP:
    """The thesis's cart-pendulum swing-up (frozen model: no friction) with 3 s of horizon, as in the other RTI tests
    (the swing-up to the upright takes about 2.5 s), and the upright at the track's centre as a
    terminal equality on top of its cost."""
    return swingup_ocp(0.0, horizon=horizon).replace(terminal_equality=lambda x: x - ca.DM.zeros(4))


def _check_stats(res) -> None:
    for st in res.stats:
        missing = [k for k in RTI_STATS if k not in st]
        assert not missing, missing


def test_the_pendubot_swings_up_to_a_terminal_equality_on_the_kernel_with_no_nlp_solve_after_reset(ipopt_calls):
    s, ocp = _pendubot_ocp()
    ctrl = RealTimeIteration(ocp)
    assert ctrl.backend == "kernel"
    res = simulate_closed_loop(s, ctrl, ocp.x0, 6.0, ocp.dt, cost=ocp.cost)
    x = np.asarray(res.x)
    assert res.failures / len(res.u) < 0.05
    assert np.all(np.abs(_wrap(x[-25:, :2])) < 0.02) and np.all(np.abs(x[-25:, 2:]) < 0.1)  # up, held 0.5 s
    assert ipopt_calls and set(ipopt_calls) == {"reset"}  # IPOPT initialised it, and only there
    _check_stats(res)


@pytest.mark.parametrize("mu", [0.0, 0.1], ids=["nominal", "friction"])
def test_the_cart_swings_up_to_a_terminal_equality_on_the_kernel_also_under_friction(ipopt_calls, mu):
    cart = models.get_system("cart_pendulum")
    ctrl = RealTimeIteration(_cart_terminal_ocp())
    assert ctrl.backend == "kernel"
    res = simulate_closed_loop(cart, ctrl, SWINGUP.x0, 6.0, SWINGUP.dt, p_true=[mu], cost=SWINGUP.cost,
                               gamma=SWINGUP.gamma)
    x = np.asarray(res.x)
    assert res.failures / len(res.u) < 0.05
    assert np.all(np.abs(_wrap(x[-20:, 1])) < 0.05) and np.max(np.abs(x[:, 0])) <= SWINGUP.s_max
    assert set(ipopt_calls) == {"reset"}
    _check_stats(res)


def test_the_kernel_and_the_numpy_path_take_the_same_step_with_every_kind_of_terminal_row():
    """A nonlinear cart problem near the upright with a terminal equality (phi = 0, phi' = 0), a
    nonlinear terminal inequality and path constraints that depend on the control, also at the
    last node (path_at_terminal: the row's control term). Both paths start from the same IPOPT
    plan and get the same perturbed state: the kernel's HPIPM on its stage N-1 rows and the
    NumPy condensing with ProxSuite solve one QP, so the new plans agree."""
    base = swingup_ocp(0.0, horizon=1.5)
    ocp = base.replace(x0=np.array([0.2, 0.3, 0.0, 0.0]), terminal_equality=lambda x: ca.vertcat(x[1], x[3]),
                       terminal_constraints=lambda x: [0.25 - x[0] ** 2 - 0.1 * x[2] ** 2],
                       path_constraints=lambda x, u: [40.0 - u[0] - 10.0 * x[2], 40.0 + u[0]], path_at_terminal=True)
    x = ocp.x0 + np.array([0.05, -0.08, 0.2, -0.1])
    plans, controls = {}, {}
    for backend in ("kernel", "python"):
        ctrl = RealTimeIteration(ocp, backend=backend, qp_tol=1e-10, init_multistart=False)
        assert ctrl.backend == backend and ctrl.ms.ng_terminal == 5
        ctrl.reset(ocp.x0)
        w0 = ctrl.w.copy()
        controls[backend] = ctrl(x, 0.0)
        assert ctrl.stats["success"], ctrl.stats["status"]
        plans[backend] = ctrl.w
        # the equality rows are linear: the step's x_N (node N-1 of the shifted plan) meets them
        xs, _ = ctrl.ms.unpack(ctrl.w)
        assert np.max(np.abs(xs[-2, [1, 3]])) < 1e-7
    step = np.max(np.abs(plans["kernel"] - w0))
    assert step > 1.0  # a step that moved the plan
    # to ProxSuite's accuracy on the condensed QP (eps_abs 1e-7; HPIPM's is 1e-10): five digits
    assert np.allclose(controls["kernel"], controls["python"], atol=1e-5 * step, rtol=0)
    assert np.allclose(plans["kernel"], plans["python"], atol=1e-5 * step, rtol=0)


# ---------------------------------------------------------------- linear problems: one QP is exact
DT, N = 0.1, 20
A_DI = np.array([[1.0, DT], [0.0, 1.0]])
B_DI = np.array([DT**2 / 2, DT])


def _di_ocp(**kw) -> OCP:
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    ode = ca.Function("ode", [x, u, p], [ca.vertcat(x[1], u)])
    return OCP(ode=ode, horizon=N * DT, dt=DT, x0=[0.0, 0.0], terminal_cost=None,
               cost=QuadraticCost(np.zeros((2, 2)), np.eye(1)), substeps=1, **kw)


class _RestSolver:
    """An initial 'solver' that returns the plan at rest (for a linear-quadratic problem one QP is
    the exact solution from any plan, so no NLP is needed)."""

    def __init__(self, ocp: OCP) -> None:
        self.n = ocp.N * (ocp.nx + ocp.nu) + ocp.nx

    def solve(self, x0=None, p=None, **kw):
        return SimpleNamespace(w=np.zeros(self.n), success=True, status="rest")


def _soft_terminal_qp(x0, goal, u_max, l1, l2):
    """The soft-terminal QP of the double integrator, condensed by hand and solved by ProxSuite:
    min sum dt u_k^2 + l1 (sl + su) + l2/2 (sl^2 + su^2) s.t. goal - sl <= x_N <= goal + su,
    sl, su >= 0, |u| <= u_max, with x_N = A^N x0 + G U."""
    import proxsuite

    G = np.hstack([np.linalg.matrix_power(A_DI, N - 1 - k) @ B_DI[:, None] for k in range(N)])
    c = np.linalg.matrix_power(A_DI, N) @ x0
    n = N + 4
    H = np.zeros((n, n))
    H[:N, :N] = 2 * DT * np.eye(N)
    H[N:, N:] = l2 * np.eye(4)
    g = np.concatenate([np.zeros(N), l1 * np.ones(4)])
    C = np.zeros((4 + n, n))
    C[:2, :N], C[:2, N : N + 2] = G, np.eye(2)  # x_N + sl >= goal
    C[2:4, :N], C[2:4, N + 2 :] = G, -np.eye(2)  # x_N - su <= goal
    C[4:] = np.eye(n)
    lo = np.concatenate([goal - c, np.full(2, -1e20), -u_max * np.ones(N), np.zeros(4)])
    hi = np.concatenate([np.full(2, 1e20), goal - c, u_max * np.ones(N), np.full(4, 1e20)])
    qp = proxsuite.proxqp.dense.QP(n, 0, C.shape[0])
    qp.settings.eps_abs = 1e-11
    qp.init(H, g, None, None, C, lo, hi)
    qp.solve()
    z = qp.results.x
    return z[:N], np.maximum(z[N : N + 2], z[N + 2 :])


def test_the_soft_terminal_misses_an_unreachable_goal_by_the_reported_slack_as_a_second_qp_solver_does():
    """From rest with |u| <= 1, s = 10 and v = 0 cannot be reached in 2 s. The hard terminal
    equality makes every QP infeasible; with soft_terminal the kernel's QP is the exact l1 plus
    quadratic penalty problem, which ProxSuite solves here from a hand-condensed copy: the same
    controls and the same slacks, and the plan misses the goal by exactly the reported slack."""
    goal, l1, l2 = np.array([10.0, 0.0]), 50.0, 2.0
    ocp = _di_ocp(u_min=[-1.0], u_max=[1.0], terminal_equality=lambda x: x - ca.DM(goal))
    ctrl = RealTimeIteration(ocp, soft_terminal=True, terminal_slack_weights=(l1, l2), init_solver=_RestSolver(ocp),
                             init_multistart=False, qp_tol=1e-10)
    ctrl.reset(np.zeros(2))
    u = ctrl(np.zeros(2), 0.0)
    st = ctrl.stats
    U, slack = _soft_terminal_qp(np.zeros(2), goal, 1.0, l1, l2)
    assert st["success"] and not st["soft"]  # the hard QP answered: its terminal rows carry the slacks
    assert u[0] == pytest.approx(U[0], abs=1e-6)
    assert st["terminal_slack_max"] == pytest.approx(np.max(slack), abs=1e-6) and np.max(slack) > 1.0
    # the plan after the step (shifted by one sample: its node N-1 is the step's x_N)
    xs, us = ctrl.ms.unpack(ctrl.w)
    assert np.allclose(us[:-1, 0], U[1:], atol=1e-6)
    miss = np.abs(xs[N - 1] - goal)
    assert np.allclose(miss, slack, atol=1e-6)  # each row violated by its slack and no more
    # without the slacks (the slack fallback only), the same QP is infeasible and fails at first
    hard = RealTimeIteration(ocp, init_solver=_RestSolver(ocp), init_multistart=False, soft_state_bounds="never")
    hard.reset(np.zeros(2))
    hard(np.zeros(2), 0.0)
    assert not hard.stats["success"]


def test_the_soft_terminal_with_a_reachable_goal_is_the_exact_hard_solution():
    """An exact penalty: with an l1 weight above the equality's multiplier the slacks stay zero and
    the step is the analytic minimum-energy control of the hard terminal equality."""
    goal = np.array([1.0, 0.0])
    ocp = _di_ocp(terminal_equality=lambda x: x - ca.DM(goal))
    ctrl = RealTimeIteration(ocp, soft_terminal=True, terminal_slack_weights=(1e3, 1.0), init_solver=_RestSolver(ocp),
                             init_multistart=False, qp_tol=1e-10)
    G = np.hstack([np.linalg.matrix_power(A_DI, N - 1 - k) @ B_DI[:, None] for k in range(N)])
    x = np.array([0.1, -0.2])
    ctrl.reset(x)
    u = ctrl(x, 0.0)
    U = G.T @ np.linalg.solve(G @ G.T, goal - np.linalg.matrix_power(A_DI, N) @ x)
    assert u[0] == pytest.approx(U[0], abs=1e-6) and ctrl.stats["terminal_slack_max"] < 1e-6


@pytest.mark.parametrize("backend", ["kernel", "python"])
def test_predicted_state_is_the_models_next_state_none_before_reset(backend):
    """Linear dynamics: the plan's first node after the preparation is exactly A x + B u."""
    ocp = _di_ocp(terminal_equality=lambda x: x - ca.DM([1.0, 0.0]))
    ctrl = RealTimeIteration(ocp, backend=backend, init_solver=_RestSolver(ocp), init_multistart=False)
    assert ctrl.predicted_state() is None
    x = np.array([0.1, 0.0])
    ctrl.reset(x)
    assert np.array_equal(ctrl.predicted_state(), x)
    for k in range(3):
        u = ctrl(x, k * DT)
        x = A_DI @ x + B_DI * u[0]
        assert np.allclose(ctrl.predicted_state(), x, atol=1e-9)


# ---------------------------------------------------------------- the mechanisms of a short feedback
@pytest.mark.parametrize("backend", ["kernel", "python"])
def test_a_lost_plan_gets_the_fallback_control_at_once_and_is_restored_in_the_preparation(ipopt_calls, backend):
    """The plan's last node turns NaN before a sample: its linearisation is not finite, so that
    sample's feedback has no QP. It returns the shifted plan's first control (no QP iteration,
    no IPOPT), and its preparation restores the plan by the model's rollout from the measured
    state, so that the sample after it solves again."""
    cart = models.get_system("cart_pendulum")
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0), backend=backend)
    ctrl.reset(SWINGUP.x0)
    assert set(ipopt_calls) == {"reset"}
    nx = ctrl.ms.nx
    x, stats = SWINGUP.x0.copy(), []
    for k in range(8):
        if k == 3:  # a corrupted plan, prepared again
            w = ctrl.w.copy()
            w[-nx:] = np.nan
            ctrl.w = w
            ctrl._prepare_plan(shift=False)
            shifted_u = w[nx : nx + 1]
        u = ctrl(x, k * SWINGUP.dt)
        stats.append(ctrl.stats)
        if k == 3:
            assert np.array_equal(u, np.clip(shifted_u, -SWINGUP.f_max, SWINGUP.f_max))
            assert np.all(np.isfinite(ctrl.predicted_state())) and np.all(np.isfinite(ctrl.w))
        x = cart.simulate(x, u, SWINGUP.dt)
    lost = stats[3]
    assert lost["rti_status"] is RTIStatus.NONFINITE_DATA and lost["plan_lost"] and lost["iterations"] == 0
    assert lost["restored"] and lost["restoration"] == "rollout" and ctrl.reinits == 1 == ctrl.restorations
    assert all(st["success"] for st in stats[:3] + stats[4:])  # solved before, and again from the restored plan
    assert set(ipopt_calls) == {"reset"}  # and no NLP solve in any call
    for st in stats:
        assert all(key in st for key in RTI_STATS)


@pytest.mark.parametrize("backend", ["kernel", "python"])
def test_a_plan_lost_entirely_falls_back_to_the_last_applied_control_and_its_rollout(backend):
    """The whole plan is NaN: the fallback control is the last applied one, and the plan is
    restored as the rollout under that control held (the plan's controls are not finite). On the
    kernel the next sample solves again (its slack QP takes the held control's rollout, which
    leaves the track)."""
    cart = models.get_system("cart_pendulum")
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0), backend=backend)
    ctrl.reset(SWINGUP.x0)
    x = SWINGUP.x0.copy()
    u_prev = ctrl(x, 0.0)
    x = cart.simulate(x, u_prev, SWINGUP.dt)
    ctrl.w = np.full_like(ctrl.w, np.nan)
    ctrl._prepare_plan(shift=False)  # the preparation of a NaN plan
    u = ctrl(x, SWINGUP.dt)
    assert np.array_equal(u, u_prev) and not ctrl.stats["success"] and ctrl.stats["restored"]
    assert ctrl.stats["plan_lost"] and ctrl.stats["restoration"] == "rollout"
    xs, us = ctrl.ms.unpack(ctrl.w)  # restored at x, then shifted by one sample
    assert np.all(us == u_prev) and np.all(np.isfinite(xs))
    if backend == "kernel":
        ctrl(cart.simulate(x, u, SWINGUP.dt), 2 * SWINGUP.dt)
        assert ctrl.stats["success"]


def test_a_deadline_is_a_budget_the_fallback_qps_share():
    """The half-metre track under friction: the hard QP fails on some samples and the uncondensed
    and slack fallbacks answer. With a deadline every feedback's QPs together stay within the
    iterations the deadline gave them (``iteration_cap``: what fitted, per QP, in what was left),
    and a QP per sample never gets more than ``qp_iter_max``; without one the same samples take
    more than ``qp_iter_max`` iterations in all (each fallback its own cap)."""
    base = swingup_ocp(0.0, horizon=3.0)
    x_min, x_max = base.x_min.copy(), base.x_max.copy()
    x_min[0], x_max[0] = -0.5, 0.5
    ocp = base.replace(x_min=x_min, x_max=x_max)
    cart = models.get_system("cart_pendulum")
    free = simulate_closed_loop(cart, RealTimeIteration(ocp), SWINGUP.x0, 3.0, SWINGUP.dt, p_true=[0.1])
    assert max(st["iterations"] for st in free.stats) > 50 and all(st["iteration_cap"] == 0 for st in free.stats)
    for deadline in (2.0, 1e3):
        ctrl = RealTimeIteration(ocp, deadline_ms=deadline)
        res = simulate_closed_loop(cart, ctrl, SWINGUP.x0, 3.0, SWINGUP.dt, p_true=[0.1])
        caps = [st["iteration_cap"] for st in res.stats]
        assert all(1 <= st["iterations"] <= st["iteration_cap"] <= 3 * 50 for st in res.stats)
        assert np.all(ctrl.qp_iteration_ms > 0)  # each QP timed at reset
        if deadline == 1e3:  # time for everything: the fallbacks answer as without a deadline
            assert res.failures == 0 and max(caps) > 50
        assert res.deadline_misses == sum(st["rti_status"] is RTIStatus.DEADLINE for st in res.stats)


def test_a_start_outside_the_state_bounds_is_clipped_for_the_initial_nlp_and_reported_per_call():
    """The cart starts 0.2 m beyond its 2.4 m track: an OCP refuses such an x0, RTI plans its
    initial NLP from x0 clipped into the bounds and reports every sample whose measured state is
    outside them (checked against the plant's trajectory)."""
    cart = models.get_system("cart_pendulum")
    ocp = swingup_ocp(0.0, horizon=3.0)
    x0 = np.array([2.6, np.pi, 0.0, 0.0])
    with pytest.raises(ValueError, match="x0 violates the state bounds"):
        ocp.replace(x0=x0)
    ctrl = RealTimeIteration(ocp)
    ctrl.reset(x0)
    assert ctrl.start_clipped and np.allclose(np.asarray(ctrl.init_solution.x)[0], [2.4, np.pi, 0.0, 0.0])
    res = simulate_closed_loop(cart, ctrl, x0, 2.0, SWINGUP.dt, p_true=[0.0])
    x = np.asarray(res.x)
    outside = [bool(np.any(x[k] < ocp.x_min) or np.any(x[k] > ocp.x_max)) for k in range(len(res.u))]
    assert [st["state_outside_bounds"] for st in res.stats] == outside and outside[0]
    assert all(st["start_clipped"] for st in res.stats)
    ctrl.reset(ocp.x0)
    assert not ctrl.start_clipped


def _unstable_scalar_ocp(N_: int = 200) -> OCP:
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    ode = ca.Function("ode", [x, u, p], [50.0 * x + u])
    return OCP(ode=ode, horizon=N_ * 0.1, dt=0.1, x0=[0.0], terminal_cost=None,
               cost=QuadraticCost(np.eye(1), np.eye(1)), substeps=1)


def test_the_numpy_condensing_of_a_long_unstable_horizon_reports_nonfinite_data_without_a_warning():
    """x' = 50 x + u over 200 samples of 0.1 s: the RK4 map multiplies by 65 per sample, so the
    condensed QP's A^k overflows. The NumPy path reports ``nonfinite_data`` (no overflow warning);
    the kernel (a Riccati recursion, no condensing for nx = nu) gives the finite-horizon LQ
    control of the scalar Riccati recursion computed here."""
    ocp = _unstable_scalar_ocp()
    a = 5.0
    A = 1 + a + a**2 / 2 + a**3 / 6 + a**4 / 24  # RK4 of x' = 50 x + u, one step of 0.1 s
    B = 0.1 * (1 + a / 2 + a**2 / 6 + a**3 / 24)
    q = r = 2 * 0.1  # the Hessian of dt (x^2 + u^2)
    P = 0.0  # no terminal cost
    for _ in range(ocp.N):
        K = B * P * A / (r + B * P * B)
        P = q + A * P * A - A * P * B * K
    x0 = np.array([1e-3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        py = RealTimeIteration(ocp, backend="python", qp="proxsuite", init_solver=_RestSolver(ocp),
                               init_multistart=False)
        py.reset(np.zeros(1))
        py(x0, 0.0)
        assert py.stats["rti_status"] is RTIStatus.NONFINITE_DATA and not py.stats["success"]
        kern = RealTimeIteration(ocp, init_solver=_RestSolver(ocp), init_multistart=False, qp_tol=1e-10)
        kern.reset(np.zeros(1))
        u = kern(x0, 0.0)
    assert kern.stats["success"] and u[0] == pytest.approx(-K * x0[0], rel=1e-6)
