"""A System whose dynamics include a learned residual (:meth:`ocrl.models.System.with_residual`).

The residual :class:`~ocrl.models.residual.MLPResidual` ``r(z; theta)``, ``z = [x_k, u_k][inputs]``,
is an acceleration held over each sampling interval ``h`` (evaluated once, at its start), added
to the nominal discrete map::

    x_{k+1} = F_nominal(x_k, u_k, p) + [h^2 / 2 r; h r]

(a constant acceleration integrated exactly over ``h``). It is evaluated once per interval, not
in every Runge-Kutta stage: an MLP costs thousands of operations, the nominal model of a small
robot hundreds, and inside the ode it would be evaluated ``4 * substeps`` times per interval
with its derivatives. ``python -m ocrl.benchmarks.perf_residual --in-ode`` measures both on the
cart-pendulum swing-up RTI (60 intervals of 5 substeps, 2x64 tanh; record in
``benchmarks/records/perf_residual/``): once per interval, batched in the compiled kernel, 1.4x
the nominal preparation's CPU time; inside the ode 119x, and minutes to compile. Its weights ``theta`` are the
parameters after the nominal ones; OCPs built with :meth:`ocrl.ocp.OCP.from_system` carry
:meth:`System.discrete_residual`, and the transcription (IPOPT, SQP), the real-time iteration
(its compiled kernel included) and the MHE and Kalman filters add it to their interval maps.
The compiled RTI kernel evaluates it for all intervals at once in C (batched dense products;
the function :meth:`acceleration_residual` carries the network's structure for it), which keeps
the kernel's build at the nominal problem's seconds. A retrained residual is a new parameter
value (``set_parameters``), not a new build.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

import casadi as ca
import numpy as np

from ocrl.models.plant import PlantOptions
from ocrl.models.residual import MLPResidual, attach_spec
from ocrl.models.system import System, held_acceleration

__all__ = ["ResidualSystem", "with_residual", "residual_targets"]


@dataclass(eq=False)
class ResidualSystem(System):
    """A :class:`System` with a learned residual; build it with :meth:`System.with_residual`.

    Attributes
    ----------
    nominal : System
        The model without the residual.
    residual : MLPResidual
        The residual's structure; its weights at construction are the tail of :attr:`p0`.
    residual_inputs : tuple of int
        Indices into ``[x, u]`` of the residual's inputs.
    """

    nominal: System | None = None
    residual: MLPResidual | None = None
    residual_inputs: tuple = ()

    @property
    def n_nominal(self) -> int:
        """Number of nominal parameters (``theta`` starts after them)."""
        return self.nominal.np

    @property
    def residual_slice(self) -> slice:
        """Where ``theta`` sits in the parameter vector."""
        return slice(self.n_nominal, self.np)

    def parameters(self, theta=None, p=None) -> np.ndarray:
        """The full parameter vector ``[p, theta]`` (defaults: the nominal ``p0``, the residual's
        current :attr:`MLPResidual.theta`)."""
        p = self.nominal.check_params(p)
        th = self.residual.theta if theta is None else self.residual.check_theta(theta)
        return np.concatenate([p, th])

    def nominal_parameters(self) -> np.ndarray:
        """``[p0_nominal, zero theta]``: this model with the residual switched off (exactly the nominal)."""
        return self.parameters(self.residual.zero_theta(), self.p0[: self.n_nominal])

    def residual_input(self, X, U) -> np.ndarray:
        """The residual's inputs ``[x, u][inputs]`` of states ``X`` (n, nx) and controls ``U`` (n, nu)."""
        X, U = np.atleast_2d(np.asarray(X, float)), np.atleast_2d(np.asarray(U, float))
        return np.hstack([X, U])[:, list(self.residual_inputs)]

    @cached_property
    def ode(self) -> ca.Function:
        """``ode(x, u, [p, theta]) -> xdot``: the nominal ode (the residual acts per interval, see
        :meth:`discrete_residual`)."""
        x, u, p = self.symbols
        return ca.Function("ode", [x, u, p], [self.nominal.ode(x, u, p[: self.n_nominal])], ["x", "u", "p"],
                           ["xdot"])

    def acceleration_residual(self) -> ca.Function:
        """``(x, u, [p, theta]) -> r``: the residual's accelerations (SX, cached). It carries the
        network's structure (:func:`ocrl.models.residual.mlp_spec`), with which the RTI kernel
        evaluates it for all intervals at once in compiled code instead of through CasADi."""
        key = ("acceleration_residual",)
        if key not in self.extras:
            x, u, p = self.symbols
            z = ca.vertcat(x, u)[list(self.residual_inputs)]
            r = self.residual.casadi(z, p[self.n_nominal :])
            fn = ca.Function("residual", [x, u, p], [r], ["x", "u", "p"], ["r"])
            self.extras[key] = attach_spec(fn, self.residual.spec(self.residual_inputs, self.n_nominal))
        return self.extras[key]

    def discrete_residual(self, dt: float) -> ca.Function:
        """``(x, u, [p, theta]) -> dx``: what the residual adds to the state over an interval
        ``dt``, ``[dt^2 / 2 r; dt r]``."""
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        x, u, p = self.symbols
        r = self.acceleration_residual()(x, u, p)
        return ca.Function("discrete_residual", [x, u, p], [held_acceleration(r, dt)], ["x", "u", "p"], ["dx"])

    def rk4(self, dt: float, substeps: int = 1) -> ca.Function:
        """The nominal model's RK4 map over ``dt`` plus :meth:`discrete_residual` (cached)."""
        key = ("rk4_residual", float(dt), int(substeps))
        if key not in self.extras:
            base = System.rk4(self, dt, substeps)
            x, u, p = self.symbols
            xn = base(x, u, p) + self.discrete_residual(dt)(x, u, p)
            self.extras[key] = ca.Function("F", [x, u, p], [xn], ["x", "u", "p"], ["x_next"])
        return self.extras[key]

    def simulate(self, x, u, dt: float, p=None, options: PlantOptions | None = None, u_prev=None) -> np.ndarray:
        """This model over ``dt``: the nominal plant (``options`` and all) plus the residual's
        ``[dt^2 / 2 r; dt r]``, ``r`` at ``(x, u)`` (NumPy)."""
        x, u, p = self.check_state(x), self.check_control(u), self.check_params(p)
        n0 = self.n_nominal
        xn = self.nominal.simulate(x, u, dt, p[:n0], options, u_prev)
        r = self.residual(np.concatenate([x, u])[list(self.residual_inputs)], p[n0:])
        xn[: self.nq] += dt * dt / 2 * r
        xn[self.nq :] += dt * r
        return xn

    def plant_step(self, dt: float, options: PlantOptions | None = None):
        """``step(x, u, p)``: :meth:`simulate` (no compiled fast path for a learned model)."""
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        return lambda x, u, p: self.simulate(x, u, dt, p=p, options=options)

    def __repr__(self) -> str:
        return (f"ResidualSystem({self.nominal.name!r} + {self.residual!r}, inputs="
                f"{[self._input_names[i] for i in self.residual_inputs]})")

    @property
    def _input_names(self) -> list[str]:
        return [*self.state_names, *self.control_names]


