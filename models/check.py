"""Agreement of a system's CasADi twin with Pinocchio's numeric algorithms."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from ocrl.models.system import System

__all__ = ["twin_errors", "model_twin_errors"]


def _sample_box(lo, hi, default: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """Bounds to sample from: unbounded (or absurdly large, as Pinocchio's defaults) become +-default."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    big = 1e6
    return np.where(np.abs(lo) < big, lo, -default), np.where(np.abs(hi) < big, hi, default)


def model_twin_errors(model: pin.Model, n_samples: int = 20, seed: int = 0) -> dict[str, float]:
    """Largest relative error of the twin's RNEA, CRBA, ABA, ABA derivatives and COM vs Pinocchio.

    Errors are ``max |a - b| / (1 + |b|)`` over ``n_samples`` random states drawn with ``seed``.
    """
    from ocrl.models.rbd import SymbolicRigidBody

    tw = SymbolicRigidBody(model)
    q, v, a = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv), ca.SX.sym("a", model.nv)
    ddq = tw.aba(q, v, a)
    f = ca.Function(
        "twin",
        [q, v, a],
        [tw.rnea(q, v, a), tw.crba(q), ddq, ca.jacobian(ddq, q), ca.jacobian(ddq, v), tw.center_of_mass(q)],
    )
    data = model.createData()
    rng = np.random.default_rng(seed)
    lo, hi = _sample_box(model.lowerPositionLimit, model.upperPositionLimit)
    errs = dict.fromkeys(("rnea", "crba", "aba", "aba_dq", "aba_dv", "com"), 0.0)

    def rel(x, y):
        return float(np.max(np.abs(np.asarray(x) - y) / (1.0 + np.abs(y))))

    for _ in range(n_samples):
        qq = rng.uniform(lo, hi)
        vv, aa = rng.normal(size=model.nv), rng.normal(size=model.nv)
        r, M, dd, dq, dv, com = (np.array(o) for o in f(qq, vv, aa))
        pin.computeABADerivatives(model, data, qq, vv, aa)
        errs["rnea"] = max(errs["rnea"], rel(r.ravel(), pin.rnea(model, data, qq, vv, aa)))
        errs["crba"] = max(errs["crba"], rel(M, pin.crba(model, data, qq)))
        errs["aba"] = max(errs["aba"], rel(dd.ravel(), pin.aba(model, data, qq, vv, aa)))
        pin.computeABADerivatives(model, data, qq, vv, aa)
        errs["aba_dq"] = max(errs["aba_dq"], rel(dq, data.ddq_dq))
        errs["aba_dv"] = max(errs["aba_dv"], rel(dv, data.ddq_dv))
        errs["com"] = max(errs["com"], rel(com.ravel(), pin.centerOfMass(model, data, qq)))
    return errs


def twin_errors(system: System, n_samples: int = 20, seed: int = 0) -> dict[str, float]:
    """Twin errors of a system: the rigid-body algorithms, and its full ``ode`` vs the numeric plant."""
    errs = model_twin_errors(system.pin_model, n_samples, seed)
    rng = np.random.default_rng(seed + 1)
    rhs = system.plant_rhs()
    lo, hi = _sample_box(system.x_min, system.x_max)
    e = 0.0
    for _ in range(n_samples):
        x = rng.uniform(lo, hi)
        x[system.nq :] = rng.normal(size=system.nv)
        u = rng.uniform(system.u_min, system.u_max)
        p = system.p0 + rng.uniform(0, 0.1, size=system.np)
        ref = rhs(x, u, p)
        e = max(e, float(np.max(np.abs(np.array(system.ode(x, u, p)).ravel() - ref) / (1 + np.abs(ref)))))
    errs["ode"] = e
    return errs
