"""Closed-loop simulation: bookkeeping checked by hand, seeding, failures, delay, R^2."""

import json

import numpy as np
import pytest

from ocrl.models.plant import PlantOptions
from ocrl.ocp.closed_loop import r_squared, simulate_closed_loop
from ocrl.ocp.controller import ConstantController, ControllerBase
from ocrl.ocp.lqr import LQRController
from ocrl.ocp.problems.swingup import SWINGUP

Q_CART = np.diag([2.0, 1.0, 0.2, 0.5])


class Scripted:
    """A plain protocol controller (no base class): controls and stats from lists/functions."""

    def __init__(self, u_of_t, success_of_k=lambda k: True, ms_of_k=None):
        self.u_of_t, self.success_of_k, self.ms_of_k = u_of_t, success_of_k, ms_of_k
        self.k = 0
        self._stats = {}

    def reset(self, x0):
        self.k = 0

    def __call__(self, x, t):
        ok = self.success_of_k(self.k)
        self._stats = {"status": "ok" if ok else "max_iter", "success": ok, "iterations": 3}
        if self.ms_of_k is not None:
            self._stats.update(self.ms_of_k(self.k))
        self.k += 1
        return np.atleast_1d(np.asarray(self.u_of_t(t), dtype=float))

    @property
    def stats(self):
        return self._stats


def test_plant_loop_matches_manual_simulation(cart):
    ctrl = Scripted(lambda t: [20.0 * np.sin(3 * t)])
    x0 = np.array([0.1, np.pi - 0.2, 0.0, 0.3])
    res = simulate_closed_loop(cart, ctrl, x0, duration=0.4, dt=0.05, p_true=[0.2])
    assert res.t.shape == (9,) and res.x.shape == (9, 4) and res.u.shape == (8, 1)
    np.testing.assert_allclose(res.t, 0.05 * np.arange(9))
    x = x0.copy()
    for k in range(8):
        u = np.array([20.0 * np.sin(3 * 0.05 * k)])
        np.testing.assert_allclose(res.u[k], u, rtol=1e-14)
        x = cart.simulate(x, u, 0.05, p=[0.2])
        np.testing.assert_allclose(res.x[k + 1], x, rtol=1e-13, atol=1e-13)
    assert res.cost is None and res.failures == 0 and len(res.stats) == 8
    np.testing.assert_array_equal(res.y, res.x[:-1])  # no noise: the controller sees the state


def test_hanging_still_cost_is_a_geometric_series(cart):
    task = SWINGUP
    res = simulate_closed_loop(
        cart, ConstantController([0.0]), task.x0, task.horizon, task.dt, cost=task.cost, gamma=task.gamma
    )
    assert len(res.t) == task.n_intervals + 1
    np.testing.assert_allclose(res.x, np.tile(task.x0, (len(res.t), 1)), atol=1e-12)
    K = task.n_intervals
    expected = np.pi**2 * task.W[1, 1] * task.dt * (1 - task.gamma ** (K + 1)) / (1 - task.gamma)
    assert res.cost == pytest.approx(expected, rel=1e-10)


def test_cost_equals_hand_computation(cart):
    lqr = LQRController(cart, Q_CART, [[5e-4]], 0.05, wrap=(1,))
    W, V, gamma, dt = SWINGUP.W, SWINGUP.V, 0.97, 0.05
    res = simulate_closed_loop(
        cart, lqr, [0.3, 0.15, 0.0, 0.0], 1.0, dt, noise_std=0.01, seed=3, cost=SWINGUP.cost, gamma=gamma
    )
    total = 0.0
    K = len(res.u)
    for i in range(K + 1):
        xi = res.x[i]
        ui = res.u[i] if i < K else np.zeros(1)
        total += gamma**i * (xi @ W @ xi + ui @ V @ ui) * dt
    assert res.cost == pytest.approx(total, rel=1e-12)


