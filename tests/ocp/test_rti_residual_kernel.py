"""The RTI kernel's batched learned residual (``ocp/csrc/mlp_residual.c``) against CasADi: the
residual's values and Jacobians at the plan, the interval linearisation they complete, new weights
without a rebuild, and closed loops (the batched kernel, the kernel with the residual in its
generated code, and the NumPy path) giving the same controls."""

import casadi as ca
import numpy as np
import pytest

from ocrl import models
from ocrl.models import MLPResidual
from ocrl.models.residual import mlp_spec
from ocrl.ocp import OCP, QuadraticCost
from ocrl.ocp.closed_loop import simulate_closed_loop
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.kernel import kernel_available
from ocrl.ocp.rti import RealTimeIteration

pytestmark = pytest.mark.skipif(not kernel_available(), reason="needs a C compiler and CasADi's HPIPM")

X0 = np.array([0.0, 3.0, 0.0, 0.0])


def _random_theta(res, seed):
    rng = np.random.default_rng(seed)
    th = res.zero_theta()
    m_in, s_in, layers, m_out, s_out = res._split(th)
    m_in[:] = rng.normal(size=m_in.size)
    s_in[:] = rng.uniform(0.5, 2.0, s_in.size)
    for W, b, *_ in layers:
        W[:] = rng.normal(0, 0.5, W.size)
        b[:] = rng.normal(0, 0.3, b.size)
    m_out[:] = rng.normal(0, 0.5, m_out.size)
    s_out[:] = rng.uniform(0.5, 1.5, s_out.size)
    return res.check_theta(th)


def _learned(hidden, activation, inputs, seed=5):
    s = models.get_system("cart_pendulum")
    n_in = 5 if inputs is None else len(inputs)
    res = MLPResidual(n_in, 2, hidden, activation=activation)
    res.theta = _random_theta(res, seed)
    return s, s.with_residual(res, inputs=inputs)


def _ocp(L, substeps=3, residual=None):
    cost = QuadraticCost(np.diag([1.0, 1.0, 0.1, 0.1]), np.array([[1e-3]]))
    ocp = OCP.from_system(L, horizon=0.5, dt=0.05, x0=X0, cost=cost, substeps=substeps)
    if residual is not None:
        import dataclasses

        ocp = dataclasses.replace(ocp, residual=residual)
    return ocp


def _rti(ocp, **kw):
    return RealTimeIteration(ocp, init_solver=IpoptSolver(ocp, codegen=False), init_multistart=False, **kw)


def _casadi_residual(L):
    x, u, p = ca.SX.sym("x", L.nx), ca.SX.sym("u", L.nu), ca.SX.sym("p", L.np)
    r = L.acceleration_residual()(x, u, p)
    z = ca.vertcat(x, u)[list(L.residual_inputs)]
    return ca.Function("g", [x, u, p], [r, ca.jacobian(r, z)])


@pytest.mark.parametrize("hidden,activation,inputs,substeps", [
    ((8, 8), "tanh", ["sd", "phid", "F"], 3),
    ((13, 6, 5), "softplus", None, 1),
    ((7,), "tanh", ["phi", "F"], 2),
    ((), "tanh", ["sd", "phid"], 2),  # no hidden layer
])
def test_batched_residual_and_linearisation_equal_casadi(hidden, activation, inputs, substeps):
    _, L = _learned(hidden, activation, inputs)
    ocp = _ocp(L, substeps)
    spec = mlp_spec(ocp.residual)
    assert spec is not None and spec.theta_offset == 1 and spec.inputs == L.residual_inputs
    rti = _rti(ocp)
    assert rti.kernel_residual
    rti.reset(X0)
    g = _casadi_residual(L)
    w = rti._kernel.plan()
    X, U = rti.ms.unpack(w)
    R, J = rti._kernel.residual_at_plan()
    for k in range(ocp.N):
        r_ref, j_ref = (np.asarray(a) for a in g(X[k], U[k], ocp.p))
        assert np.max(np.abs(R[k] - r_ref.ravel())) < 1e-10
        assert np.max(np.abs(J[k] - j_ref)) < 1e-10
    # the kernel's linearisation completed with them is the CasADi one (value and Jacobians)
    sym = [ca.SX.sym(n, k) for n, k in (("x", L.nx), ("u", L.nu), ("p", L.np))]
    ref = rti._interval_linearisation(*sym)
    fn = rti.kernel_linearisation
    assert fn.n_in() == 5 and rti._lin_p is not None and rti._lin_p.size == 1  # theta not mapped
    F, A, B = (np.asarray(v) for v in fn(w, ocp.p, 0.0, R.T, J.transpose(1, 2, 0).reshape(2, -1, order="F"))[:3])
    nx, nu = L.nx, L.nu
    for k in range(ocp.N):
        xn, Ak, Bk = (np.asarray(v) for v in ref(X[k], U[k], ocp.p))
        assert np.max(np.abs(F[:, k] - xn.ravel())) < 1e-10
        assert np.max(np.abs(A[:, k * nx : (k + 1) * nx] - Ak)) < 1e-10
        assert np.max(np.abs(B[:, k * nu : (k + 1) * nu] - Bk)) < 1e-10
    # new weights are runtime data: no rebuild, the kernel's residual follows them
    path = rti._kernel.path
    th2 = _random_theta(L.residual, seed=11)
    rti.set_parameters(L.parameters(theta=th2, p=[0.0]))
    R2, _ = rti._kernel.residual_at_plan()
    assert rti._kernel.path == path
    r2 = np.asarray(g(X[0], U[0], L.parameters(theta=th2, p=[0.0]))[0]).ravel()
    assert np.max(np.abs(R2[0] - r2)) < 1e-10 and np.max(np.abs(R2[0] - R[0])) > 1e-3


def test_closed_loop_batched_kernel_equals_generated_kernel_and_numpy_path():
    _, L = _learned((8, 8), "tanh", ["sd", "phid", "F"])
    ocp = _ocp(L)
    # the same residual as a plain CasADi function (no spec): the kernel's generated code holds it
    x, u, p = ca.SX.sym("x", L.nx), ca.SX.sym("u", L.nu), ca.SX.sym("p", L.np)
    plain = ca.Function("residual", [x, u, p], [L.acceleration_residual()(x, u, p)])
    assert mlp_spec(plain) is None
    runs = {}
    for name, o, kw in [("batched", ocp, {"backend": "kernel"}), ("generated", _ocp(L, residual=plain),
                                                                   {"backend": "kernel"}),
                        ("numpy", ocp, {"backend": "python"})]:
        ctrl = _rti(o, **kw)
        assert ctrl.kernel_residual == (name == "batched")
        res = simulate_closed_loop(L, ctrl, X0, 0.4, 0.05, p_true=L.p0)
        runs[name] = np.asarray(res.u)
    assert np.max(np.abs(runs["batched"] - runs["generated"])) < 1e-8
    # the NumPy path's QP solvers (ProxSuite, HPIPM's sparse fallback) stop at their own
    # tolerances: on this problem its controls differ from the kernel's by ~1e-4 with the nominal
    # model as well
    assert np.max(np.abs(runs["batched"] - runs["numpy"])) < 1e-2
