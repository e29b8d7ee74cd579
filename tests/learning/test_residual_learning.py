"""The residual learning loop: the gate refuses a wrong residual and accepts a fitted one; a few
rounds on a plant with friction the model lacks make the learned model predict it, and the
controller gets the weights as parameters."""

import numpy as np
import pytest

from ocrl import models
from ocrl.learning.residual import ExploringController, ResidualLearner, Transitions, deploy_parameters
from ocrl.models import MLPResidual, PlantOptions
from ocrl.ocp import OCP, QuadraticCost
from ocrl.ocp.closed_loop import simulate_closed_loop
from ocrl.ocp.rti import RealTimeIteration

pytest.importorskip("torch")

DT = 0.05
PLANT = PlantOptions(viscous={"pendulum": 0.4}, substeps=2)


def _setup(hidden=(8, 8)):
    s = models.get_system("cart_pendulum", s_max=2.0, f_max=40.0)
    L = s.with_residual(MLPResidual(3, 2, hidden), inputs=["sd", "phid", "F"])
    cost = QuadraticCost(np.diag([2.0, 4.0, 0.1, 0.1]), np.array([[1e-3]]))
    ocp = OCP.from_system(L, horizon=0.5, dt=DT, x0=[0.0, 0.4, 0.0, 0.0], cost=cost, substeps=2,
                          p=L.parameters(p=[0.0]))
    ctrl = RealTimeIteration(ocp)

    def run(controller, k):
        x0 = np.array([0.0, 0.4 * (-1) ** k, 0.0, 0.0])
        return simulate_closed_loop(s, controller, x0, 2.0, DT, p_true=[0.0], plant_options=PLANT, cost=cost)

    return s, L, ctrl, run


def _data(s, n=300, seed=0):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-2, 2, n), rng.uniform(-4, 4, n)])
    U = rng.uniform(-20, 20, (n, 1))
    Xn = np.array([s.simulate(x, u, DT, p=[0.0], options=PLANT) for x, u in zip(X, U, strict=True)])
    d = Transitions(DT)
    d.add(X, U, Xn, 0)
    return d


def test_gate_refuses_a_wrong_residual_and_accepts_a_fitted_one():
    s, L, ctrl, run = _setup()
    learner = ResidualLearner(L, ctrl, run, substeps=2, evaluate=False, fit_options={"epochs": 300})
    train, test = _data(s, 400, 0), _data(s, 200, 1)
    wrong = L.residual.zero_theta()
    _, _, layers, m_out, s_out = L.residual._split(wrong)
    layers[-1][0][:] = 3.0  # a last layer of large weights: accelerations of several m/s^2
    ok, e0, e1 = learner.gate(wrong, test)
    assert not ok and e1 > e0
    theta, rep = learner.fit(train, seed=0)
    ok, e0, e1 = learner.gate(theta, test)
    assert ok and e1 < 0.2 * e0  # the viscous torque is smooth: the fit predicts it well
    # the fit recovers the friction's acceleration: -0.4 phid / inertia, linear in phid
    assert rep.val_rmse[1] < 0.2 * rep.baseline_rmse[1]


def test_learning_rounds_deploy_weights_and_count_fallbacks():
    s, L, ctrl, run = _setup()
    learner = ResidualLearner(L, ctrl, run, substeps=2, exploration_std=0.05, seed=3, fit_options={"epochs": 200})
    hist = learner.learn(rounds=3)
    assert [h.samples for h in hist] == [40, 80, 120]
    assert all(h.evaluation is not None for h in hist)
    deployed = ctrl.p[L.residual_slice]
    assert np.array_equal(deployed, learner.theta)
    accepted = [h.accepted for h in hist]
    assert learner.fallbacks == accepted.count(False)
    if accepted[-1]:
        assert np.any(deployed != L.residual.zero_theta())
    # a gate margin no fit can pass: every round falls back to the nominal model
    s, L2, ctrl2, run2 = _setup()
    strict = ResidualLearner(L2, ctrl2, run2, substeps=2, gate_margin=1e-9, evaluate=False,
                             fit_options={"epochs": 20})
    strict.learn(rounds=2)
    assert strict.fallbacks == 2
    assert np.array_equal(ctrl2.p[L2.residual_slice], L2.residual.zero_theta())


def test_exploring_controller_and_deploy_validate():
    s, L, ctrl, run = _setup()
    with pytest.raises(ValueError, match="exploration std"):
        ExploringController(ctrl, std=-1.0)
    ex = ExploringController(ctrl, std=0.1, seed=1)
    res = simulate_closed_loop(s, ex, [0.0, 0.3, 0.0, 0.0], 0.5, DT, plant_options=PLANT)
    assert np.all(res.u <= 40.0 + 1e-12) and np.all(res.u >= -40.0 - 1e-12)
    assert all("exploration" in st for st in res.stats)
    p = L.parameters(p=[0.0])
    deploy_parameters(ex, p)
    assert np.array_equal(ctrl.p, p)
    with pytest.raises(TypeError, match="with_residual"):
        ResidualLearner(s, ctrl, run)
