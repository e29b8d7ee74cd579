"""The closed loop on the data a robot produces and what it says about the task: injected
measurement faults, impulses and parameter jumps checked against a hand-run plant, the task
outcome beside the solver status, and violations of the controller's own constraints."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ocrl import models
from ocrl.estimation import AdaptiveController, MovingHorizonEstimator
from ocrl.ocp import (
    OCP,
    ConstantController,
    Fault,
    LQRController,
    QuadraticCost,
    RealTimeIteration,
    periodic_states,
    simulate_closed_loop,
)
from ocrl.ocp.controller import STANDARD_STATS
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp

Q_CART = np.diag([2.0, 1.0, 0.2, 0.5])
DT = 0.05


@pytest.fixture(scope="module")
def lqr(cart):
    return LQRController(cart, Q_CART, [[5e-4]], DT, wrap=(1,))


class Recorder:
    """A protocol controller that records what it is handed and applies a fixed control."""

    def __init__(self, u=0.0):
        self.u, self.seen = float(u), []

    def reset(self, x0):
        self.seen = []

    def __call__(self, x, t):
        self.seen.append(np.array(x, float))
        return np.array([self.u])

    @property
    def stats(self):
        return {"status": "ok", "success": True, "iterations": 0}


def test_measurement_faults_are_handed_over_as_scheduled(cart):
    faults = [Fault("missing", t=0.1, samples=2), Fault("inf", t=0.3, entries=[1]), Fault("stale", t=0.4, samples=3),
              Fault("outlier", t=0.6, entries=[0, 2], value=[0.5, 0.0, -1.0, 0.0])]
    rec = Recorder(u=3.0)
    res = simulate_closed_loop(cart, rec, [0.0, 0.2, 0.0, 0.0], 0.8, DT, noise_std=1e-3, seed=4, faults=faults)
    y, x = res.y, res.x
    clean = [k for k in range(len(y)) if k not in (2, 3, 6, 8, 9, 10, 12)]
    rng = np.random.default_rng(4)  # the noise is drawn as without faults
    noise = np.array([rng.standard_normal(4) * 1e-3 for _ in range(len(y))])
    np.testing.assert_allclose(y[clean], x[clean] + noise[clean], rtol=0, atol=1e-15)
    assert np.all(np.isnan(y[2:4]))
    assert np.isposinf(y[6, 1]) and np.all(np.isfinite(y[6, [0, 2, 3]]))
    for k in (8, 9, 10):  # the previous delivered sample, again and again
        np.testing.assert_array_equal(y[k], y[7])
    np.testing.assert_allclose(y[12], x[12] + noise[12] + [0.5, 0.0, -1.0, 0.0], atol=1e-15)
    assert res.measurements["injected"] == {"missing": 2, "inf": 1, "stale": 3, "outlier": 1}
    np.testing.assert_array_equal(np.array(rec.seen), y)  # the controller got exactly these
    assert res.meta["faults"][3] == {"kind": "outlier", "t": 0.6, "samples": 1, "entries": [0, 2],
                                     "value": [0.5, 0.0, -1.0, 0.0]}


def test_impulses_and_parameter_jumps_act_on_the_plant(cart):
    faults = [Fault("impulse", t=0.2, value=[0.0, 0.0, 0.3, -1.0]), Fault("parameter", t=0.3, value=[0.2])]
    res = simulate_closed_loop(cart, ConstantController([5.0]), [0.0, 0.1, 0.0, 0.0], 0.5, DT, p_true=[0.0],
                               faults=faults)
    x = np.array([0.0, 0.1, 0.0, 0.0])
    for k in range(10):
        if k == 4:
            x = x + [0.0, 0.0, 0.3, -1.0]  # the push at t = 0.2 s: the state after it is recorded
        np.testing.assert_allclose(res.x[k], x, atol=1e-12)
        x = cart.simulate(x, [5.0], DT, p=[0.2 if k >= 6 else 0.0])  # mu = 0.2 from t = 0.3 s
    np.testing.assert_allclose(res.x[10], x, atol=1e-12)
    assert res.measurements["injected"] == {"impulse": 1}


@pytest.mark.parametrize(("fault", "error"), [
    (Fault("impulse", t=0.1, value=[1.0, 2.0]), "state change of 4"),
    (Fault("parameter", t=0.1, value=[0.1, 0.2]), "1 plant parameters"),
    (Fault("missing", t=0.1, entries=[7]), "not in 0..3"),
])
def test_faults_that_do_not_fit_the_system_are_refused(cart, fault, error):
    with pytest.raises(ValueError, match=error):
        simulate_closed_loop(cart, ConstantController([0.0]), SWINGUP.x0, 0.2, DT, faults=[fault])


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"kind": "dropout", "t": 0.1}, "unknown fault kind"),
    ({"kind": "missing", "t": -1.0}, "t must be"),
    ({"kind": "stale", "t": 0.1, "samples": 0}, "samples must be"),
    ({"kind": "outlier", "t": 0.1}, "needs a value"),
    ({"kind": "missing", "t": 0.1, "value": 3.0}, "takes no value"),
    ({"kind": "impulse", "t": 0.1, "value": [np.nan]}, "finite"),
])
def test_bad_faults_name_the_problem(kwargs, error):
    with pytest.raises(ValueError, match=error):
        Fault(**kwargs)


def test_missing_entries_are_filled_and_reported_by_a_controller_without_a_model(cart, lqr):
    """LQR has no model to predict with: each missing entry keeps its last finite value, so the
    control equals the gain applied to the held measurement (computed here by hand)."""
    faults = [Fault("missing", t=0.5, samples=3, entries=[1, 3]), Fault("missing", t=1.0, samples=2)]
    res = simulate_closed_loop(cart, lqr, [0.1, 0.1, 0.0, 0.0], 4.0, DT, faults=faults, target=np.zeros(4))
    held = res.y[9].copy()
    for k in (10, 11, 12):
        x_used = np.where(np.isfinite(res.y[k]), res.y[k], held)
        np.testing.assert_allclose(res.u[k], lqr.clip(-lqr.K @ x_used), rtol=1e-12)
        held = x_used
    for k in (20, 21):
        np.testing.assert_allclose(res.u[k], res.u[19] if k == 20 else res.u[20], rtol=1e-12)
    assert [res.stats[k]["measurement"] for k in (9, 10, 20)] == ["ok", "partial", "missing"]
    assert res.measurements["reported"] == {"partial": 3, "missing": 2}
    assert res.failures == 0 and res.outcome["settled"]  # the balance survives
    assert all(set(STANDARD_STATS) <= set(st) for st in res.stats)


def test_the_outcome_of_a_pendulum_left_hanging(cart):
    res = simulate_closed_loop(cart, ConstantController([0.0]), SWINGUP.x0, 2.0, DT, cost=SWINGUP.cost)
    out = res.outcome
    assert res.failures == 0 and out["settled"] is False and res.settled is False
    assert out["final_error"] == pytest.approx(np.pi, abs=1e-9) == out["max_error_last"]
    assert out["target"] == [0.0, 0.0, 0.0, 0.0] and out["final_errors"][1] == pytest.approx(np.pi, abs=1e-9)
    assert simulate_closed_loop(cart, ConstantController([0.0]), SWINGUP.x0, 0.5, DT).outcome is None  # no target


def test_angles_are_wrapped_and_targets_may_move(cart, lqr):
    assert periodic_states(cart) == (1,)  # phi; the cart's position s is bounded (and not an angle)
    res = simulate_closed_loop(cart, lqr, [0.1, 2 * np.pi + 0.1, 0.0, 0.0], 3.0, DT, cost=SWINGUP.cost)
    assert res.outcome["settled"] and res.outcome["final_error"] < 0.02  # upright at phi = 2 pi is upright
    unwrapped = simulate_closed_loop(cart, lqr, [0.1, 2 * np.pi + 0.1, 0.0, 0.0], 3.0, DT, cost=SWINGUP.cost, wrap=())
    assert not unwrapped.outcome["settled"] and unwrapped.outcome["final_error"] == pytest.approx(2 * np.pi, abs=0.02)
    moving = simulate_closed_loop(cart, lqr, [0.0, 0.0, 0.0, 0.0], 1.0, DT,
                                  target=lambda t: np.outer(t, [1.0, 0.0, 0.0, 0.0]))
    assert moving.outcome["final_error"] == pytest.approx(1.0, abs=1e-6) and not moving.outcome["settled"]
    tight = simulate_closed_loop(cart, lqr, [0.1, 0.1, 0.0, 0.0], 3.0, DT, target=np.zeros(4), settle_tol=1e-12)
    assert not tight.outcome["settled"]
    with pytest.raises(ValueError, match="target must be"):
        simulate_closed_loop(cart, lqr, [0.0] * 4, 0.2, DT, target=[0.0, 1.0])
    with pytest.raises(ValueError, match="settle_tol"):
        simulate_closed_loop(cart, lqr, [0.0] * 4, 0.2, DT, target=np.zeros(4), settle_tol=0.0)


@pytest.fixture(scope="module")
def pendubot():
    return models.from_urdf("double_pendulum", actuated=["joint1"], u_max=[3.0],
                            params=["damping:joint1", "damping:joint2"])


@pytest.mark.slow
def test_a_limit_cycle_of_solved_steps_is_reported_as_not_settled(pendubot):
    """The pendubot's model has twice the plant's damping: the frozen RTI keeps it near upright in a
    +-1.5 rad limit cycle, every step solved; the outcome says the task failed."""
    ocp = OCP.from_system(pendubot, horizon=1.0, dt=0.02, x0=[0.3, -0.6, 0.0, 0.0], substeps=4,
                          cost=QuadraticCost(np.diag([1.0, 1.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    res = simulate_closed_loop(pendubot, RealTimeIteration(ocp), ocp.x0, 10.0, 0.02, p_true=0.5 * pendubot.p0,
                               cost=ocp.cost)
    assert res.failures == 0 and all(st["status"] == "solved" for st in res.stats)
    assert res.outcome["settled"] is False
    swing = np.abs(res.x[-50:, :2]).max(axis=0)
    assert np.all(swing > 1.0), swing  # a swing of more than a radian each way in the last second
    assert res.outcome["max_error_last"] >= np.max(swing)
    nominal = simulate_closed_loop(pendubot, RealTimeIteration(ocp), ocp.x0, 4.0, 0.02, cost=ocp.cost)
    assert nominal.outcome["settled"]  # the model's own plant: balanced


def _half_metre_cart(as_path_constraint: bool) -> OCP:
    base = swingup_ocp(0.0, horizon=3.0)
    if as_path_constraint:
        return base.replace(path_constraints=lambda x, u: ca.vertcat(0.5 - x[0], 0.5 + x[0]))
    x_min, x_max = base.x_min.copy(), base.x_max.copy()
    x_min[0], x_max[0] = -0.5, 0.5
    return base.replace(x_min=x_min, x_max=x_max)


@pytest.mark.parametrize("as_path_constraint", [False, True], ids=["state_bound", "path_constraint"])
def test_violations_of_the_controllers_own_constraints_are_counted(cart, as_path_constraint):
    """|s| <= 0.5 m, plant friction 0.1, frozen model: the cart passes the controller's bound (the
    System's +-2.4 m are kept); the loop counts it against the OCP, recomputed here by hand."""
    ocp = _half_metre_cart(as_path_constraint)
    res = simulate_closed_loop(cart, RealTimeIteration(ocp), SWINGUP.x0, 6.0, DT, p_true=[0.1], cost=SWINGUP.cost)
    over = np.abs(res.x[:, 0]) - 0.5
    v = res.violations
    assert v["total"] == 0  # the plant's own limits
    key_n, key_max = ("path_samples", "path_max") if as_path_constraint else ("samples", "max")
    n = int(np.sum(over[:-1] > 1e-6)) if as_path_constraint else int(np.sum(over > 1e-6))
    assert v["ocp"][key_n] == n > 0
    assert v["ocp"][key_max] == pytest.approx(over.max(), abs=1e-12) and v["ocp"][key_max] > 0.01
    assert v["ocp"]["any_samples"] >= n


