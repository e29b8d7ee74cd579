"""Optimal control problems as data."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from ocrl.ocp.cost import QuadraticCost

__all__ = ["OCP", "as_vector", "reference_values"]


def as_vector(value, what: str):
    """A CasADi column from a constraint function's result: a CasADi vector, or a sequence of
    scalar expressions (``[x[0] - 1, 2 - x[1]]``)."""
    if isinstance(value, list | tuple):
        if not value:
            raise ValueError(f"{what} returned an empty sequence")
        value = ca.vertcat(*value)
    if not isinstance(value, ca.SX | ca.MX | ca.DM):
        value = ca.DM(np.asarray(value, float))
    if value.size2() != 1:
        if value.size1() == 1:
            return value.T
        raise ValueError(f"{what} must return a vector, got shape {value.shape}")
    return value

def reference_values(reference: Callable, t, nx: int, nu: int, u_ref) -> tuple[np.ndarray, np.ndarray]:
    """A time-varying reference at the times ``t``: state references ``(K, nx)`` and control
    references ``(K, nu)`` (``u_ref`` repeated when the reference gives states only).

    Raises
    ------
    ValueError
        If ``reference(t)`` is not of shape ``(K, nx)`` or ``(K, nx + nu)``, or not finite.
    """
    t = np.atleast_1d(np.asarray(t, float))
    r = np.asarray(reference(t), float)
    if r.ndim == 1 and nx == 1:
        r = r.reshape(-1, 1)
    K = t.size
    if r.shape not in ((K, nx), (K, nx + nu)):
        raise ValueError(f"reference(t) for {K} times must return shape ({K}, {nx}) or ({K}, {nx + nu}), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"reference(t) returned NaN or inf at t = {t[0]}..{t[-1]}")
    ur = r[:, nx:] if r.shape[1] == nx + nu else np.tile(np.asarray(u_ref, float), (K, 1))
    return r[:, :nx], ur


_INTEGRATORS = ("rk4", "cvodes")


def _vec(name: str, value, n: int, fill: float) -> np.ndarray:
    if value is None:
        return np.full(n, fill)
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1 and n > 1:
        arr = np.full(n, arr.item())
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(value)}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} contains NaN: {arr}")
    return arr


@dataclass
class OCP:
    """A discrete-time optimal control problem over ``N = horizon / dt`` intervals.

    ``minimise  sum_{k<N} gamma^k L(x_k, u_k) dt + gamma^N V_f(x_N)``
    ``subject to x_{k+1} = F(x_k, u_k, p)`` (the ODE integrated over ``dt`` with a held control),
    ``x_0 = x0``, state and control bounds, and path constraints ``g(x_k, u_k) >= 0``.

    Parameters
    ----------
    ode : casadi.Function
        ``(x, u, p) -> xdot``; e.g. ``System.ode``.
    horizon, dt : float
        Horizon ``T`` and sampling time ``T_s`` (``T / T_s`` must be an integer).
    x0 : array_like
        Initial state.
    cost : QuadraticCost, optional
        Quadratic stage cost ``L``; also gives the Gauss-Newton residual.
    stage_cost : callable, optional
        General stage cost ``(x, u) -> scalar`` on CasADi symbols, used when ``cost`` is None.
    stage_residual : callable, optional
        Nonlinear least-squares stage cost ``L = r(x, u)^T r(x, u)``, ``(x, u) -> r`` on CasADi
        symbols (when ``cost`` and ``stage_cost`` are None); Gauss-Newton solvers (RTI) use
        ``2 J^T J`` as its Hessian.
    terminal_cost : callable or None or "stage"
        ``V_f(x)``. The default ``"stage"`` is ``dt * L(x_N, u_ref)``, which makes the objective the
        thesis's trajectory cost (3.6). ``None`` means no terminal cost.
    gamma : float
        Discount per interval, in (0, 1].
    p : array_like
        Model parameters handed to ``ode``.
    x_min, x_max, u_min, u_max : array_like, optional
        Bounds (``+-inf`` where absent).
    path_constraints : callable, optional
        ``(x, u) -> g`` with ``g >= 0`` required at every interval (a CasADi vector or any
        sequence of scalar expressions).
    path_at_terminal : bool
        Also require the path constraints at the last node, ``g(x_N, u_{N-1}) >= 0``.
    terminal_constraints : callable, optional
        ``x -> h`` with ``h >= 0`` required at ``x_N`` (a terminal set).
    terminal_equality : callable, optional
        ``x -> e`` with ``e = 0`` required at ``x_N`` (e.g. ``lambda x: x - x_goal``).
    reference : callable, optional
        A time-varying reference of the ``QuadraticCost``: ``t -> r`` on an array of times (shape
        ``(K,)``) returning shape ``(K, nx)`` (state references) or ``(K, nx + nu)`` (states and
        controls). Every solve evaluates it at the nodes' times ``t0 + k dt`` (``t0``: 0 for an OCP
        solve, the sample time in a controller), so the reference moves along the horizon and from
        sample to sample; the cost's ``x_ref`` / ``u_ref`` are not used (``u_ref`` is, for a state-only
        reference).
    integrator : {"rk4", "cvodes"}
        Fixed-step RK4 with ``substeps`` steps per interval, or CVODES with ``tol``.
    residual : casadi.Function, optional
        ``(x, u, p) -> r``: a learned acceleration (``nx / 2`` entries, the state ``[q, v]`` with
        ``nq = nv``) held over each interval and added to its RK4 map as ``[dt^2 / 2 r; dt r]``
        (:meth:`ocrl.models.System.with_residual`; :meth:`from_system` sets it).
    substeps : int
    tol : float
        CVODES absolute and relative tolerance (the thesis's Ch. 3.4: 1e-6).
    state_names, control_names : tuple of str
    """

    ode: ca.Function
    horizon: float
    dt: float
    x0: np.ndarray
    cost: QuadraticCost | None = None
    stage_cost: Callable | None = None
    stage_residual: Callable | None = None
    terminal_cost: Callable | str | None = "stage"
    gamma: float = 1.0
    p: np.ndarray | None = None
    x_min: np.ndarray | None = None
    x_max: np.ndarray | None = None
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None
    path_constraints: Callable | None = None
    path_at_terminal: bool = False
    terminal_constraints: Callable | None = None
    terminal_equality: Callable | None = None
    reference: Callable | None = None
    integrator: str = "rk4"
    substeps: int = 5
    residual: ca.Function | None = None
    tol: float = 1e-6
    state_names: tuple[str, ...] = field(default_factory=tuple)
    control_names: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not isinstance(self.ode, ca.Function) or self.ode.n_in() != 3:
            raise ValueError("ode must be a casadi.Function (x, u, p) -> xdot")
        nx, nu, npar = (self.ode.size1_in(i) for i in range(3))
        if self.ode.size1_out(0) != nx:
            raise ValueError(f"ode returns {self.ode.size1_out(0)} entries for a state of {nx}")
        for name in ("horizon", "dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        n = self.horizon / self.dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            raise ValueError(f"horizon {self.horizon} must be a whole number of samples dt={self.dt}")
        if not (0 < self.gamma <= 1):
            raise ValueError(f"discount gamma must be in (0, 1], got {self.gamma}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"integrator must be one of {_INTEGRATORS}, got {self.integrator!r}")
        if int(self.substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if self.residual is not None:
            r = self.residual
            if (not isinstance(r, ca.Function) or r.n_in() != 3 or r.n_out() != 1
                    or [r.size1_in(i) for i in range(3)] != [nx, nu, npar] or 2 * r.size1_out(0) != nx):
                raise ValueError(f"residual must be a casadi.Function (x, u, p) -> r of nx/2 = {nx / 2:g} "
                                 f"accelerations (e.g. ResidualSystem.acceleration_residual()), got {r!r}")
            if self.integrator != "rk4":
                raise ValueError("a residual needs integrator='rk4' (it is added to the RK4 map of each interval)")
        x0 = np.asarray(self.x0, float).reshape(-1)
        if x0.shape != (nx,):
            raise ValueError(f"x0 must have {nx} entries, got shape {np.shape(self.x0)}")
        if not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 contains NaN or inf: {x0}")
        self.x0 = x0
        self.p = _vec("p", np.zeros(npar) if self.p is None else self.p, npar, 0.0)
        if not np.all(np.isfinite(self.p)):
            raise ValueError(f"p must be finite: {self.p}")
        self.x_min = _vec("x_min", self.x_min, nx, -np.inf)
        self.x_max = _vec("x_max", self.x_max, nx, np.inf)
        self.u_min = _vec("u_min", self.u_min, nu, -np.inf)
        self.u_max = _vec("u_max", self.u_max, nu, np.inf)
        for lo, hi, what in ((self.x_min, self.x_max, "state"), (self.u_min, self.u_max, "control")):
            bad = np.nonzero(lo > hi)[0]
            if bad.size:
                raise ValueError(f"infeasible {what} bounds: lower > upper at index {bad.tolist()}")
        out = np.nonzero((x0 < self.x_min) | (x0 > self.x_max))[0]
        if out.size:
            names = [self.state_names[i] if self.state_names else str(i) for i in out]
            raise ValueError(
                f"infeasible problem: x0 violates the state bounds at {names} "
                f"(x0={x0[out].tolist()}, bounds [{self.x_min[out].tolist()}, {self.x_max[out].tolist()}])"
            )
        if self.cost is None and self.stage_cost is None and self.stage_residual is None:
            raise ValueError(
                "give a stage cost: cost=QuadraticCost(...), stage_cost=callable or stage_residual=callable"
            )
        if self.cost is not None and (self.cost.nx != nx or self.cost.nu != nu):
            raise ValueError(f"cost weights are for nx={self.cost.nx}, nu={self.cost.nu}; the ode has {nx}, {nu}")
        for name in ("path_constraints", "terminal_constraints", "terminal_equality", "stage_cost",
                     "stage_residual"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be a callable on CasADi symbols, got {type(fn).__name__}")
        if self.path_at_terminal and self.path_constraints is None:
            raise ValueError("path_at_terminal=True needs path_constraints")
        if self.terminal_cost == "stage" and self.cost is None:
            raise ValueError('terminal_cost="stage" needs a QuadraticCost; pass terminal_cost explicitly')
        if self.reference is not None:
            if not callable(self.reference):
                raise ValueError(f"reference must be a callable t -> r, got {type(self.reference).__name__}")
            if self.cost is None:
                raise ValueError("a time-varying reference needs cost=QuadraticCost(...): it moves that cost's x_ref")
            self.references(0.0)  # a bad shape or value is reported now, not in the first solve

    # ---------------------------------------------------------------- references
    def references(self, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The references at the nodes' times ``t0 + k dt``: states ``(N + 1, nx)``, controls ``(N, nu)``
        (the cost's fixed ``x_ref`` / ``u_ref`` without a ``reference``)."""
        nx, nu, N = self.nx, self.nu, self.N
        if self.reference is None:
            return np.tile(self.cost.x_ref, (N + 1, 1)), np.tile(self.cost.u_ref, (N, 1))
        xr, ur = reference_values(self.reference, float(t0) + self.dt * np.arange(N + 1), nx, nu, self.cost.u_ref)
        return xr, ur[:N]

    def stage_function(self) -> Callable[[np.ndarray, np.ndarray, float], float]:
        """A numeric stage cost ``(x, u, t) -> L(x, u)``, with the reference at time ``t`` when the
        problem has one (for environments and plain Python loops; built once per problem)."""
        fn = self.__dict__.get("_stage_fn")
        if fn is None:
            xs, us = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
            if self.reference is None:
                f = ca.Function("stage", [xs, us], [self.stage(xs, us)])

                def fn(x, u, t=0.0):
                    return float(f(x, u))
            else:
                xr, ur = ca.SX.sym("xr", self.nx), ca.SX.sym("ur", self.nu)
                f = ca.Function("stage", [xs, us, xr, ur], [self.stage_tracking(xs, us, xr, ur)])

                def fn(x, u, t=0.0):
                    xr, ur = reference_values(self.reference, t, self.nx, self.nu, self.cost.u_ref)
                    return float(f(x, u, xr[0], ur[0]))

            self.__dict__["_stage_fn"] = fn
        return fn

    def stage_tracking(self, x, u, xr, ur):
        """The ``QuadraticCost`` stage term with the references ``xr``, ``ur`` as arguments."""
        dx, du = x - xr, u - ur
        return ca.mtimes([dx.T, ca.DM(self.cost.W), dx]) + ca.mtimes([du.T, ca.DM(self.cost.V), du])

    # ---------------------------------------------------------------- sizes
    @property
    def nx(self) -> int:
        return self.ode.size1_in(0)

    @property
    def nu(self) -> int:
        return self.ode.size1_in(1)

    @property
    def np(self) -> int:
        return self.ode.size1_in(2)

    @property
    def N(self) -> int:
        return int(round(self.horizon / self.dt))

    # ---------------------------------------------------------------- helpers
    @classmethod
    def from_system(cls, system, horizon: float, dt: float, x0, **kwargs) -> OCP:
        """An OCP on a :class:`ocrl.models.System` (its ode, bounds, names and nominal parameters)."""
        kwargs.setdefault("p", system.p0)
        for name in ("x_min", "x_max", "u_min", "u_max"):
            kwargs.setdefault(name, getattr(system, name))
        kwargs.setdefault("state_names", system.state_names)
        kwargs.setdefault("control_names", system.control_names)
        kwargs.setdefault("residual", system.acceleration_residual())
        return cls(ode=system.ode, horizon=horizon, dt=dt, x0=x0, **kwargs)

    def replace(self, **changes) -> OCP:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def stage(self, x, u):
        """Stage cost ``L(x, u)`` on symbols."""
        if self.cost is not None:
            return self.cost(x, u)
        if self.stage_cost is not None:
            return self.stage_cost(x, u)
        r = self.stage_residual(x, u)
        return ca.dot(r, r)

    def terminal(self, x):
        """Terminal cost ``V_f(x)`` on symbols (0 if none)."""
        if self.terminal_cost is None:
            return 0
        if self.terminal_cost == "stage":
            return self.dt * self.cost(x, ca.DM(self.cost.u_ref))
        return self.terminal_cost(x)
