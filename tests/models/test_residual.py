"""Learned residual dynamics: the CasADi export against PyTorch's forward pass and autograd, and
the learned System as the OCP, the RTI, IPOPT, the MHE and the EKF see it (against its own
NumPy ``simulate``)."""

import casadi as ca
import numpy as np
import pytest

from ocrl import models
from ocrl.models import MLPResidual

torch = pytest.importorskip("torch")


def _random_residual(n_in, n_out, hidden, seed=0, activation="tanh"):
    res = MLPResidual(n_in, n_out, hidden, activation=activation)
    rng = np.random.default_rng(seed)
    th = res.zero_theta()
    m_in, s_in, layers, m_out, s_out = res._split(th)
    m_in[:] = rng.normal(size=n_in)
    s_in[:] = rng.uniform(0.5, 2.0, n_in)
    for W, b, *_ in layers:
        W[:] = rng.normal(0, 0.7, W.size)
        b[:] = rng.normal(0, 0.3, b.size)
    m_out[:] = rng.normal(size=n_out)
    s_out[:] = rng.uniform(0.5, 3.0, n_out)
    res.theta = res.check_theta(th)
    return res


@pytest.mark.parametrize("hidden,activation", [((64, 64), "tanh"), ((16, 8, 4), "softplus")])
def test_export_equals_torch_forward_and_autograd(hidden, activation):
    res = _random_residual(5, 2, hidden, seed=3, activation=activation)
    net = res.to_torch()
    rng = np.random.default_rng(7)
    Z = rng.normal(0, 2, (40, 5))
    ref = res.torch_forward(net, torch.tensor(Z)).detach().numpy()
    f = res.function()
    out = np.asarray(f(Z.T, res.theta)).T
    assert np.max(np.abs(out - ref)) < 1e-10
    assert np.max(np.abs(res(Z) - ref)) < 1e-10
    z = ca.SX.sym("z", 5)
    J = ca.Function("J", [z], [ca.jacobian(res.casadi(z, ca.DM(res.theta)), z)])
    for row in Z[:8]:
        jt = torch.autograd.functional.jacobian(lambda zz: res.torch_forward(net, zz[None])[0], torch.tensor(row))
        assert np.max(np.abs(np.asarray(J(row)) - jt.numpy())) < 1e-10


def test_output_is_bounded_and_zero_theta_is_zero():
    res = _random_residual(3, 2, (8,), seed=1)
    _, _, _, m_out, s_out = res._split(res.theta)
    r = res(np.random.default_rng(0).normal(0, 1e3, (200, 3)))
    assert np.all(np.abs(r - m_out) <= res.bound * s_out + 1e-12)
    zero = res.copy(res.zero_theta())
    assert np.all(zero(np.ones((4, 3))) == 0.0)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="activation"):
        MLPResidual(2, 1, activation="relu6")
    res = MLPResidual(2, 1, (4,))
    with pytest.raises(ValueError, match="theta must have"):
        res.check_theta(np.zeros(3))
    s = models.get_system("cart_pendulum")
    with pytest.raises(ValueError, match="accelerations"):
        s.with_residual(MLPResidual(5, 3, (4,)))
    with pytest.raises(ValueError, match="unknown residual input"):
        s.with_residual(MLPResidual(2, 2, (4,)), inputs=["sd", "omega"])
    with pytest.raises(ValueError, match="fit needs"):
        MLPResidual(2, 2, (4,)).fit(np.zeros((5, 2)), np.zeros((5, 2)))


def _learned_cart(hidden=(8, 8)):
    s = models.get_system("cart_pendulum")
    res = _random_residual(3, 2, hidden, seed=5)
    return s, s.with_residual(res, inputs=["sd", "phid", "F"])


def test_learned_system_maps_agree_with_simulate():
    s, L = _learned_cart()
    assert L.np == s.np + L.residual.n_theta
    x, u, dt = np.array([0.1, 2.0, -0.5, 1.5]), np.array([3.0]), 0.05
    ref = L.simulate(x, u, dt, options=models.PlantOptions(substeps=4))
    F = L.rk4(dt, 4)
    assert np.max(np.abs(np.asarray(F(x, u, L.p0)).ravel() - ref)) < 1e-12
    # the residual's effect is [dt^2/2 r; dt r] on top of the nominal map
    r = L.residual(np.array([x[2], x[3], u[0]]))
    nominal = s.simulate(x, u, dt, options=models.PlantOptions(substeps=4))
    assert np.allclose(ref - nominal, np.r_[dt * dt / 2 * r, dt * r], atol=1e-12)
    # the nominal parameters switch the residual off exactly
    off = L.nominal_parameters()
    assert np.max(np.abs(np.asarray(F(x, u, off)).ravel() - nominal)) < 1e-12


