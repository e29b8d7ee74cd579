"""LQR around an equilibrium: CasADi linearization, zero-order-hold discretization, ``control.dlqr``.

>>> import numpy as np
>>> from ocrl import models
>>> from ocrl.ocp.lqr import LQRController
>>> cart = models.get_system("cart_pendulum")
>>> lqr = LQRController(cart, Q=np.diag([2, 1, 0.2, 0.5]), R=[[5e-4]], dt=0.05, wrap=(1,))
>>> lqr.K.shape, lqr.P.shape
((1, 4), (4, 4))
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from ocrl.models.system import System
from ocrl.ocp.controller import LinearFeedback

__all__ = ["linearize", "discretize", "dlqr", "LQRController"]

_JAC_KEY = ("ocp.lqr", "ode_jacobians")


def _jacobians(system: System) -> ca.Function:
    """``(x, u, p) -> (df/dx, df/du)`` of ``system.ode``, built once per system (cached in ``extras``)."""
    if _JAC_KEY not in system.extras:
        x, u, p = system.symbols
        xdot = system.ode(x, u, p)
        system.extras[_JAC_KEY] = ca.Function(
            "ode_jac", [x, u, p], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)], ["x", "u", "p"], ["A", "B"]
        )
    return system.extras[_JAC_KEY]


def linearize(system: System, x_eq, u_eq, p=None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians of ``system.ode`` at ``(x_eq, u_eq)``.

    Parameters
    ----------
    system : System
    x_eq : array_like, shape (nx,)
        Linearization state (not required to be an equilibrium here).
    u_eq : array_like, shape (nu,)
        Linearization control.
    p : array_like, shape (np,), optional
        Model parameters; defaults to ``system.p0``.

    Returns
    -------
    A : numpy.ndarray, shape (nx, nx)
        ``d ode / d x``.
    B : numpy.ndarray, shape (nx, nu)
        ``d ode / d u``.
    """
    x_eq = system.check_state(x_eq)
    u_eq = system.check_control(u_eq)
    p = system.check_params(p)
    A, B = _jacobians(system)(x_eq, u_eq, p)
    return np.array(A, dtype=float).reshape(system.nx, system.nx), np.array(B, dtype=float).reshape(
        system.nx, system.nu
    )