def test_restorations_and_deadline_misses_reach_the_result_through_the_adaptive_wrapper(cart):
    """A deadline no QP can meet: every feedback of the inner RTI stops at it. The counts the loop
    takes from the wrapper's stats equal the inner controller's own counters."""
    rti = RealTimeIteration(swingup_ocp(0.0, horizon=3.0), deadline_ms=1e-6, on_failure="rollout")
    mhe = MovingHorizonEstimator(cart, DT, horizon=10, estimate=("mu",), mode="rti", substeps=5)
    ctrl = AdaptiveController(rti, mhe)
    res = simulate_closed_loop(cart, ctrl, SWINGUP.x0, 1.0, DT, cost=SWINGUP.cost)
    assert res.deadline_misses == rti.deadline_misses > 0
    assert res.restorations == rti.restorations > 0
    st = res.stats[-1]
    assert set(STANDARD_STATS) <= set(st)
    # the wrapper's phases are the loop's: the estimator's update plus the inner feedback
    assert st["feedback_ms"] == pytest.approx(st["estimator_ms"] + st["controller_feedback_ms"])
    assert st["preparation_ms"] == st["controller_preparation_ms"]


def test_a_missing_measurement_makes_the_rti_act_on_its_own_prediction(cart):
    """RTI's plan predicts the state of the next sample: a missing measurement is replaced by it, so
    the control equals that of an RTI handed the prediction explicitly; a partial one keeps its
    finite entries."""
    ocp = swingup_ocp(0.0, horizon=3.0)
    a, b = RealTimeIteration(ocp), RealTimeIteration(ocp)
    x = SWINGUP.x0.copy()
    a.reset(x)
    b.reset(x)
    for k in range(12):
        if k == 6:
            pred = b.predicted_state()
            ua, ub = a(np.full(4, np.nan), k * DT), b(pred, k * DT)
            assert a.stats["measurement"] == "missing" and b.stats["measurement"] == "ok"
        elif k == 9:
            part = x.copy()
            part[2:] = np.nan
            filled = np.concatenate([x[:2], b.predicted_state()[2:]])
            ua, ub = a(part, k * DT), b(filled, k * DT)
            assert a.stats["measurement"] == "partial"
        else:
            ua, ub = a(x, k * DT), b(x, k * DT)
        np.testing.assert_array_equal(ua, ub)
        assert a.stats["success"]
        x = cart.simulate(x, ua, DT)


