"""Costs: quadratic stage costs and the thesis's trajectory cost (3.6)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["QuadraticCost", "trajectory_cost"]


@dataclass(frozen=True)
class QuadraticCost:
    """Stage cost ``L(x, u) = ||x - x_ref||^2_W + ||u - u_ref||^2_V`` with diagonal or full weights.

    It is also a least-squares residual ``r(x, u)`` with ``L = r^T r``, which is what a
    Gauss-Newton Hessian needs.
    """

    W: np.ndarray
    V: np.ndarray
    x_ref: np.ndarray | None = None
    u_ref: np.ndarray | None = None

    def __post_init__(self) -> None:
        W, V = np.atleast_2d(np.asarray(self.W, float)), np.atleast_2d(np.asarray(self.V, float))
        if W.shape[0] == 1 and W.shape[1] > 1:
            W = np.diag(W.ravel())
        if V.shape[0] == 1 and V.shape[1] > 1:
            V = np.diag(V.ravel())
        for name, M in (("W", W), ("V", V)):
            if M.shape[0] != M.shape[1]:
                raise ValueError(f"weight {name} must be square or a diagonal vector, got shape {M.shape}")
            if not np.all(np.isfinite(M)) or not np.allclose(M, M.T):
                raise ValueError(f"weight {name} must be finite and symmetric")
            if np.linalg.eigvalsh(M).min() < -1e-12:
                raise ValueError(f"weight {name} must be positive semidefinite")
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "V", V)
        xr = np.zeros(W.shape[0]) if self.x_ref is None else np.asarray(self.x_ref, float).reshape(W.shape[0])
        ur = np.zeros(V.shape[0]) if self.u_ref is None else np.asarray(self.u_ref, float).reshape(V.shape[0])
        object.__setattr__(self, "x_ref", xr)
        object.__setattr__(self, "u_ref", ur)

    @property
    def nx(self) -> int:
        return self.W.shape[0]

    @property
    def nu(self) -> int:
        return self.V.shape[0]

    def _sqrt(self, M: np.ndarray) -> np.ndarray:
        w, Q = np.linalg.eigh(M)
        return (Q * np.sqrt(np.clip(w, 0, None))) @ Q.T

    def residual(self, x, u):
        """``r(x, u)`` with ``L = r^T r`` (works on CasADi symbols and numbers)."""
        return ca.vertcat(
            ca.mtimes(ca.DM(self._sqrt(self.W)), x - ca.DM(self.x_ref)),
            ca.mtimes(ca.DM(self._sqrt(self.V)), u - ca.DM(self.u_ref)),
        )

    def __call__(self, x, u):
        """``L(x, u)`` for CasADi symbols or NumPy arrays."""
        if isinstance(x, (ca.SX, ca.MX, ca.DM)) or isinstance(u, (ca.SX, ca.MX, ca.DM)):
            dx, du = x - ca.DM(self.x_ref), u - ca.DM(self.u_ref)
            return ca.bilin(ca.DM(self.W), dx, dx) + ca.bilin(ca.DM(self.V), du, du)
        dx = np.asarray(x, float) - self.x_ref
        du = np.asarray(u, float) - self.u_ref
        return float(dx @ self.W @ dx + du @ self.V @ du)

    def terminal(self, x):
        """``L(x, u_ref)``, the stage cost at the reference control (used as terminal term)."""
        return self(x, self.u_ref if not isinstance(x, (ca.SX, ca.MX)) else ca.DM(self.u_ref))


def trajectory_cost(x, u, cost: QuadraticCost, gamma: float, dt: float, x_ref=None, u_ref=None) -> float:
    """The thesis's trajectory cost (3.6): ``sum_{i=0..K} gamma^i L(x_i, u_i) T_s``.

    Parameters
    ----------
    x : array_like, shape (K + 1, nx)
        States ``x_0 .. x_K``.
    u : array_like, shape (K, nu)
        Controls ``u_0 .. u_{K-1}``. The last state has no control of its own; its term is
        ``L(x_K, u_ref)`` (for the swing-up: ``||x_K||^2_W``).
    cost : QuadraticCost
    gamma : float
        Discount per sample.
    dt : float
        Sampling time ``T_s``.
    x_ref, u_ref : array_like, shape (K + 1, nx) and (K, nu), optional
        Time-varying references per sample, instead of the cost's fixed ones.
    """
    x = np.asarray(x, float)
    u = np.asarray(u, float).reshape(len(x) - 1, -1) if len(x) > 1 else np.zeros((0, cost.nu))
    if x.ndim != 2 or x.shape[1] != cost.nx:
        raise ValueError(f"x must have shape (K+1, {cost.nx}), got {x.shape}")
    if u.shape != (x.shape[0] - 1, cost.nu):
        raise ValueError(f"u must have shape ({x.shape[0] - 1}, {cost.nu}), got {u.shape}")
    xr = cost.x_ref if x_ref is None else np.asarray(x_ref, float).reshape(x.shape)
    ur = cost.u_ref if u_ref is None else np.asarray(u_ref, float).reshape(u.shape)
    dx = x - xr
    du = u - ur
    stage = np.einsum("ki,ij,kj->k", dx, cost.W, dx)
    stage[:-1] += np.einsum("ki,ij,kj->k", du, cost.V, du)
    disc = gamma ** np.arange(len(x))
    return float(np.sum(disc * stage) * dt)
