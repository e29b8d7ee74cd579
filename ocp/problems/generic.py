"""Problems for any :class:`~ocrl.models.System`: regulation to a goal, point-to-point with a
terminal set, tracking of a time-varying reference.

Each returns an :class:`~ocrl.ocp.OCP` that IPOPT, SQP, ``IdealNMPC``, ``RealTimeIteration`` and
``make_env`` take as it is; keyword arguments beyond the named ones (``path_constraints``,
``x_min``, ``p``, ``gamma``...) go to :meth:`OCP.from_system`. The RK4 substeps default to the
System's own resolution (``ceil(dt / system.substep)``), the step its estimators use too.

>>> import numpy as np
>>> from ocrl import models
>>> from ocrl.ocp.problems import regulation_ocp
>>> ocp = regulation_ocp(models.get_system("cart_pendulum"), x0=[0.5, 0.1, 0, 0], horizon=2.0, dt=0.05)
>>> ocp.N, ocp.substeps, ocp.cost.x_ref.tolist()
(40, 10, [0.0, 0.0, 0.0, 0.0])
"""

from __future__ import annotations

import math
from collections.abc import Callable

import casadi as ca
import numpy as np

from ocrl.ocp.cost import QuadraticCost
from ocrl.ocp.problem import OCP

__all__ = ["regulation_ocp", "point_to_point_ocp", "tracking_ocp"]


def _weights(system, q_weights, r_weights) -> tuple[np.ndarray, np.ndarray]:
    q = np.ones(system.nx) if q_weights is None else np.asarray(q_weights, float).reshape(-1)
    r = np.full(system.nu, 0.01) if r_weights is None else np.asarray(r_weights, float).reshape(-1)
    if q.shape != (system.nx,):
        raise ValueError(f"q_weights needs {system.nx} entries ({system.state_names}), got {q.size}")
    if r.shape != (system.nu,):
        raise ValueError(f"r_weights needs {system.nu} entries ({system.control_names}), got {r.size}")
    return np.diag(q), np.diag(r)


def _goal(system, goal) -> np.ndarray:
    g = np.zeros(system.nx) if goal is None else np.asarray(goal, float).reshape(-1)
    if g.shape != (system.nx,) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal needs {system.nx} finite entries ({system.state_names}), got {goal!r}")
    return g


def _substeps(system, dt: float, substeps: int | None) -> int:
    return max(1, math.ceil(dt / system.substep - 1e-9)) if substeps is None else int(substeps)


def regulation_ocp(system, x0, horizon: float, dt: float, goal=None, q_weights=None, r_weights=None,
                   u_ref=None, substeps: int | None = None, **kwargs) -> OCP:
    """``min sum_k dt (||x_k - goal||^2_Q + ||u_k - u_ref||^2_R) + dt ||x_N - goal||^2_Q``.

    Parameters
    ----------
    system : System
    x0 : array_like
        Start state.
    horizon, dt : float
        Horizon and sampling time (s).
    goal : array_like, optional
        The state to reach and hold (default: zeros).
    q_weights, r_weights : array_like, optional
        Diagonals of ``Q`` (default ones) and ``R`` (default 0.01).
    u_ref : array_like, optional
        The control at the goal (default zeros; e.g. the gravity torque of an arm's goal posture).
    substeps : int, optional
        RK4 substeps per sample (default: the System's resolution).
    """
    Q, R = _weights(system, q_weights, r_weights)
    cost = QuadraticCost(Q, R, x_ref=_goal(system, goal), u_ref=u_ref)
    return OCP.from_system(system, horizon=horizon, dt=dt, x0=x0, cost=cost,
                           substeps=_substeps(system, dt, substeps), **kwargs)


def point_to_point_ocp(system, x0, goal, horizon: float, dt: float, terminal: str = "equality",
                       tolerance=0.01, q_weights=None, r_weights=None, substeps: int | None = None,
                       **kwargs) -> OCP:
    """From ``x0`` to ``goal`` in ``horizon`` seconds, the arrival imposed as a terminal constraint.

    Parameters
    ----------
    terminal : {"equality", "set"}
        ``x_N = goal``, or the box ``|x_N - goal| <= tolerance`` (per state).
    tolerance : float or array_like
        Half-widths of the terminal box (``terminal="set"``).
    q_weights, r_weights : array_like, optional
        Stage weights (default: ``Q = 0``, a pure control-effort cost ``R = 0.01``, unless given).

    Other parameters are as :func:`regulation_ocp`; no terminal cost (the constraint replaces it).
    """
    g = _goal(system, goal)
    if terminal not in ("equality", "set"):
        raise ValueError(f"terminal must be 'equality' or 'set', got {terminal!r}")
    Q, R = _weights(system, np.zeros(system.nx) if q_weights is None else q_weights, r_weights)
    cost = QuadraticCost(Q, R, x_ref=g)
    rows: dict[str, Callable] = {}
    if terminal == "equality":
        rows["terminal_equality"] = lambda x: x - ca.DM(g)
    else:
        tol = np.broadcast_to(np.asarray(tolerance, float), (system.nx,))
        if not np.all(tol > 0):
            raise ValueError(f"tolerance must be > 0, got {tolerance!r}")
        rows["terminal_constraints"] = lambda x: ca.vertcat(ca.DM(tol) - (x - ca.DM(g)), ca.DM(tol) + (x - ca.DM(g)))
    return OCP.from_system(system, horizon=horizon, dt=dt, x0=x0, cost=cost, terminal_cost=None,
                           substeps=_substeps(system, dt, substeps), **rows, **kwargs)


def tracking_ocp(system, reference: Callable, x0, horizon: float, dt: float, q_weights=None, r_weights=None,
                 substeps: int | None = None, **kwargs) -> OCP:
    """Track ``reference(t)`` (times ``(K,)`` -> states ``(K, nx)`` or states and controls
    ``(K, nx + nu)``), read at every node's time in every solve (see :attr:`OCP.reference`).

    Other parameters are as :func:`regulation_ocp`.
    """
    Q, R = _weights(system, q_weights, r_weights)
    return OCP.from_system(system, horizon=horizon, dt=dt, x0=x0, cost=QuadraticCost(Q, R), reference=reference,
                           substeps=_substeps(system, dt, substeps), **kwargs)