def test_ocp_ipopt_rti_and_mhe_predict_with_the_residual():
    from ocrl.estimation.mhe import MovingHorizonEstimator
    from ocrl.ocp import OCP, QuadraticCost
    from ocrl.ocp.rti import RealTimeIteration
    from ocrl.ocp.transcription import MultipleShooting

    s, L = _learned_cart()
    dt = 0.05
    cost = QuadraticCost(np.diag([1.0, 1.0, 0.1, 0.1]), np.array([[1e-3]]))
    ocp = OCP.from_system(L, horizon=0.5, dt=dt, x0=[0.0, 3.0, 0.0, 0.0], cost=cost, substeps=3)
    assert ocp.residual is not None
    x, u = np.array([0.1, 2.5, 0.4, -1.0]), np.array([5.0])
    ref = L.simulate(x, u, dt, options=models.PlantOptions(substeps=3))
    ms = MultipleShooting(ocp)
    assert np.max(np.abs(np.asarray(ms.F(x, u, L.p0)).ravel() - ref)) < 1e-12
    rti = RealTimeIteration(ocp)
    lin = rti._interval_linearisation(*(ca.SX.sym(n, k) for n, k in (("x", 4), ("u", 1), ("p", L.np))))
    xn, A, _ = lin(x, u, L.p0)
    assert np.max(np.abs(np.asarray(xn).ravel() - ref)) < 1e-12
    # A against central differences of the learned map
    eps = 1e-6
    num = np.column_stack([(L.simulate(x + eps * e, u, dt, options=models.PlantOptions(substeps=3))
                            - L.simulate(x - eps * e, u, dt, options=models.PlantOptions(substeps=3))) / (2 * eps)
                           for e in np.eye(4)])
    assert np.max(np.abs(np.asarray(A) - num)) < 1e-6
    # the MHE's model: its one-step map and sensitivities are the learned ones
    mhe = MovingHorizonEstimator(L, dt, horizon=6, estimate=("mu",), substeps=3, meas_std=1e-3, p_init=L.p0)
    assert np.max(np.abs(np.asarray(mhe._F(x, u, L.p0)).ravel() - ref)) < 1e-12
    xs, _, _ = mhe._step(x, u, L.p0[:1], L.p0)
    assert np.max(np.abs(np.asarray(xs).ravel() - ref)) < 1e-12
    # on data of the learned model with mu = 0.3, the MHE on the learned System recovers mu, the
    # one on the nominal System (which lacks the residual) does not
    p_true = L.p0.copy()
    p_true[0] = 0.3
    X, U = [np.array([0.0, 2.0, 0.0, 1.0])], [np.array([8.0 * np.sin(0.7 * k)]) for k in range(12)]
    for uk in U:
        X.append(L.simulate(X[-1], uk, dt, p=p_true, options=models.PlantOptions(substeps=3)))
    learned = mhe.estimate_batch(np.array(X), np.array(U))
    nominal = MovingHorizonEstimator(s, dt, horizon=6, estimate=("mu",), substeps=3, meas_std=1e-3)
    plain = nominal.estimate_batch(np.array(X), np.array(U))
    assert abs(learned.p_hat[-1, 0] - 0.3) < 1e-3
    assert abs(plain.p_hat[-1, 0] - 0.3) > 10 * abs(learned.p_hat[-1, 0] - 0.3)
    # new weights are data: set_fixed_parameters changes the model without a rebuild
    mhe.set_fixed_parameters(L.nominal_parameters())
    assert np.max(np.abs(np.asarray(mhe._F(x, u, mhe.p_full)).ravel()
                         - s.simulate(x, u, dt, p=mhe.p_full[:1], options=models.PlantOptions(substeps=3)))) < 1e-12


def test_ipopt_solution_follows_the_learned_model():
    from ocrl.ocp import OCP, IpoptSolver, QuadraticCost

    s, L = _learned_cart((6,))
    cost = QuadraticCost(np.diag([1.0, 2.0, 0.1, 0.1]), np.array([[1e-2]]))
    ocp = OCP.from_system(L, horizon=0.6, dt=0.05, x0=[0.0, 0.5, 0.0, 0.0], cost=cost, substeps=2)
    sol = IpoptSolver(ocp).solve()
    assert sol.success
    opts = models.PlantOptions(substeps=2)
    for k in range(len(sol.u)):
        assert np.max(np.abs(L.simulate(sol.x[k], sol.u[k], 0.05, options=opts) - sol.x[k + 1])) < 1e-6
    # and not the nominal model's: the residual matters on this trajectory
    gaps = [np.max(np.abs(s.simulate(sol.x[k], sol.u[k], 0.05, options=opts) - sol.x[k + 1]))
            for k in range(len(sol.u))]
    assert max(gaps) > 1e-3


def test_residual_round_trips_through_a_dict():
    res = _random_residual(4, 2, (5, 3), seed=9)
    back = MLPResidual.from_dict(res.to_dict())
    z = np.random.default_rng(0).normal(size=(7, 4))
    assert np.array_equal(back(z), res(z))
    with pytest.raises(ValueError, match="needs"):
        MLPResidual.from_dict({"n_in": 2})