def with_residual(system: System, residual: MLPResidual, inputs=None, prefix: str = "theta") -> ResidualSystem:
    """``system`` with ``residual`` added to its accelerations (see :meth:`System.with_residual`)."""
    if isinstance(system, ResidualSystem):
        raise ValueError(f"{system.name} already has a residual; add one to its nominal System")
    if not isinstance(residual, MLPResidual):
        raise TypeError(f"residual must be an MLPResidual, got {type(residual).__name__}")
    names = [*system.state_names, *system.control_names]
    if inputs is None:
        idx = list(range(len(names)))
    else:
        idx = []
        for item in inputs:
            if isinstance(item, str):
                if item not in names:
                    raise ValueError(f"unknown residual input {item!r}; choose from {names}")
                idx.append(names.index(item))
            elif isinstance(item, (int, np.integer)) and 0 <= int(item) < len(names):
                idx.append(int(item))
            else:
                raise ValueError(f"residual input {item!r} is neither a name of {names} nor an index below "
                                 f"{len(names)}")
        if len(set(idx)) != len(idx) or not idx:
            raise ValueError(f"residual inputs must be distinct and not empty, got {list(inputs)}")
    if residual.n_in != len(idx):
        raise ValueError(f"the residual has {residual.n_in} inputs; {len(idx)} were selected "
                         f"({[names[i] for i in idx]})")
    if system.nq != system.nv:
        raise ValueError(f"{system.name}: a residual acceleration needs nq == nv (got nq={system.nq}, "
                         f"nv={system.nv}: a free-flyer or quaternion joint)")
    if residual.n_out != system.nv:
        raise ValueError(f"the residual must give {system.nv} accelerations (nv of {system.name}), "
                         f"it gives {residual.n_out}")
    base = {f.name: getattr(system, f.name) for f in fields(System)}
    n = residual.n_theta
    base.update(
        name=f"{system.name}_residual",
        param_names=(*system.param_names, *(f"{prefix}[{k}]" for k in range(n))),
        p0=np.concatenate([system.p0, residual.theta]),
        p_min=np.concatenate([system.p_min, np.full(n, -np.inf)]),
        p_max=np.concatenate([system.p_max, np.full(n, np.inf)]),
        extras={},
    )
    return ResidualSystem(**base, nominal=system, residual=residual, residual_inputs=tuple(idx))


def residual_targets(system: System, X, U, Xnext, dt: float, p=None, substeps: int = 1) -> np.ndarray:
    """Acceleration residuals of transitions ``(X, U) -> Xnext`` over ``dt`` against ``system``'s
    discrete map (``substeps`` RK4 steps of its ``ode`` with parameters ``p``, default ``p0``):
    ``(v_next - v_model) / dt``, the constant acceleration over ``dt`` that closes the velocity
    gap (what :meth:`ResidualSystem.discrete_residual` adds). Rows ``(n, nv)``."""
    X, U, Xn = (np.atleast_2d(np.asarray(a, float)) for a in (X, U, Xnext))
    if not (len(X) == len(U) == len(Xn)) or X.shape[1] != system.nx or Xn.shape[1] != system.nx \
            or U.shape[1] != system.nu:
        raise ValueError(f"transitions need X, Xnext (n, {system.nx}) and U (n, {system.nu}); "
                         f"got {X.shape}, {Xn.shape}, {U.shape}")
    p = system.check_params(p)
    F = system.rk4(dt, substeps).map(len(X))
    pred = np.asarray(F(X.T, U.T, np.repeat(p[:, None], len(X), axis=1))).T
    return (Xn[:, system.nq :] - pred[:, system.nq :]) / dt
