"""``System``: a robot model as data plus its symbolic (CasADi) and numeric (Pinocchio) dynamics."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np
import pinocchio as pin

from ocrl.models.plant import PlantOptions
from ocrl.models.rbd import SymbolicRigidBody

__all__ = ["System", "Actuation", "rk4_steps", "chain_substeps"]

#: ``actuation(q, v, u, p, cat) -> tau``: generalized forces of the actuators and of the
#: modelled (parametric) friction. Written with plain arithmetic so the same code serves
#: CasADi symbols and NumPy arrays; ``cat(list) -> vector`` stacks the entries.
Actuation = Callable[..., object]


def _inertia_from_matrix(I6: np.ndarray, what: str) -> pin.Inertia:
    """The ``pinocchio.Inertia`` of a 6x6 spatial inertia (mass, centre of mass, rotational part)."""
    m = float(I6[0, 0])
    if not m > 0:
        raise ValueError(f"{what}: the mass must stay positive, got {m}")
    mC = I6[3:, :3]
    c = np.array([mC[2, 1], mC[0, 2], mC[1, 0]]) / m
    C = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
    return pin.Inertia(m, c, I6[3:, 3:] + m * C @ C)


def _ca_cat(items):
    return ca.vertcat(*items)


def rk4_steps(ode, x, u, p, h: float, steps: int):
    """``steps`` classical Runge-Kutta steps of length ``h`` of ``ode(x, u, p)`` (control held).

    Works on CasADi symbols (``ode`` a ``casadi.Function``) and on NumPy arrays (any callable).
    """
    for _ in range(steps):
        k1 = ode(x, u, p)
        k2 = ode(x + h / 2 * k1, u, p)
        k3 = ode(x + h / 2 * k2, u, p)
        k4 = ode(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def held_acceleration(r, dt: float):
    """``[dt^2 / 2 r; dt r]``: a constant acceleration ``r`` integrated exactly over ``dt`` (what
    a learned residual adds to a discrete map, :meth:`System.with_residual`)."""
    return ca.vertcat(dt * dt / 2 * r, dt * r)


def chain_substeps(step: ca.Function, substeps: int, name: str) -> ca.Function:
    """One sample's map and sensitivities from ``substeps`` calls of one substep's.

    ``step(x, *args) -> (x1, dx1/dx, dx1/dq)`` (an SX function of one RK4 substep, ``q`` any
    inputs held over the sample) becomes ``name(x, *args) -> (x_N, A, B)`` in MX with
    ``A = A_s ... A_1`` and ``B = A_s (... B_1) + B_s``: the generated code holds the substep
    once, not ``substeps`` unrolled copies (for a 6-DoF arm megabytes of C fewer).
    """
    ins = [ca.MX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
    xk, A, B = step(*ins)
    for _ in range(int(substeps) - 1):
        xk, Aj, Bj = step(xk, *ins[1:])
        A, B = ca.mtimes(Aj, A), ca.mtimes(Aj, B) + Bj
    return ca.Function(name, ins, [xk, A, B])


def _c_name(name: str) -> str:
    """``name`` as a C identifier."""
    out = "".join(c if c.isalnum() else "_" for c in name)
    return out if out and not out[0].isdigit() else f"s_{out}"


def _check_vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and n == 1:
        arr = arr.reshape(1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


@dataclass(eq=False)
class System:
    """A controlled mechanical system ``x = [q, v]``.

    Attributes
    ----------
    name : str
        Registry name (see :func:`ocrl.models.get_system`).
    pin_model : pinocchio.Model
        The nominal rigid-body model.
    actuation : Actuation
        Generalized forces from controls and the parametric friction model.
    state_names, control_names, param_names : tuple of str
        Names of the entries of ``x``, ``u`` and ``p``.
    p0 : numpy.ndarray
        Nominal parameter vector.
    u_min, u_max : numpy.ndarray
        Control bounds.
    x_min, x_max : numpy.ndarray
        State bounds of the task (``+-inf`` where unconstrained).
    params : object
        The physical parameter dataclass the system was built from.
    substep : float
        Largest RK4 step used by :meth:`simulate` when the plant does not say otherwise.
    extras : dict
        System-specific symbolic functions (e.g. Leo's root height), built lazily by the model module.
    inertia_terms : tuple of (int, int, float, numpy.ndarray)
        Inertias that depend on parameters, ``(k, body, ref, U)``: body ``body`` (a joint index
        of :attr:`pin_model`) has the spatial inertia ``inertias[body] + (p[k] - ref) * U``
        (``U`` 6x6, Pinocchio's ordering), symbolically in :attr:`ode` and numerically in
        :meth:`simulate` (e.g. a payload or a link mass; see :func:`ocrl.models.from_urdf`).
    p_min, p_max : numpy.ndarray
        Declared physical bounds of the parameters (default ``-inf`` / ``+inf``: none), e.g. a
        friction or a damping ``>= 0``. They are a property of the model, not of a task: the
        estimators (:mod:`ocrl.estimation`) keep their estimates inside them. Validated: shape
        ``(np,)``, no NaN, ``p_min <= p0 <= p_max``. :meth:`simulate` does not enforce them.
    """

    name: str
    pin_model: pin.Model
    actuation: Actuation
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    param_names: tuple[str, ...]
    p0: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    params: object = None
    substep: float = 0.005
    extras: dict = field(default_factory=dict)
    inertia_terms: tuple = ()
    p_min: np.ndarray | None = None
    p_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.p0 = np.asarray(self.p0, dtype=float).reshape(-1)
        self.p_min, self.p_max = self._check_param_bounds(self.p_min, self.p_max)
        for attr, n in (("u_min", self.nu), ("u_max", self.nu), ("x_min", self.nx), ("x_max", self.nx)):
            setattr(self, attr, np.asarray(getattr(self, attr), dtype=float).reshape(n))
        if len(self.state_names) != self.nx:
            raise ValueError(f"{self.name}: {len(self.state_names)} state names for nx={self.nx}")
        if len(self.param_names) != self.p0.size:
            raise ValueError(f"{self.name}: {len(self.param_names)} parameter names for p0 of size {self.p0.size}")
        self._data = self.pin_model.createData()
        self._plant_models: dict = {}
        for k, body, _ref, U in self.inertia_terms:
            if not 0 <= int(k) < self.np or not 1 <= int(body) < self.pin_model.njoints or np.shape(U) != (6, 6):
                raise ValueError(f"{self.name}: inertia term (k={k}, body={body}) needs a parameter index, "
                                 "a body (joint index >= 1) and a 6x6 spatial inertia")

    def _check_param_bounds(self, p_min, p_max) -> tuple[np.ndarray, np.ndarray]:
        n = self.p0.size
        out = []
        for name, value, fill in (("p_min", p_min, -np.inf), ("p_max", p_max, np.inf)):
            arr = np.full(n, fill) if value is None else np.asarray(value, dtype=float).reshape(-1)
            if arr.shape != (n,) or np.any(np.isnan(arr)):
                raise ValueError(f"{self.name}: {name} must have {n} entries (one per parameter "
                                 f"{list(self.param_names)}) without NaN, got {value!r}")
            out.append(arr)
        lo, hi = out
        bad = [k for k in range(n) if not lo[k] <= self.p0[k] <= hi[k]]
        if bad:
            raise ValueError(f"{self.name}: parameter(s) {[self.param_names[k] for k in bad]} have p0 "
                             f"{self.p0[bad].tolist()} outside their bounds p_min {lo[bad].tolist()}, "
                             f"p_max {hi[bad].tolist()}")
        return lo, hi

    def param_bounds(self, names=None) -> dict[str, tuple[float, float]]:
        """The declared bounds ``name -> (p_min, p_max)`` of the parameters ``names`` (default: all).

        Raises
        ------
        ValueError
            For a name that is not one of :attr:`param_names`.
        """
        names = self.param_names if names is None else tuple(names)
        unknown = [n for n in names if n not in self.param_names]
        if unknown:
            raise ValueError(f"{self.name} has no parameter(s) {unknown}; its parameters are {list(self.param_names)}")
        idx = [self.param_names.index(n) for n in names]
        return {n: (float(self.p_min[i]), float(self.p_max[i])) for n, i in zip(names, idx, strict=True)}

    # ------------------------------------------------------------------ sizes
    @property
    def nq(self) -> int:
        return self.pin_model.nq

    @property
    def nv(self) -> int:
        return self.pin_model.nv

    @property
    def nx(self) -> int:
        return self.nq + self.nv

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @property
    def np(self) -> int:
        return int(self.p0.size)

    @property
    def joint_names(self) -> list[str]:
        return list(self.pin_model.names)[1:]

    # ------------------------------------------------------------------ symbolic side
    @cached_property
    def rbd(self) -> SymbolicRigidBody:
        """The CasADi twin of :attr:`pin_model`."""
        return SymbolicRigidBody(self.pin_model)

    @cached_property
    def symbols(self) -> tuple[ca.SX, ca.SX, ca.SX]:
        """The ``SX`` symbols ``(x, u, p)`` that :attr:`ode` is built on."""
        return ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("p", self.np)

    @cached_property
    def ode(self) -> ca.Function:
        """``casadi.Function`` ``ode(x, u, p) -> xdot`` of the nominal model (built once)."""
        x, u, p = self.symbols
        q, v = x[: self.nq], x[self.nq :]
        tau = self.actuation(q, v, u, p, _ca_cat)
        rbd = self.rbd
        if self.inertia_terms:
            extra: dict = {}
            for k, body, ref, U in self.inertia_terms:
                extra[int(body)] = extra.get(int(body), 0) + (p[int(k)] - float(ref)) * ca.DM(np.asarray(U, float))
            rbd = rbd.with_inertia(extra)
        a = rbd.aba(q, v, tau)
        return ca.Function("ode", [x, u, p], [ca.vertcat(v, a)], ["x", "u", "p"], ["xdot"])

    def ode_jit(self, compiler: str = "shell") -> ca.Function:
        """The :attr:`ode` compiled to C with CasADi's JIT (needs a C compiler on the PATH)."""
        key = ("jit", compiler)
        if key not in self.extras:
            x, u, p = self.symbols
            opts = {"jit": True, "compiler": compiler, "jit_options": {"flags": ["-O2"], "verbose": False}}
            self.extras[key] = ca.Function("ode_jit", [x, u, p], [self.ode(x, u, p)], ["x", "u", "p"], ["xdot"], opts)
        return self.extras[key]

    def rk4(self, dt: float, substeps: int = 1) -> ca.Function:
        """Discrete dynamics ``F(x, u, p) -> x_next``: ``substeps`` RK4 steps of ``ode`` (cached)."""
        if dt <= 0 or substeps < 1:
            raise ValueError(f"need dt > 0 and substeps >= 1, got dt={dt}, substeps={substeps}")
        key = ("rk4", float(dt), int(substeps))  # built once per step (a Function is immutable)
        if key not in self.extras:
            x, u, p = self.symbols
            xk = rk4_steps(self.ode, x, u, p, dt / substeps, substeps)
            self.extras[key] = ca.Function("F", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])
        return self.extras[key]

    def acceleration_residual(self) -> ca.Function | None:
        """The learned residual's accelerations ``(x, u, p) -> r`` (``None``: no residual; see
        :meth:`with_residual`)."""
        return None

    def discrete_residual(self, dt: float) -> ca.Function | None:
        """What a learned residual adds to the discrete map over ``dt`` (``None``: no residual;
        see :meth:`with_residual`)."""
        return None

    def with_residual(self, residual, inputs=None) -> System:
        """This System with a learned residual ``residual`` added to its accelerations.

        Parameters
        ----------
        residual : ocrl.models.MLPResidual
            ``nv`` outputs; its inputs are ``[x, u][inputs]``.
        inputs : sequence of str or int, optional
            Names (of :attr:`state_names` and :attr:`control_names`) or indices into ``[x, u]``
            of the residual's inputs (default: all of them).

        Returns
        -------
        ocrl.models.ResidualSystem
            Its parameters are ``[p, theta]``: ``theta`` (the residual's weights, ``theta[k]``)
            after this System's, unbounded; ``p0`` holds the residual's current weights. The
            residual is an acceleration held over each sampling interval and added to the
            discrete map (:meth:`discrete_residual`), not a term of :attr:`ode`.
        """
        from ocrl.models.residual_system import with_residual

        return with_residual(self, residual, inputs)

    def frame_position(self, frame: str) -> ca.Function:
        """``casadi.Function`` ``q -> p`` (3,) of a Pinocchio frame's origin in the world (cached)."""
        if not self.pin_model.existFrame(frame):
            names = [f.name for f in self.pin_model.frames]
            raise ValueError(f"{self.name}: unknown frame {frame!r}; frames are {names}")
        key = ("frame", frame)
        if key not in self.extras:
            q = ca.SX.sym("q", self.nq)
            self.extras[key] = ca.Function(f"pos_{frame}", [q], [self.rbd.frame_position(q, frame)], ["q"], ["p"])
        return self.extras[key]

    @cached_property
    def center_of_mass(self) -> ca.Function:
        """``casadi.Function`` ``q -> com`` (3,) in the world frame."""
        q = ca.SX.sym("q", self.nq)
        return ca.Function("com", [q], [self.rbd.center_of_mass(q)], ["q"], ["com"])

    # ------------------------------------------------------------------ numeric plant
    def check_state(self, x) -> np.ndarray:
        """Validate a state vector (shape and finiteness)."""
        return _check_vector(f"{self.name} state x", x, self.nx)

    def check_control(self, u) -> np.ndarray:
        """Validate a control vector (shape and finiteness)."""
        return _check_vector(f"{self.name} control u", u, self.nu)

    def check_params(self, p) -> np.ndarray:
        """Validate a parameter vector; ``None`` gives :attr:`p0`."""
        if p is None:
            return self.p0
        return _check_vector(f"{self.name} parameters p {self.param_names}", p, self.np)

    def _plant_model(self, options: PlantOptions, p=None) -> tuple[pin.Model, pin.Data]:
        """The plant's Pinocchio model: the nominal one with ``options.added_mass`` and, where
        inertias depend on parameters (:attr:`inertia_terms`), those of ``p`` (cached per value)."""
        terms = self.inertia_terms
        if not options.added_mass and not terms:
            return self.pin_model, self._data
        pvals = tuple(float(p[int(t[0])]) for t in terms) if terms and p is not None else ()
        key = (options.added_mass, pvals)
        if key not in self._plant_models:
            if len(self._plant_models) > 256:  # a sweep over many values: keep the cache bounded
                self._plant_models.clear()
            model = self.pin_model.copy()
            for (_k, body, ref, U), value in zip(terms, pvals, strict=False):
                I6 = model.inertias[int(body)].matrix() + (value - float(ref)) * np.asarray(U, float)
                model.inertias[int(body)] = _inertia_from_matrix(I6, f"{self.name}: body {body} at p = {value}")
            for item in options.added_mass:
                name, dm = item[0], float(item[1])
                if not model.existJointName(name):
                    raise ValueError(f"added_mass: unknown body/joint {name!r}; joints are {self.joint_names}")
                jid = model.getJointId(name)
                inertia = model.inertias[jid]
                pos = np.asarray(item[2], float) if len(item) > 2 else np.array(inertia.lever)
                model.inertias[jid] = inertia + pin.Inertia(dm, pos, np.zeros((3, 3)))
            self._plant_models[key] = (model, model.createData())
        return self._plant_models[key]

    def _plant_force(self, options: PlantOptions) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
        """The structural joint torques ``tau(q, v)`` of ``options`` (None when there are none).

        The per-joint coefficient vectors are built once here, not in every right-hand-side call.
        """
        names = self.joint_names
        visc = options.joint_vector(options.viscous, names, "viscous") if options.viscous else None
        coul = options.joint_vector(options.coulomb, names, "coulomb") if options.coulomb else None
        springs = []
        for name, k, q0 in options.spring:
            if name not in names:
                raise ValueError(f"spring: unknown joint {name!r}; joints are {names}")
            springs.append((names.index(name), float(k), float(q0)))
        if visc is not None and not np.any(visc):
            visc = None
        if coul is not None and not np.any(coul):
            coul = None
        if visc is None and coul is None and not springs:
            return None
        k_c = options.coulomb_k

        def force(q, v):
            tau = np.zeros(len(v))
            if visc is not None:
                tau -= visc * v
            if coul is not None:
                tau -= coul * np.tanh(k_c * v)
            for i, k, q0 in springs:
                tau[i] -= k * (q[i] - q0)
            return tau

        return force

    def plant_rhs(
        self, options: PlantOptions | None = None
    ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        """Numeric right-hand side ``f(x, u, p)`` of the plant, on ``pinocchio.aba``."""
        options = options or PlantOptions()
        key = ("rhs", options)
        cached = self.extras.get(key)
        if cached is not None:
            return cached
        nominal = self._plant_model(options)
        nq = self.nq
        act = self.actuation
        force = self._plant_force(options)
        parametric = bool(self.inertia_terms)

        def rhs(x, u, p):
            q, v = x[:nq], x[nq:]
            if parametric:
                model, data = self._plant_model(options, p)
            else:
                model, data = nominal
            tau = np.asarray(act(q, v, u, p, np.array), dtype=float).reshape(-1)
            if force is not None:
                tau = tau + force(q, v)
            return np.concatenate([v, pin.aba(model, data, q, v, tau)])

        self.extras[key] = rhs
        return rhs

    def simulate(
        self,
        x,
        u,
        dt: float,
        p=None,
        options: PlantOptions | None = None,
        u_prev=None,
    ) -> np.ndarray:
        """Advance the plant by ``dt`` seconds under the zero-order-hold control ``u``.

        Parameters
        ----------
        x : array_like, shape (nx,)
            Current state ``[q, v]``.
        u : array_like, shape (nu,)
            Control held over the step (clipped by nobody: bounds are the controller's job).
        dt : float
            Step length in seconds.
        p : array_like, shape (np,), optional
            Plant parameters (true values); defaults to :attr:`p0`.
        options : PlantOptions, optional
            Structural differences of the plant (friction, masses, springs, delay, integrator).
        u_prev : array_like, shape (nu,), optional
            Control of the previous step, needed when ``options.delay > 0``.

        Returns
        -------
        numpy.ndarray, shape (nx,)
            The state after ``dt``.
        """
        x = self.check_state(x)
        u = self.check_control(u)
        p = self.check_params(p)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        options = options or PlantOptions()
        rhs = self.plant_rhs(options)
        segments = [(dt, u)]
        if options.delay > 0:
            if u_prev is None:
                raise ValueError("options.delay > 0 needs u_prev, the control applied in the previous step")
            u_prev = self.check_control(u_prev)
            d = min(options.delay, dt)
            segments = [(d, u_prev), (dt - d, u)] if dt > d else [(dt, u_prev)]
        for h_total, uk in segments:
            x = self._integrate(rhs, x, uk, p, h_total, options)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"{self.name}: plant state became non-finite: {x}")
        return x

    def plant_step(
        self, dt: float, options: PlantOptions | None = None
    ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        """A fast ``step(x, u, p) -> x_next`` equal to ``simulate(x, u, dt, p, options)``, for
        loops that call the plant many times (an RL environment steps it 10^5 times).

        When the plant has no structural difference from the model (``options`` nominal but
        for the RK4 ``substeps``), the plant *is* the model: the step is :meth:`rk4` of
        :attr:`ode` (Pinocchio's ABA in CasADi, the same algorithm as :meth:`simulate`'s
        numeric one), compiled to C and cached (:mod:`ocrl.models.codegen`) and called through CasADi's
        buffer interface, without :meth:`simulate`'s Python RK4 loop. Otherwise (friction, springs, masses, delay, other
        integrators, no C compiler) it calls :meth:`simulate`; a delayed plant (which needs the
        previous control) is refused with ``ValueError``. Inputs are not checked: the
        caller passes arrays of the right sizes. A non-finite result raises
        ``FloatingPointError`` as :meth:`simulate` does.
        """
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        options = options or PlantOptions()
        if options.delay > 0:
            raise ValueError("plant_step: a delayed plant needs the previous control; call simulate(..., u_prev=)")
        nominal = replace(options, substeps=None) == PlantOptions()
        from ocrl.models.codegen import codegen_enabled, compile_functions

        if not nominal or not codegen_enabled("auto"):
            return lambda x, u, p: self.simulate(x, u, dt, p=p, options=options)
        n = options.substeps or max(1, int(np.ceil(dt / self.substep - 1e-9)))
        key = ("plant_step", float(dt), n)
        step = self.extras.get(key)
        if step is None:
            x, u, p = self.symbols
            tag = _c_name(self.name)
            # one RK4 substep in SX, chained in MX: the C code holds the substep once, whatever n
            sub = ca.Function(f"{tag}_rk4_substep", [x, u, p], [rk4_steps(self.ode, x, u, p, dt / n, 1)])
            xm, um, pm = (ca.MX.sym(k, v.sparsity()) for k, v in zip("xup", (x, u, p), strict=True))
            xk = xm
            for _ in range(n):
                xk = sub(xk, um, pm)
            step = compile_functions([ca.Function(f"{tag}_plant_step", [xm, um, pm], [xk])], "plant_step")[0]
            self.extras[key] = step
        name = self.name
        # CasADi's buffer interface: the compiled code reads and writes these arrays in place
        # (~10 us a call; a Python call of the Function converts to DM and back, ~20x that)
        buf, evaluate = step.buffer()
        xa, ua, pa, out = np.zeros(self.nx), np.zeros(self.nu), np.zeros(self.np), np.zeros(self.nx)
        for i, a in enumerate((xa, ua, pa)):
            buf.set_arg(i, memoryview(a))
        buf.set_res(0, memoryview(out))

        def fast(x, u, p, _keep=(buf, step)):  # the buffer must outlive every call
            xa[:], ua[:], pa[:] = x, u, p
            evaluate()
            if not np.all(np.isfinite(out)):
                raise FloatingPointError(f"{name}: plant state became non-finite: {out}")
            return out.copy()

        return fast

    def _implicit_friction_steps(self, x, u, p, T: float, options: PlantOptions) -> np.ndarray:
        """Semi-implicit Euler steps with the Coulomb friction linearly implicit.

        Per step ``h``: ``(M + h D) dv = h (tau - nle(q, v) - c tanh(k v))``, ``D = diag(c k
        sech^2(k v))`` (the friction's slope, up to 400 N m s/rad), ``v' = v + dv``,
        ``q' = q + h v'``. The other forces (actuators, viscous friction, springs) are explicit.
        """
        key = ("implicit-friction", options)
        parts = self.extras.get(key)
        if parts is None:
            model, data = self._plant_model(options)
            no_coulomb = replace(options, coulomb=0.0)
            c = options.joint_vector(options.coulomb, self.joint_names, "coulomb") if options.coulomb else None
            parts = (model, data, self._plant_force(no_coulomb), c, float(options.coulomb_k))
            self.extras[key] = parts
        model, data, force, c, k = parts
        if self.inertia_terms:
            model, data = self._plant_model(options, p)
        n = options.substeps or max(1, int(np.ceil(T / self.substep - 1e-9)))
        h = T / n
        nq = self.nq
        q, v = np.array(x[:nq], float), np.array(x[nq:], float)
        act = self.actuation
        for _ in range(n):
            tau = np.asarray(act(q, v, u, p, np.array), dtype=float).reshape(-1)
            if force is not None:
                tau = tau + force(q, v)
            M = pin.crba(model, data, q)
            M = np.triu(M) + np.triu(M, 1).T
            rhs = tau - pin.nonLinearEffects(model, data, q, v)
            if c is not None:
                t = np.tanh(k * v)
                rhs = rhs - c * t
                M = M + np.diag(h * c * k * (1.0 - t * t))
            v = v + np.linalg.solve(M, h * rhs)
            q = q + h * v
        return np.concatenate([q, v])

    def _integrate(self, rhs, x, u, p, T: float, options: PlantOptions) -> np.ndarray:
        if T <= 0:
            return x
        if options.method == "implicit-friction":
            return self._implicit_friction_steps(x, u, p, T, options)
        if options.method == "rk4":
            n = options.substeps or max(1, int(np.ceil(T / self.substep - 1e-9)))
            return rk4_steps(rhs, x, u, p, T / n, n)
        from scipy.integrate import solve_ivp

        sol = solve_ivp(
            lambda t, y: rhs(y, u, p), (0.0, T), x, method=options.method, rtol=options.rtol, atol=options.atol
        )
        if not sol.success:
            raise RuntimeError(f"{self.name}: plant integration failed: {sol.message}")
        return sol.y[:, -1]

    # ------------------------------------------------------------------ helpers
    def energy(self, x) -> float:
        """Total mechanical energy (kinetic + potential) of the nominal model at ``x``."""
        x = self.check_state(x)
        q, v = x[: self.nq], x[self.nq :]
        return float(
            pin.computeKineticEnergy(self.pin_model, self._data, q, v)
            + pin.computePotentialEnergy(self.pin_model, self._data, q)
        )

    def __repr__(self) -> str:
        params = dict(zip(self.param_names, self.p0.tolist(), strict=True))
        # the declared bounds only (a parameter without any is left out)
        bounds = {n: b for n, b in self.param_bounds().items() if np.isfinite(b).any()}
        return (
            f"System({self.name!r}, nx={self.nx}, nu={self.nu}, states={list(self.state_names)}, "
            f"controls={list(self.control_names)}, params={params}, param_bounds={bounds})"
        )
