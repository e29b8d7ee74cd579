"""Leo walking on the boom (thesis Ch. 2, 5, 6): a planar floating-base biped with ground contact.

The boom makes Leo's motion planar: the floating base is the hip point's ``x`` (forward) and
``z`` (up) and the torso ``pitch`` (positive leaning forward), three 1-DoF joints
``base_x -> base_z -> base_pitch``. From the torso hang two legs ``hip -> knee -> ankle`` (left,
right) and the arm (``shoulder``). Each foot touches the ground at its heel and toe points
(:mod:`ocrl.models.contact`, compliant).

The bodies are those of the squatting Leo (:class:`ocrl.models.leo_squat.LeoSquatParams`, the same
parameter set and URDF conventions), with single (not doubled) legs: at zero joint angles the
two models have the same geometry, and the joint angles keep the squat's signs (ankle positive
tilts the shank forward, knee negative when bent, hip positive when the torso leans forward
relative to the thigh), so ``pitch = foot pitch + ankle + knee + hip``. The boom is lumped into
the torso as a virtual point mass at the hip (Table A.1's "torso + boom" row), like the squat.

Every joint is driven by one DC motor through its gearbox (App. A.1),
``tau = K (U - K phid) / R`` with ``K = K_tau K_G``, ``|U| <= 10.8 V``; the electrical power
``U I = U (U - K phid) / R`` gives the electrical work of the walking reward.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources

import casadi as ca
import numpy as np
import pinocchio as pin

from ocrl.models.contact import CompliantContact, contact_forces
from ocrl.models.leo_squat import LeoSquatParams
from ocrl.models.system import System
from ocrl.models.urdf_gen import urdf_joint, urdf_link

__all__ = [
    "LeoWalkParams",
    "LEO_WALK_JOINTS",
    "LEO_WALK_CONTACTS",
    "leo_walk_urdf",
    "build_leo_walk",
    "LeoWalkSimulator",
    "WALK_URDF_PATH",
]

WALK_URDF_PATH = resources.files("ocrl.models") / "urdf" / "leo_walk.urdf"

#: The actuated joints, in the order of the controls.
LEO_WALK_JOINTS = ("hip_left", "knee_left", "ankle_left", "hip_right", "knee_right", "ankle_right", "shoulder")
#: Contact points (frames), heel and toe of each foot.
LEO_WALK_CONTACTS = ("heel_left", "toe_left", "heel_right", "toe_right")
_BASE = ("base_x", "base_z", "base_pitch")


@dataclass(frozen=True)
class LeoWalkParams:
    """Parameters of the walking Leo.

    Attributes
    ----------
    body : LeoSquatParams
        Masses, inertias and geometry (shared with the squat model; its leg values are one leg's).
    u_max : float
        Voltage bound of every motor (V), 10.8 for walking (thesis App. A.1).
    motors : bool
        ``False`` removes the motors (no torque, no back-EMF): a passive mechanism, for tests.
    viscous : float
        Viscous joint friction ``b`` (N m s/rad), the model parameter ``p`` (Ch. 5/6 variants).
    torso_mass_scale : float
        Factor on the torso's mass and inertia (Ch. 5/6 perturbed variants, e.g. 1.6 or 0.4).
    q_min, q_max : tuple
        Joint ranges of the actuated joints (hip, knee, ankle per leg, shoulder); the thesis gives
        the squat's for the legs, the shoulder's are ours.
    locked : tuple of str
        Joints (of :data:`LEO_WALK_JOINTS`) made immovable by a rotor inertia of
        ``locked_inertia`` (Pinocchio's ``armature``): Ch. 6's *upper-body* model, whose knees and
        ankles are locked this way so that state and action spaces stay those of the whole body.
    locked_inertia : float
        Armature of the locked joints (kg m^2); 1e5 keeps a locked knee or ankle within 0.01 rad
        over a 20 s episode at full voltage (measured: 0.006 rad; 1e4: 0.06 rad).
    g : float
    """

    body: LeoSquatParams = field(default_factory=LeoSquatParams)
    u_max: float = 10.8
    motors: bool = True
    viscous: float = 0.0
    torso_mass_scale: float = 1.0
    q_min: tuple[float, ...] = (-0.61, -2.53, -1.57, -0.61, -2.53, -1.57, -np.pi)
    q_max: tuple[float, ...] = (2.53, -0.02, 1.45, 2.53, -0.02, 1.45, np.pi)
    locked: tuple[str, ...] = ()
    locked_inertia: float = 1e5
    g: float = 9.81

    def __post_init__(self) -> None:
        if not (np.isfinite(self.torso_mass_scale) and self.torso_mass_scale > 0):
            raise ValueError(f"torso_mass_scale must be > 0, got {self.torso_mass_scale!r}")
        if not (np.isfinite(self.viscous) and self.viscous >= 0):
            raise ValueError(f"viscous must be >= 0, got {self.viscous!r}")
        unknown = set(self.locked) - set(LEO_WALK_JOINTS)
        if unknown:
            raise ValueError(f"cannot lock unknown joints {sorted(unknown)}; the joints are {LEO_WALK_JOINTS}")
        if not (np.isfinite(self.locked_inertia) and self.locked_inertia > 0):
            raise ValueError(f"locked_inertia must be > 0, got {self.locked_inertia!r}")
        if len(self.q_min) != 7 or len(self.q_max) != 7:
            raise ValueError("q_min and q_max need 7 entries (hip, knee, ankle per leg, shoulder)")


def leo_walk_urdf(par: LeoWalkParams = LeoWalkParams()) -> str:
    """URDF text of the walking Leo (the shipped file uses the defaults)."""
    b = par.body
    lu, ll = b.upper_leg_length, b.lower_leg_length
    # Torso (+ boom) at the hip, exactly as the squat model's torso link.
    root = (-b.hip_from_root[0], -b.hip_from_root[1])
    tc = (root[0] + b.torso_com[0], root[1] + b.torso_com[1])
    mt, it = b.torso_mass * par.torso_mass_scale, b.torso_iyy * par.torso_mass_scale
    mb = b.boom_virtual_mass
    m_tb = mt + mb
    c_tb = (mt * tc[0] / m_tb, mt * tc[1] / m_tb)
    i_tb = it + mt * ((tc[0] - c_tb[0]) ** 2 + (tc[1] - c_tb[1]) ** 2) + mb * (c_tb[0] ** 2 + c_tb[1] ** 2)
    shoulder = (root[0] + b.shoulder_from_root[0], root[1] + b.shoulder_from_root[1])
    # The squat's leg frames sit at the lower joint; here each sits at its upper joint.
    thigh_com = (b.upper_leg_com[0], b.upper_leg_com[1] - lu / 2)  # w.r.t. the hip
    knee_to_ankle = (b.ankle_from_knee_x, -ll)
    shank_com = (b.lower_leg_com[0], b.lower_leg_com[1] - ll / 2)  # w.r.t. the knee
    inf = 1e7  # the floating base is unbounded (models.check samples such joints in +-pi)
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by models.leo_walk.leo_walk_urdf(); do not edit by hand. -->\n",
        '<robot name="leo_walk">\n',
        '  <link name="world"/>\n',
        '  <link name="base_x_link"/>\n',
        urdf_joint("base_x", "prismatic", "world", "base_x_link", (0.0, 0.0), limits=(-inf, inf), axis="1 0 0"),
        '  <link name="base_z_link"/>\n',
        urdf_joint("base_z", "prismatic", "base_x_link", "base_z_link", (0.0, 0.0), limits=(-inf, inf), axis="0 0 1"),
        urdf_link("torso", m_tb, c_tb, i_tb),
        urdf_joint("base_pitch", "revolute", "base_z_link", "torso", (0.0, 0.0), limits=(-inf, inf)),
        '  <link name="root"/>\n',
        urdf_joint("root_fixed", "fixed", "torso", "root", root),
    ]
    lim = {j: (par.q_min[i], par.q_max[i]) for i, j in enumerate(LEO_WALK_JOINTS)}
    for side in ("left", "right"):
        parts += [
            urdf_link(f"thigh_{side}", b.upper_leg_mass, thigh_com, b.upper_leg_iyy),
            # axis -y keeps the squat's signs for the inverted chain (torso -> thigh -> shank -> foot)
            urdf_joint(
                f"hip_{side}",
                "revolute",
                "torso",
                f"thigh_{side}",
                (0.0, 0.0),
                limits=lim[f"hip_{side}"],
                axis="0 -1 0",
            ),
            urdf_link(f"shank_{side}", b.lower_leg_mass, shank_com, b.lower_leg_iyy),
            urdf_joint(
                f"knee_{side}",
                "revolute",
                f"thigh_{side}",
                f"shank_{side}",
                (0.0, -lu),
                limits=lim[f"knee_{side}"],
                axis="0 -1 0",
            ),
            urdf_link(f"foot_{side}", b.foot_mass, b.foot_com, b.foot_iyy),
            urdf_joint(
                f"ankle_{side}",
                "revolute",
                f"shank_{side}",
                f"foot_{side}",
                knee_to_ankle,
                limits=lim[f"ankle_{side}"],
                axis="0 -1 0",
            ),
            f'  <link name="heel_{side}"/>\n',
            urdf_joint(f"heel_{side}_fixed", "fixed", f"foot_{side}", f"heel_{side}", b.heel),
            f'  <link name="toe_{side}"/>\n',
            urdf_joint(f"toe_{side}_fixed", "fixed", f"foot_{side}", f"toe_{side}", b.toe),
        ]
    parts += [
        urdf_link("arm", b.arm_mass, b.arm_com, b.arm_iyy),
        urdf_joint("shoulder", "revolute", "torso", "arm", shoulder, pitch=-b.arm_zero_angle, limits=lim["shoulder"]),
        "</robot>\n",
    ]
    return "".join(parts)


def build_leo_walk(**kwargs) -> System:
    """The walking Leo as a :class:`~ocrl.models.system.System` (free floating, motors, no contact).

    Keyword arguments override :class:`LeoWalkParams` (``body=LeoSquatParams(...)`` for the
    bodies). The contact forces are added by :class:`LeoWalkSimulator`.
    """
    par = LeoWalkParams(**kwargs)
    if replace(par, motors=True, viscous=0.0, u_max=10.8, g=9.81, locked=(), locked_inertia=1e5) == LeoWalkParams():
        model = pin.buildModelFromUrdf(str(WALK_URDF_PATH))
    else:
        model = pin.buildModelFromXML(leo_walk_urdf(par))
    model.name = "leo_walk"
    for name in par.locked:
        model.armature[model.joints[model.getJointId(name)].idx_v] = par.locked_inertia
    model.gravity = pin.Motion(np.array([0, 0, -par.g]), np.zeros(3))
    names = list(model.names)[1:]
    if tuple(names) != _BASE + LEO_WALK_JOINTS:
        raise RuntimeError(f"unexpected joint order {names}")  # pragma: no cover - URDF generator invariant
    b = par.body
    k = b.k_tau * b.k_gear
    gain = k / b.resistance if par.motors else 0.0
    back_emf = k * k / b.resistance if par.motors else 0.0
    nb = len(_BASE)

    def actuation(q, v, u, p, cat):
        tau = [0 * v[i] for i in range(nb)]
        tau += [gain * u[i] - back_emf * v[nb + i] - p[0] * v[nb + i] for i in range(len(LEO_WALK_JOINTS))]
        return cat(tau)

    nu = len(LEO_WALK_JOINTS)
    big = np.full(nb, np.inf)
    return System(
        name="leo_walk",
        pin_model=model,
        actuation=actuation,
        state_names=tuple(names) + tuple(f"{j}_d" for j in names),
        control_names=tuple(f"U_{j}" for j in LEO_WALK_JOINTS),
        param_names=("b",),
        p0=np.array([par.viscous]),
        p_min=np.array([0.0]),  # a viscous friction: b >= 0
        u_min=-par.u_max * np.ones(nu),
        u_max=par.u_max * np.ones(nu),
        x_min=np.concatenate([-big, par.q_min, -np.inf * np.ones(nb + nu)]),
        x_max=np.concatenate([big, par.q_max, np.inf * np.ones(nb + nu)]),
        params=par,
        substep=0.0005,
    )


class LeoWalkSimulator:
    """Fixed-step simulation of the walking Leo with compliant ground contact, compiled to C.

    One call of :meth:`step` advances one control period ``dt`` with the voltages held: ``n``
    classical RK4 substeps of the contact dynamics, run inside one compiled CasADi function
    (``mapaccum``), which also integrates each motor's electrical work ``int U I dt`` and its
    mean torque over the period (for the reward and the gearbox-damage monitors).

    Parameters
    ----------
    params : LeoWalkParams
    contact : CompliantContact, None or "default"
        The ground contact (``"default"``: ``CompliantContact()``); ``None``: no ground (free
        flight, for tests).
    dt : float
        Control period (s); the thesis's walking learner uses 0.03.
    substep : float
        Largest integration step (s). The default resolves the contact's normal frequency
        ``sqrt(k / m)`` and the regularised friction (measured: the walking study's README).
    codegen : bool or "auto"
        Compile the step function to C (cached, :mod:`ocrl.models.codegen`); else CasADi's VM.
    """

    def __init__(
        self,
        params: LeoWalkParams | None = None,
        contact: CompliantContact | None | str = "default",
        dt: float = 0.03,
        substep: float = 0.0005,
        codegen: bool | str = "auto",
        method: str = "semi-implicit",
    ) -> None:
        if method not in ("semi-implicit", "rk4"):
            raise ValueError(f"method must be 'semi-implicit' or 'rk4', got {method!r}")
        self.method = method
        if not (np.isfinite(dt) and dt > 0 and np.isfinite(substep) and substep > 0):
            raise ValueError(f"dt and substep must be > 0, got dt={dt!r}, substep={substep!r}")
        self.params = params if params is not None else LeoWalkParams()
        self.system = build_leo_walk(**{f: getattr(self.params, f) for f in self.params.__dataclass_fields__})
        self.contact = CompliantContact() if isinstance(contact, str) and contact == "default" else contact
        self.dt = float(dt)
        self.n_sub = max(1, int(np.ceil(self.dt / substep - 1e-9)))
        self.h = self.dt / self.n_sub
        self.codegen = codegen
        self._k_motor = self.params.body.k_tau * self.params.body.k_gear if self.params.motors else 0.0
        self._resistance = self.params.body.resistance

    # ------------------------------------------------------------------ symbolic
    @cached_property
    def _contact_jacobians(self):
        q = ca.SX.sym("q", self.system.nq)
        out = []
        for name in LEO_WALK_CONTACTS:
            p = self.system.rbd.frame_position(q, name)
            out.append((p, ca.jacobian(p, q)))
        return q, out

    def contact_torque(self) -> ca.Function:
        """``tau_c(q, v)``: generalized forces of the ground contact (and ``F`` (2, 4), per point
        ``[F_t; F_n]``); built once."""
        if "_tau_c" not in self.__dict__:
            self.__dict__["_tau_c"] = self._build_contact_torque()
        return self.__dict__["_tau_c"]

    def _build_contact_torque(self) -> ca.Function:
        q0, jac = self._contact_jacobians
        v = ca.SX.sym("v", self.system.nv)
        pos = [p for p, _ in jac]
        vel = [ca.mtimes(J, v) for _, J in jac]
        if self.contact is None:
            return ca.Function(
                "tau_c", [q0, v], [ca.DM.zeros(self.system.nv), ca.DM.zeros(2, 4)], ["q", "v"], ["tau", "F"]
            )
        forces = contact_forces(pos, vel, self.contact)
        tau = 0
        for (_, J), (ft, fn) in zip(jac, forces, strict=True):
            tau = tau + ca.mtimes(J.T, ca.vertcat(ft, 0, fn))
        F = ca.horzcat(*[ca.vertcat(ft, fn) for ft, fn in forces])
        return ca.Function("tau_c", [q0, v], [tau, F], ["q", "v"], ["tau", "F"])

    @cached_property
    def ode(self) -> ca.Function:
        """``ode(x, u, p) -> (xdot, power, torque)``: contact dynamics, each motor's electrical
        power ``U I`` and torque ``K I``."""
        s = self.system
        x, u, p = s.symbols
        q, v = x[: s.nq], x[s.nq :]
        tau = s.actuation(q, v, u, p, lambda items: ca.vertcat(*items))
        tau_c, _ = self.contact_torque()(q, v)
        a = s.rbd.aba(q, v, tau + tau_c)
        w = v[len(_BASE) :]
        current = (u - self._k_motor * w) / self._resistance
        return ca.Function(
            "walk_ode",
            [x, u, p],
            [ca.vertcat(v, a), u * current, self._k_motor * current],
            ["x", "u", "p"],
            ["xdot", "power", "torque"],
        )

    def _dissipation(self, q, v, p):
        """``D(q, v) >= 0``: minus the derivative of the velocity-dependent forces (motor
        back-EMF, viscous joint friction, contact damping and friction) with respect to ``v``."""
        nb = len(_BASE)
        bemf = self._k_motor**2 / self._resistance
        D = ca.diag(ca.vertcat(ca.DM.zeros(nb), (bemf + p[0]) * ca.DM.ones(len(LEO_WALK_JOINTS))))
        if self.contact is None:
            return D
        c = self.contact
        _, jac = self._contact_jacobians
        q0 = self._contact_jacobians[0]
        for pos, J in jac:
            pos = ca.substitute(pos, q0, q)
            J = ca.substitute(J, q0, q)
            vel = ca.mtimes(J, v)
            d = c.ground - pos[2]
            fn_raw = c.stiffness * d - c.damping * vel[2]
            fn = ca.if_else(d > 0, ca.fmax(0, fn_raw), 0)
            dn = ca.if_else(ca.logic_and(d > 0, fn_raw > 0), c.damping, 0)
            dt = c.friction * fn / ca.cosh(vel[0] / c.slip_velocity) ** 2 / c.slip_velocity
            Jx, Jz = J[0, :], J[2, :]
            D = D + dt * ca.mtimes(Jx.T, Jx) + dn * ca.mtimes(Jz.T, Jz)
        return D

    @cached_property
    def _substep(self) -> ca.Function:
        """One integration substep of the state augmented with each motor's work and torque integrals."""
        s, h, nu = self.system, self.h, self.system.nu
        _, u, p = s.symbols
        xa = ca.SX.sym("xa", s.nx + 2 * nu)
        x = xa[: s.nx]
        if self.method == "rk4":

            def f(z):
                xdot, pw, tq = self.ode(z[: s.nx], u, p)
                return ca.vertcat(xdot, pw, tq)

            k1 = f(xa)
            k2 = f(xa + h / 2 * k1)
            k3 = f(xa + h / 2 * k2)
            k4 = f(xa + h * k3)
            nxt = xa + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:  # semi-implicit Euler, dissipative forces linearly implicit
            q, v = x[: s.nq], x[s.nq :]
            tau = s.actuation(q, v, u, p, lambda items: ca.vertcat(*items))
            tau_c, _ = self.contact_torque()(q, v)
            M = s.rbd.crba(q)
            rhs = tau + tau_c - s.rbd.nonlinear_effects(q, v)
            v1 = v + h * ca.solve(M + h * self._dissipation(q, v, p), rhs)
            q1 = q + h * v1
            w = v1[len(_BASE) :]
            current = (u - self._k_motor * w) / self._resistance
            nxt = ca.vertcat(
                q1, v1, xa[s.nx : s.nx + nu] + h * u * current, xa[s.nx + nu :] + h * self._k_motor * current
            )
        return ca.Function("walk_substep", [xa, u, p], [nxt])

    @cached_property
    def step_function(self) -> ca.Function:
        """``F(x, u, p) -> (x_next, work, torque_mean)`` over one control period (compiled)."""
        s, nu = self.system, self.system.nu
        acc = self._substep.mapaccum("walk_substeps", self.n_sub)
        X = ca.MX.sym("x", s.nx)
        U = ca.MX.sym("u", nu)
        P = ca.MX.sym("p", s.np)
        z0 = ca.vertcat(X, ca.MX.zeros(2 * nu))
        Z = acc(z0, ca.repmat(U, 1, self.n_sub), ca.repmat(P, 1, self.n_sub))
        zT = Z[:, -1]
        F = ca.Function(
            "walk_step",
            [X, U, P],
            [zT[: s.nx], zT[s.nx : s.nx + nu], zT[s.nx + nu :] / self.dt],
            ["x", "u", "p"],
            ["x_next", "work", "torque"],
        )
        from ocrl.models.codegen import codegen_enabled, compile_functions

        if codegen_enabled(self.codegen):
            (F,) = compile_functions([F], "leo_walk")
        return F

    # ------------------------------------------------------------------ numeric
    def step(self, x, u, p=None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Advance one control period from ``x`` with the voltages ``u`` (clipped to ``+-u_max``).

        Returns the next state and ``{"work": (7,) J, "torque": (7,) N m}`` (each motor's
        electrical work and mean torque over the period).
        """
        s = self.system
        x = s.check_state(x)
        u = np.clip(s.check_control(u), s.u_min, s.u_max)
        p = s.check_params(p)
        xn, work, torque = self.step_function(x, u, p)
        xn = np.asarray(xn).ravel()
        if not np.all(np.isfinite(xn)):
            raise FloatingPointError(f"leo_walk simulation diverged from x={x.tolist()} with u={u.tolist()}")
        return xn, {"work": np.asarray(work).ravel(), "torque": np.asarray(torque).ravel()}

    def contact_points(self, q) -> np.ndarray:
        """World (x, z) of heel and toe of each foot, (4, 2), in :data:`LEO_WALK_CONTACTS` order."""
        return np.array([np.asarray(self.system.frame_position(n)(q)).ravel()[[0, 2]] for n in LEO_WALK_CONTACTS])

    def standing_state(self, hip: float = 0.3, knee: float = -0.6, pitch: float = 0.0, arm: float = 0.0) -> np.ndarray:
        """A symmetric pose at rest with both feet flat on the ground (``ankle`` chosen so the
        foot is level), the base height set so the heels just touch (plus the static
        penetration, ignored)."""
        ankle = pitch - hip - knee
        qj = np.array([hip, knee, ankle, hip, knee, ankle, arm])
        q = np.concatenate([[0.0, 0.0, pitch], qj])
        z = self.contact_points(q)[:, 1].min()
        q[1] = -z
        return np.concatenate([q, np.zeros(self.system.nv)])