def discretize(A, B, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of ``xdot = A x + B u`` with sampling time ``dt``.

    ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    dt : float
        Sampling time (s), positive.

    Returns
    -------
    Ad : numpy.ndarray, shape (n, n)
    Bd : numpy.ndarray, shape (n, m)
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = B.reshape(n, -1) if B.ndim < 2 else B
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows, got shape {B.shape}")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    m = B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def _weight(M, n: int, name: str, definite: bool) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim == 0 or M.ndim == 1:
        M = np.diag(np.broadcast_to(M, (n,)))
    if M.shape != (n, n):
        raise ValueError(f"{name} must be ({n}, {n}) or a diagonal of length {n}, got shape {M.shape}")
    if not np.all(np.isfinite(M)) or not np.allclose(M, M.T):
        raise ValueError(f"{name} must be finite and symmetric")
    eig = np.linalg.eigvalsh(M).min()
    if (definite and eig <= 0) or eig < -1e-12:
        raise ValueError(f"{name} must be positive {'definite' if definite else 'semidefinite'}, min eigenvalue {eig}")
    return M


def dlqr(Ad, Bd, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Discrete infinite-horizon LQR via ``control.dlqr``.

    Minimizes ``sum_k x_k' Q x_k + u_k' R u_k`` for ``x_{k+1} = Ad x_k + Bd u_k``, ``u = -K x``.

    Parameters
    ----------
    Ad : array_like, shape (n, n)
    Bd : array_like, shape (n, m)
    Q : array_like, shape (n, n) or (n,)
        State weight (a vector is a diagonal), positive semidefinite.
    R : array_like, shape (m, m), (m,) or scalar
        Control weight, positive definite.

    Returns
    -------
    K : numpy.ndarray, shape (m, n)
        Optimal gain.
    P : numpy.ndarray, shape (n, n)
        Solution of the discrete algebraic Riccati equation (cost-to-go ``x' P x``).
    """
    Ad = np.atleast_2d(np.asarray(Ad, dtype=float))
    n = Ad.shape[0]
    Bd = np.asarray(Bd, dtype=float).reshape(n, -1)
    Q = _weight(Q, n, "Q", definite=False)
    R = _weight(R, Bd.shape[1], "R", definite=True)
    import control  # python-control takes ~1 s to import: only when an LQR is computed

    K, P, _ = control.dlqr(Ad, Bd, Q, R)
    return np.asarray(K, dtype=float), np.asarray(P, dtype=float)


class LQRController(LinearFeedback):
    """Discrete LQR of ``system.ode`` linearized at ``(x_eq, u_eq)`` and held with zero order.

    ``u = clip(u_eq - K (x - x_eq), system.u_min, system.u_max)`` with ``K`` from ``control.dlqr`` on
    :func:`discretize` ``(A, B, dt)``. Follows the :class:`~ocrl.ocp.controller.Controller` protocol.

    Parameters
    ----------
    system : System
    Q : array_like, shape (nx, nx) or (nx,)
        State weight (positive semidefinite; a vector is a diagonal).
    R : array_like, shape (nu, nu), (nu,) or scalar
        Control weight (positive definite).
    dt : float
        Sampling time (s) of the controller.
    x_eq : array_like, shape (nx,), optional
        Equilibrium state (zeros by default: the cart-pendulum upright at ``s = 0``).
    u_eq : array_like, shape (nu,), optional
        Equilibrium control (zeros by default).
    p : array_like, shape (np,), optional
        Model parameters (``system.p0`` by default).
    wrap : sequence of int, optional
        Angle states wrapped into ``(-pi, pi]`` around ``x_eq`` before the feedback (cart-pendulum:
        ``(1,)``).
    check_equilibrium : bool
        Raise ``ValueError`` if ``ode(x_eq, u_eq, p)`` is not (numerically) zero.

    Attributes
    ----------
    A, B : numpy.ndarray
        Continuous-time Jacobians.
    Ad, Bd : numpy.ndarray
        Zero-order-hold discretization.
    K : numpy.ndarray, shape (nu, nx)
        Gain.
    P : numpy.ndarray, shape (nx, nx)
        Discrete Riccati solution; ``(x - x_eq)' P (x - x_eq)`` is the LQR cost-to-go (per sample,
        without ``dt``), usable as an NMPC terminal cost.
    poles : numpy.ndarray
        Eigenvalues of ``Ad - Bd K``.
    """

    def __init__(
        self,
        system: System,
        Q,
        R,
        dt: float,
        x_eq=None,
        u_eq=None,
        p=None,
        wrap: Sequence[int] | None = None,
        check_equilibrium: bool = True,
    ) -> None:
        x_eq = np.zeros(system.nx) if x_eq is None else system.check_state(x_eq)
        u_eq = np.zeros(system.nu) if u_eq is None else system.check_control(u_eq)
        p = system.check_params(p)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if check_equilibrium:
            xdot = np.array(system.ode(x_eq, u_eq, p), dtype=float).ravel()
            if np.max(np.abs(xdot)) > 1e-8:
                raise ValueError(
                    f"{system.name}: (x_eq={x_eq.tolist()}, u_eq={u_eq.tolist()}) is not an equilibrium, "
                    f"ode = {xdot.tolist()} (pass check_equilibrium=False to linearize anyway)"
                )
        self.system = system
        self.dt = float(dt)
        self.p = p
        self.A, self.B = linearize(system, x_eq, u_eq, p)
        self.Ad, self.Bd = discretize(self.A, self.B, self.dt)
        self.Q = _weight(Q, system.nx, "Q", definite=False)
        self.R = _weight(R, system.nu, "R", definite=True)
        K, self.P = dlqr(self.Ad, self.Bd, self.Q, self.R)
        super().__init__(K, x_ref=x_eq, u_ref=u_eq, u_min=system.u_min, u_max=system.u_max, wrap=wrap)
        self.poles = np.linalg.eigvals(self.Ad - self.Bd @ self.K)

    def cost_to_go(self, x) -> float:
        """``e' P e`` with ``e = x - x_eq`` (angles wrapped): the LQR value of ``x``."""
        e = self.error(x)
        return float(e @ self.P @ e)

    def __repr__(self) -> str:
        return f"LQRController({self.system.name!r}, dt={self.dt}, K={np.round(self.K, 4).tolist()})"