def test_noise_is_seeded(cart):
    lqr = LQRController(cart, Q_CART, [[5e-4]], 0.05, wrap=(1,))
    run = lambda seed: simulate_closed_loop(  # noqa: E731
        cart, lqr, [0.0, 0.1, 0.0, 0.0], 1.0, 0.05, noise_std=[0.01, 0.005, 0.02, 0.02], seed=seed
    )
    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.allclose(a.y, c.y)
    assert not np.allclose(a.y, a.x[:-1])


def test_noise_statistics(cart):
    sigma = 0.05
    res = simulate_closed_loop(cart, ConstantController([0.0]), [0.0, np.pi, 0.0, 0.0], 5.0, 0.05, noise_std=sigma)
    noise = res.y - res.x[:-1]  # the plant hangs still, so the state is exact
    assert 0.8 * sigma < noise.std() < 1.2 * sigma
    assert abs(noise.mean()) < 3 * sigma / np.sqrt(noise.size)


def test_failures_are_counted(cart):
    ctrl = Scripted(lambda t: [0.0], success_of_k=lambda k: k % 3 != 0)
    res = simulate_closed_loop(cart, ctrl, [0.0, np.pi, 0.0, 0.0], 0.5, 0.05)
    assert res.failed_steps == [0, 3, 6, 9]
    assert res.failures == 4
    assert [s["status"] for s in res.stats].count("max_iter") == 4
    assert res.to_dict()["failures"] == 4


def test_nonfinite_control_is_replaced_and_counted(cart):
    ctrl = Scripted(lambda t: [np.nan] if 0.12 < t < 0.18 else [10.0 * (1 + t)])
    res = simulate_closed_loop(cart, ctrl, [0.0, np.pi, 0.0, 0.0], 0.3, 0.05)
    assert res.nonfinite_controls == 1 and res.failed_steps == [3] and res.failures == 1
    np.testing.assert_array_equal(res.u[3], res.u[2])
    assert np.all(np.isfinite(res.x))
    # at the first step there is no previous control: zeros
    res0 = simulate_closed_loop(cart, Scripted(lambda t: [np.inf]), [0.0, np.pi, 0.0, 0.0], 0.1, 0.05)
    np.testing.assert_array_equal(res0.u, np.zeros((2, 1)))
    assert res0.failures == 2


def test_delay_applies_previous_control_first(cart):
    dt, delay = 0.05, 0.02
    ctrl = Scripted(lambda t: [0.0] if t < 0.09 else [40.0])
    x0 = np.array([0.0, 0.1, 0.0, 0.0])
    res = simulate_closed_loop(cart, ctrl, x0, 0.25, dt, plant_options=PlantOptions(delay=delay))
    # by hand, without the delay machinery: u_{k-1} for `delay` seconds, then u_k
    x, u_prev = x0.copy(), np.array([0.0])
    for k in range(5):
        u = np.array([0.0]) if k * dt < 0.09 else np.array([40.0])
        x = cart.simulate(cart.simulate(x, u_prev, delay), u, dt - delay)
        np.testing.assert_allclose(res.x[k + 1], x, rtol=1e-12, atol=1e-12)
        u_prev = u
    no_delay = simulate_closed_loop(cart, Scripted(lambda t: [0.0] if t < 0.09 else [40.0]), x0, 0.25, dt)
    assert not np.allclose(no_delay.x[-1], res.x[-1])


def test_violations_and_timing_summary(cart):
    ms = lambda k: {"feedback_ms": float(k + 1), "preparation_ms": 2.0 * (k + 1)}  # noqa: E731
    ctrl = Scripted(lambda t: [200.0], ms_of_k=ms)
    res = simulate_closed_loop(cart, ctrl, [0.0, np.pi, 0.0, 0.0], 1.0, 0.05)
    s = res.x[:, 0]
    v = res.violations
    assert v["per_state"]["s"] == int(np.sum(np.abs(s) > 2.4)) > 0
    assert v["per_state"]["phi"] == 0 and v["total"] == v["per_state"]["s"] == v["samples"]
    assert v["max"] == pytest.approx(np.max(s) - 2.4)
    assert v["controls"]["F"] == 20  # 200 N is outside +-150 N at every step
    vals = np.arange(1, 21, dtype=float)
    assert res.timing["feedback_ms"] == pytest.approx(
        {"median": np.median(vals), "p95": np.percentile(vals, 95), "max": 20.0}
    )
    assert res.timing["preparation_ms"]["max"] == 40.0
    d = json.loads(json.dumps(res.to_dict(include_stats=True)))
    assert {"t", "x", "u", "cost", "violations", "failures", "timing"} <= set(d)
    assert len(d["x"]) == 21 and len(d["u"]) == 20 and len(d["stats"]) == 20