def test_a_reused_adaptive_controller_starts_every_run_afresh(cart):
    """reset() of the wrapper resets the estimator to its initial parameters, not the last run's
    estimate: after a run whose plant friction jumped to 0.3, a clean run equals a fresh
    controller's (before, the inner RTI's initial solve took the old estimate)."""
    def make():
        mhe = MovingHorizonEstimator(cart, DT, horizon=20, estimate=("mu",), mode="rti", substeps=5, p_init=[0.0])
        return AdaptiveController(RealTimeIteration(swingup_ocp(0.0, horizon=3.0)), mhe)

    reused = make()
    first = simulate_closed_loop(cart, reused, SWINGUP.x0, 3.0, DT, p_true=[0.1],
                                 faults=[Fault("parameter", t=1.0, value=[0.3])])
    assert first.stats[-1]["p_hat"][0] > 0.2
    again = simulate_closed_loop(cart, reused, SWINGUP.x0, 2.0, DT, p_true=[0.1], cost=SWINGUP.cost)
    fresh = simulate_closed_loop(cart, make(), SWINGUP.x0, 2.0, DT, p_true=[0.1], cost=SWINGUP.cost)
    np.testing.assert_array_equal(again.x, fresh.x)
    assert again.stats[0]["p_hat"] == fresh.stats[0]["p_hat"] == [0.0]


def test_plant_parameters_outside_the_declared_bounds_are_refused(cart):
    """The cart-pendulum declares mu >= 0: a plant with mu = -5 drove the cart to s = 8289 m."""
    with pytest.raises(ValueError, match=r"p_true: \['mu'\] = \[-5.0\] outside the bounds cart_pendulum declares"):
        simulate_closed_loop(cart, ConstantController([0.0]), SWINGUP.x0, 0.2, DT, p_true=[-5.0])
    with pytest.raises(ValueError, match="the parameters of the fault at t = 0.1 s"):
        simulate_closed_loop(cart, ConstantController([0.0]), SWINGUP.x0, 0.2, DT,
                             faults=[Fault("parameter", t=0.1, value=[-0.1])])