def test_controller_base_timing_keys_reach_the_summary(cart):
    lqr = LQRController(cart, Q_CART, [[5e-4]], 0.05, wrap=(1,))
    res = simulate_closed_loop(cart, lqr, [0.0, 0.1, 0.0, 0.0], 0.2, 0.05, progress=True)
    # wall and CPU time of the one phase; the preparation phase it does not have is 0
    assert set(res.timing) == {"feedback_ms", "feedback_cpu_ms", "preparation_ms", "preparation_cpu_ms"}
    assert set(res.timing["feedback_ms"]) == {"median", "p95", "max"}
    assert res.timing["preparation_ms"]["max"] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"x0": [0.0, 0.0, 0.0]}, ValueError, r"shape \(4,\)"),
        ({"x0": [0.0, np.nan, 0.0, 0.0]}, ValueError, "NaN"),
        ({"dt": 0.0}, ValueError, "dt must be a positive"),
        ({"dt": -0.05}, ValueError, "dt must be a positive"),
        ({"duration": 0.0}, ValueError, "duration must be a positive"),
        ({"duration": 0.01}, ValueError, "at least one sampling time"),
        ({"noise_std": -1.0}, ValueError, "noise_std"),
        ({"controller": lambda x, t: np.zeros(1)}, TypeError, "Controller protocol"),
        ({"controller": Scripted(lambda t: [0.0, 1.0])}, ValueError, r"shape \(2,\).*expected \(1,\)"),
    ],
)


def test_bad_input(cart, kwargs, error, match):
    args = {"controller": ConstantController([0.0]), "x0": [0.0, np.pi, 0.0, 0.0], "duration": 0.2, "dt": 0.05}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        simulate_closed_loop(cart, args.pop("controller"), args.pop("x0"), args.pop("duration"), args.pop("dt"), **args)


def test_stats_without_required_keys_is_a_type_error(cart):
    class NoStats(ControllerBase):
        def _compute(self, x, t):
            return np.zeros(1)

        @property
        def stats(self):
            return {"feedback_ms": 0.1}

    with pytest.raises(TypeError, match=r"status.*success.*iterations"):
        simulate_closed_loop(cart, NoStats(nu=1), [0.0, np.pi, 0.0, 0.0], 0.1, 0.05)


# ---------------------------------------------------------------------- R^2


def test_r_squared_identical_is_one():
    rng = np.random.default_rng(0)
    traj = rng.normal(size=(50, 5))
    np.testing.assert_array_equal(r_squared(traj, traj), np.ones(5))
    assert r_squared(traj[:, 0], traj[:, 0]) == 1.0


def test_r_squared_hand_computed_cases():
    traj = np.array([0.0, 1.0, 2.0, 3.0])
    # constant offset: sum((traj - ref)^2) = 4, sum((traj - 1.5)^2) = 5
    assert r_squared(traj, traj + 1.0) == pytest.approx(1 - 4 / 5)
    # the mean is that of traj (the thesis's formula), not of ref: ref = 2 traj gives 1 - 14/5, not 1 - 14/20
    assert r_squared(traj, 2 * traj) == pytest.approx(1 - 14 / 5)
    both = r_squared(np.column_stack([traj, traj]), np.column_stack([traj + 1, 2 * traj]))
    np.testing.assert_allclose(both, [0.2, -1.8])
    # a constant trajectory: perfect if it equals ref, -inf otherwise
    np.testing.assert_array_equal(r_squared(np.ones((3, 2)), np.array([[1, 1], [1, 1], [1, 2.0]])), [1.0, -np.inf])
    with pytest.raises(ValueError, match="same shape"):
        r_squared(traj, traj[:3])
