"""Leo squatting (thesis Ch. 4.5): the OCP, the NMPC and the squat episode.

Steps, as in acados' examples: the model (:func:`squat_system`, Leo with its feet fixed, the
shoulder held by a PD controller, three voltages for ankle, knee and hip of both legs), the
problem (:func:`squat_ocp`), the controller (:func:`squat_nmpc`) and the closed loop
(:func:`run_squat`).

The setpoint height ``h_bar`` is part of the controller's state: the OCP's state is
``[q (4), v (4), h_bar]`` with ``h_bar' = 0``, so one compiled NLP serves both setpoints and
a controller sees exactly what the thesis's RL state holds (angles, rates, setpoint).

The episode starts at rest at one setpoint (chosen by the seed), aims at the other, and
switches the setpoint whenever the root point is within ``switch_tol`` of it; a fall
(|torso pitch| > 57.3 deg) ends it. Measures (Ch. 4.5.4): ``L_up`` / ``L_low`` the stage cost
summed while reaching the upper / lower setpoint (mean over the completed reaches),
``squats`` (half a squat per reached setpoint), ``falls``, ``violations`` (centre of mass
off the foot, joint limits).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from ocrl import models
from ocrl.models.plant import PlantOptions
from ocrl.models.system import System
from ocrl.ocp.controller import REQUIRED_STATS, check_controller
from ocrl.ocp.problem import OCP
from ocrl.ocp.tasks import LEO_SQUAT, LeoSquatTask

__all__ = [
    "SQUAT_PLANTS",
    "SQUAT_VARIANTS",
    "MotorHeating",
    "squat_system",
    "squat_plant",
    "squat_heating",
    "squat_functions",
    "squat_ocp",
    "squat_nmpc",
    "rest_pose",
    "SquatResult",
    "SquatEpisode",
    "run_squat",
    "squat_rmse",
    "THESIS_TABLE_4_1",
]

#: Table 4.1 of the thesis (simulation; L x 10, RMSE x 1e4), for the comparison in reports. The
#: thesis's L has its own scale (its NMPC and reward weights are 1000x the printed ones, see
#: :class:`~ocrl.ocp.tasks.LeoSquatTask`); ratios between its rows are what compares.
THESIS_TABLE_4_1: dict[str, dict[str, float]] = {
    "nmpc_ideal": {"L_up_x10": 5.2, "L_low_x10": 4.0, "squats": 3.0, "rmse_x1e4": 0.0},
    "cal_g0.97_ideal": {"L_up_x10": 5.4, "L_low_x10": 4.4, "squats": 3.0, "rmse_x1e4": 6.4},
    "mpml_ideal": {"L_up_x10": 5.2, "L_low_x10": 4.0, "squats": 3.5, "rmse_x1e4": 1.7},
    "cal_g0.99_ideal": {"L_up_x10": 5.1, "L_low_x10": 4.0, "squats": 3.5, "rmse_x1e4": 11.8},
    "nmpc_coulomb": {"L_up_x10": 9.3, "L_low_x10": 7.1, "squats": 0.0, "rmse_x1e4": 20.1},  # text: 20.4 +- 0.2
    "mpml_coulomb": {"L_up_x10": 5.4, "L_low_x10": 4.1, "squats": 3.2, "rmse_x1e4": 4.3},
    "cal_g0.97_coulomb": {"L_up_x10": 5.6, "L_low_x10": 4.6, "squats": 2.5, "rmse_x1e4": 10.4},
    "cal_g0.99_coulomb": {"L_up_x10": 5.4, "L_low_x10": 4.1, "squats": 3.9, "rmse_x1e4": 13.2},
}

#: The plants of Ch. 4.5.1: the idealized model (no friction) and the realistic one with
#: Coulomb friction ``-0.2 tanh(2000 phid)`` in all joints. The friction is stiff near rest
#: (slope 400 N m s/rad on joint inertias of ~1e-3 kg m^2: eigenvalues of order -1e5 /s), far
#: outside RK4's stability at the 1 ms substep: RK4 chatters there at ~0.01-0.03 rad/s and lets
#: the stalled robot creep (the NMPC stalled 1.6-1.9 cm short of a setpoint instead of 2.8-3.1
#: with Radau). Radau is accurate but needs ~80 steps per sample where velocities cross zero
#: (0.1 s per sample in a training profile); the plant uses fixed 1 ms steps of semi-implicit
#: Euler with the friction linearly implicit (``method="implicit-friction"``: stable, ~1 ms per
#: sample; 2e-4 - 6e-4 rad from LSODA at 1e-9 after 0.5 s of motion, RK4 4e-3 - 7e-3).
SQUAT_PLANTS: dict[str, PlantOptions] = {
    "ideal": PlantOptions(),
    "coulomb": PlantOptions(coulomb=0.2, coulomb_k=2000.0, method="implicit-friction"),
}


def squat_system(**params) -> System:
    """The squatting Leo of Ch. 4.5 with the shoulder held by its PD controller (the thesis's
    NMPC controls ankle, knee and hip; ``params`` override :class:`ocrl.models.LeoSquatParams`).

    Without ``params`` one shared instance is returned, so that environments, controllers and
    assessments reuse its symbolic functions (cached in ``extras``) instead of rebuilding them.
    """
    if not params:
        return _default_squat_system()
    params.setdefault("arm", "pd")
    return models.get_system("leo_squat", **params)


@functools.cache
def _default_squat_system() -> System:
    return models.get_system("leo_squat", arm="pd")


#: Plant variants that ``+`` adds to a base plant (``"coulomb+springs+delay"``): the hip
#: springs of App. B.2, the control delay of Ch. 4.5.1 and motor heating (:class:`MotorHeating`).
SQUAT_VARIANTS = ("springs", "delay", "thermal")
#: App. B.2: torsion springs ``-K_hip (phi_hip - phi_hip_bar)`` in the hips, K_hip = 3.50 N m/rad,
#: unloaded at the hip angle of the upper setpoint (thesis 1.03 rad; ours at rest 0.996 rad).
HIP_SPRING = 3.5
#: Ch. 4.5.1: measurement, computation and actuation delay 13.0 +- 1.7 ms.
CONTROL_DELAY = 0.013


@dataclass(frozen=True)
class MotorHeating:
    """Leg-motor temperatures and a Coulomb friction that grows with them.

    The thesis names the effect (on the real Leo the gearbox friction depends on the motor
    temperature, and NMPC fails at 38 degC, Ch. 4.5.1 and 4.6) but gives no model: this first-
    order one and every number in it are assumptions, of the order of small DC motors' data
    sheets. Each leg joint's motors (alike in both legs) heat by their copper losses
    ``P = i^2 R``, ``i = (U - K_tau K_G phid) / R`` and cool to ambient through one thermal
    resistance, ``C dT/dt = P - (T - T_amb) / R_th`` (solved exactly over a sample, ``P`` held);
    the joint's Coulomb amplitude is ``c (1 + alpha (T - t_ref))`` (not below 0), rounded to
    1e-3 N m (the plant's right-hand side is cached per friction value).

    Parameters
    ----------
    t_ambient : float
        Ambient temperature (degC).
    t_start : float, optional
        Motor temperature at the first reset (default ``t_ambient``); later resets keep it.
    r_th : float
        Winding-to-ambient thermal resistance (K/W).
    tau_th : float
        Thermal time constant ``R_th C`` (s).
    alpha : float
        Relative friction change per kelvin.
    t_ref : float
        Temperature at which the friction is the plant's nominal one.
    """

    t_ambient: float = 25.0
    t_start: float | None = None
    r_th: float = 15.0
    tau_th: float = 300.0
    alpha: float = 0.01
    t_ref: float = 25.0

    def __post_init__(self) -> None:
        for name in ("t_ambient", "r_th", "tau_th", "alpha", "t_ref"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"MotorHeating.{name} must be finite")
        if self.r_th <= 0 or self.tau_th <= 0:
            raise ValueError(f"r_th and tau_th must be positive, got {self.r_th}, {self.tau_th}")

    def friction(self, base, temperature) -> np.ndarray:
        """Coulomb amplitudes at ``temperature`` from the nominal ``base`` ones."""
        c = np.asarray(base, float) * np.maximum(0.0, 1.0 + self.alpha * (np.asarray(temperature) - self.t_ref))
        return np.round(c, 3)

    def update(self, temperature, power, dt: float) -> np.ndarray:
        """Temperatures after ``dt`` with the copper losses ``power`` (W per motor) held."""
        t_eq = self.t_ambient + np.asarray(power, float) * self.r_th
        return t_eq + (np.asarray(temperature, float) - t_eq) * np.exp(-dt / self.tau_th)


def _parse_plant(plant: str) -> tuple[str, tuple[str, ...]]:
    if not isinstance(plant, str):
        raise ValueError(f"a squat plant is a name such as 'coulomb+springs' or PlantOptions, got {plant!r}")
    base, *mods = plant.split("+")
    if base not in SQUAT_PLANTS:
        raise ValueError(f"unknown squat plant {plant!r}; choose one of {sorted(SQUAT_PLANTS)} or pass PlantOptions")
    bad = [m for m in mods if m not in SQUAT_VARIANTS]
    if bad:
        raise ValueError(f"unknown plant variant(s) {bad} in {plant!r}; variants are {SQUAT_VARIANTS}")
    if "thermal" in mods and base == "ideal":
        raise ValueError("'thermal' makes the Coulomb friction depend on temperature: use 'coulomb+thermal'")
    return base, tuple(mods)


@functools.cache
def _upper_hip_angle() -> float:
    return float(rest_pose(max(LEO_SQUAT.setpoints))[0][2])


def squat_plant(plant: str | PlantOptions) -> PlantOptions:
    """:class:`~ocrl.models.plant.PlantOptions` of a named plant (:data:`SQUAT_PLANTS`, with
    ``+``-joined :data:`SQUAT_VARIANTS`, e.g. ``"coulomb+springs+delay"``) or the options given.
    ``"thermal"`` is not in the options (see :func:`squat_heating`)."""
    if isinstance(plant, PlantOptions):
        return plant
    base, mods = _parse_plant(plant)
    opts = SQUAT_PLANTS[base]
    if "springs" in mods:
        opts = replace(opts, spring=(("hip", HIP_SPRING, _upper_hip_angle()),))
    if "delay" in mods:
        opts = replace(opts, delay=CONTROL_DELAY)
    return opts


def squat_heating(plant: str | PlantOptions) -> MotorHeating | None:
    """The motor heating of a named plant with ``"thermal"`` (default :class:`MotorHeating`), else None."""
    if isinstance(plant, PlantOptions):
        return None
    return MotorHeating() if "thermal" in _parse_plant(plant)[1] else None


def squat_functions(system: System, task: LeoSquatTask = LEO_SQUAT) -> dict[str, ca.Function]:
    """CasADi functions of the squat (built once per system and task, cached in ``system.extras``).

    ``height(q)`` root point height, ``com_x(q)`` horizontal centre of mass, ``pose(q)`` torso
    pitch (ankle + knee + hip), ``support(q)`` = (x_toe - x_c, x_c - x_heel) (>= 0: statically
    stable), ``residual(x, u, h_bar)`` and ``L = |residual|^2`` the stage cost of Ch. 4.5.2
    (``x`` the 8 plant states; see :class:`~ocrl.ocp.tasks.LeoSquatTask` for the weights).
    """
    key = ("squat_functions", task)
    if key in system.extras:
        return system.extras[key]
    q = ca.SX.sym("q", system.nq)
    height = system.frame_position("root")(q)[2]
    com_x = system.center_of_mass(q)[0]
    pose = q[0] + q[1] + q[2]
    heel_x = system.frame_position("heel")(q)[0]
    toe_x = system.frame_position("toe")(q)[0]
    x_c0 = 0.5 * (heel_x + toe_x) if task.com_ref is None else task.com_ref
    x = ca.SX.sym("x", system.nx)
    u = ca.SX.sym("u", system.nu)
    h_bar = ca.SX.sym("h_bar")
    qx, vx = x[: system.nq], x[system.nq :]
    f_h = ca.Function("height", [q], [height], ["q"], ["height"])
    f_c = ca.Function("com_x", [q], [com_x], ["q"], ["com_x"])
    f_p = ca.Function("pose", [q], [pose], ["q"], ["pose"])
    f_s = ca.Function("support", [q], [ca.vertcat(toe_x - com_x, com_x - heel_x)], ["q"], ["support"])
    f_ref = ca.Function("com_ref", [q], [x_c0])
    r = ca.vertcat(
        task.w_height * (f_h(qx) - h_bar),
        task.w_com * (f_c(qx) - f_ref(qx)),
        task.w_pose * (f_p(qx) - task.pose_ref),
        task.w_vel * vx[:3],
    )
    L = ca.dot(r, r)
    out = {
        "height": f_h,
        "com_x": f_c,
        "pose": f_p,
        "support": f_s,
        "L": ca.Function("L_squat", [x, u, h_bar], [L], ["x", "u", "h_bar"], ["L"]),
        "residual": ca.Function("r_squat", [x, u, h_bar], [r], ["x", "u", "h_bar"], ["r"]),
    }
    system.extras[key] = out
    return out


def squat_ocp(task: LeoSquatTask = LEO_SQUAT, system: System | None = None, substeps: int = 4) -> OCP:
    """The NMPC problem of Ch. 4.5.2 on the augmented state ``[q, v, h_bar]``.

    Objective: the stage cost summed over ``horizon / dt`` intervals (no discount, no terminal
    term), times ``dt`` (the integral (4.2a)); dynamics: the idealized model (RK4, ``substeps``
    per interval); constraints: the centre of mass over the foot, the joint limits, ``|u| <=
    u_max``.
    """
    system = system or squat_system()
    fn = squat_functions(system, task)
    nx8, nu = system.nx, system.nu
    x, u, p = ca.SX.sym("x", nx8 + 1), ca.SX.sym("u", nu), ca.SX.sym("p", system.np)
    ode = ca.Function(
        "ode_squat", [x, u, p], [ca.vertcat(system.ode(x[:nx8], u, p), 0)], ["x", "u", "p"], ["xdot"]
    )
    lo, hi = task.setpoints

    def residual(xs, us):
        return fn["residual"](xs[:nx8], us, xs[nx8])

    def support(xs, us):
        return fn["support"](xs[: system.nq])

    u_max = np.full(nu, task.u_max)
    nq = system.nq
    v_max = np.full(nq, task.v_max)
    return OCP(
        ode=ode,
        horizon=task.horizon,
        dt=task.dt,
        x0=np.concatenate([rest_pose(lo, system, task)[0], [hi]]),
        stage_residual=residual,
        terminal_cost=None,
        gamma=1.0,
        p=system.p0,
        x_min=np.concatenate([system.x_min[:nq], -v_max, [-np.inf]]),
        x_max=np.concatenate([system.x_max[:nq], v_max, [np.inf]]),
        u_min=-u_max,
        u_max=u_max,
        path_constraints=support,
        substeps=substeps,
        state_names=(*system.state_names, "h_bar"),
        control_names=system.control_names,
    )


def squat_nmpc(
    kind: str = "rti",
    task: LeoSquatTask = LEO_SQUAT,
    system: System | None = None,
    codegen: bool | str = "auto",
    **kwargs,
):
    """The squat's NMPC on the idealized model.

    ``"rti"`` (default; the thesis's controller, as MUSCOD's real-time iterations): one
    Gauss-Newton QP per sample (:class:`~ocrl.ocp.rti.RealTimeIteration`, path constraints
    linearised), initialised by one IPOPT solve; ``"inmpc"``: IPOPT to convergence at every
    sample (:class:`~ocrl.ocp.nmpc.IdealNMPC`; about 10 iterations, ~50x slower). ``kwargs`` go to the
    controller.
    """
    from ocrl.ocp.ipopt import IpoptSolver

    ocp = squat_ocp(task, system)
    if kind == "rti":
        from ocrl.ocp.rti import RealTimeIteration

        init = IpoptSolver(ocp, tol=1e-6, codegen=False)
        # OSQP on the condensed QP: with exploring compensations (random +-2 V on top of the
        # NMPC) ProxSuite's dense QP hit its iteration cap and fell back to the (slow) slack QP
        # from the ~100th step on; OSQP solved all 300 steps of the same run, 10 ms per step.
        kwargs.setdefault("qp", "osqp")
        return RealTimeIteration(ocp, codegen=codegen, init_solver=init, init_multistart=False, **kwargs)
    if kind == "inmpc":
        from ocrl.ocp.nmpc import IdealNMPC

        return IdealNMPC(ocp, solver=IpoptSolver(ocp, tol=1e-6, codegen=codegen), multistart_on_reset=False, **kwargs)
    raise ValueError(f"unknown squat controller {kind!r}; choose 'rti' or 'inmpc'")


def rest_pose(height: float, system: System | None = None, task: LeoSquatTask = LEO_SQUAT):
    """A static pose at the root height ``height`` and the voltages that hold it.

    Solves ``min 0.10 (x_c - x_c0)^2 + 0.05 (pose - 0.3)^2`` (the task's static cost terms) over
    the joint angles and leg voltages, subject to ``height(q) = height``, the state being an
    equilibrium of the model (zero velocities and accelerations, the shoulder held by its PD
    controller), the joint limits and ``|u| <= u_max``.

    Returns
    -------
    x : numpy.ndarray, shape (8,)
        ``[q, 0]``.
    u : numpy.ndarray, shape (3,)
        Holding voltages.
    """
    system = system or squat_system()
    if not (np.isfinite(height) and height > 0):
        raise ValueError(f"height must be a positive number, got {height!r}")
    key = ("rest_pose", float(height), task)
    if key in system.extras:
        return tuple(a.copy() for a in system.extras[key])
    fn = squat_functions(system, task)
    nq, nu = system.nq, system.nu
    q, u = ca.SX.sym("q", nq), ca.SX.sym("u", nu)
    x = ca.vertcat(q, ca.SX.zeros(nq))
    acc = system.ode(x, u, system.p0)[nq:]
    J = fn["L"](x, u, height) - task.w_height * (fn["height"](q) - height) ** 2
    g = ca.vertcat(fn["height"](q) - height, acc, fn["support"](q))
    solver = ca.nlpsol("rest", "ipopt", {"x": ca.vertcat(q, u), "f": J, "g": g}, _QUIET)
    q_lo, q_hi = system.x_min[:nq], system.x_max[:nq]
    lbx = np.concatenate([np.maximum(q_lo, -np.pi), -task.u_max * np.ones(nu)])
    ubx = np.concatenate([np.minimum(q_hi, np.pi), task.u_max * np.ones(nu)])
    q0 = np.array([0.4, -0.8, 0.5, 0.0])[:nq]
    lbg, ubg = np.r_[np.zeros(1 + nq), 0, 0], np.r_[np.zeros(1 + nq), np.inf, np.inf]
    r = solver(x0=np.concatenate([q0, np.zeros(nu)]), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    if not solver.stats()["success"]:
        status = solver.stats()["return_status"]
        raise ValueError(f"no static pose of Leo at root height {height} m within the limits ({status})")
    z = np.asarray(r["x"]).ravel()
    out = (np.concatenate([z[:nq], np.zeros(nq)]), z[nq:])
    system.extras[key] = out
    return tuple(a.copy() for a in out)


_QUIET = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-10}


@dataclass
class SquatResult:
    """One squat episode.

    Attributes
    ----------
    t : numpy.ndarray, shape (K + 1,)
    x : numpy.ndarray, shape (K + 1, 8)
        Plant states.
    u : numpy.ndarray, shape (K, 3)
        Applied voltages.
    h_bar : numpy.ndarray, shape (K + 1,)
        The setpoint aimed at in each step.
    L : numpy.ndarray, shape (K,)
        Stage cost of each step (the state, the applied control and the step's setpoint).
    switches : list of int
        Steps at which a setpoint was reached (the setpoint switches after them).
    L_up, L_low : float
        Stage cost summed over a reach of the upper / lower setpoint, mean over the completed
        reaches (over the episode's only, unfinished reach when none was completed; NaN if the
        setpoint was never aimed at).
    squats : float
        Half a squat per reached setpoint.
    fell : bool
        Whether the torso pitch passed the fall angle (the episode stops there).
    violations : dict
        Steps with the centre of mass off the foot (``support``) and with a joint limit passed
        (``joint_limits``), and the largest violation of each (m, rad).
    failures : int
        Controller steps reported as failed (``stats["success"] == False``).
    stats : list of dict
        The controller's stats per step.
    meta : dict
        Configuration (plant, start, seed, task, controller).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    h_bar: np.ndarray
    L: np.ndarray
    switches: list[int]
    L_up: float
    L_low: float
    squats: float
    fell: bool
    violations: dict[str, Any]
    failures: int
    stats: list[dict[str, Any]] = field(repr=False)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def reached_up(self) -> int:
        """Number of completed reaches of the upper setpoint."""
        hi = max(self.meta["task"]["setpoints"])
        return sum(1 for k in self.switches if self.h_bar[k] == hi)

    @property
    def reached_low(self) -> int:
        """Number of completed reaches of the lower setpoint."""
        return len(self.switches) - self.reached_up

    def summary(self) -> dict[str, Any]:
        """The JSON-friendly measures (no trajectories)."""
        return {
            "L_up": self.L_up,
            "L_low": self.L_low,
            "squats": self.squats,
            "fell": self.fell,
            "falls": int(self.fell),
            "violations": self.violations,
            "failures": self.failures,
            "reached_up": self.reached_up,
            "reached_low": self.reached_low,
            "steps": len(self.u),
            **{k: v for k, v in self.meta.items() if k != "task"},
        }


def _phase_costs(L: np.ndarray, h_bar: np.ndarray, switches: list[int], level: float) -> float:
    """Mean over completed reaches of ``level`` of the summed stage cost (see :class:`SquatResult`)."""
    bounds, start = [], 0
    for k in switches:
        bounds.append((start, k + 1, True))
        start = k + 1
    if start < len(L):
        bounds.append((start, len(L), False))
    sums = [(float(L[a:b].sum()), done) for a, b, done in bounds if h_bar[a] == level]
    done = [s for s, d in sums if d]
    if done:
        return float(np.mean(done))
    return sums[0][0] if sums else float("nan")


class SquatEpisode:
    """The squat episode's bookkeeping, one plant step at a time (shared by :func:`run_squat` and
    the RL environments of :mod:`ocrl.learning.compensators`).

    ``reset`` puts the robot at rest at a setpoint aiming at the other; ``step(u)`` advances the
    plant by one sample, counts constraint violations, switches the setpoint when the root point
    is within ``switch_tol`` of it and detects a fall (which ends the episode).

    Parameters
    ----------
    system : System
        The plant's rigid-body model (:func:`squat_system`).
    plant : str or PlantOptions
        ``"ideal"``, ``"coulomb"``, optionally with ``+springs``, ``+delay``, ``+thermal``.
    task : LeoSquatTask
    heating : MotorHeating, optional
        Motor temperatures and temperature-dependent friction (default: the plant name's).
        ``temperature`` holds the ankle, knee and hip motors' (degC); they persist over resets.
    """

    def __init__(
        self,
        system: System,
        plant: str | PlantOptions = "ideal",
        task: LeoSquatTask = LEO_SQUAT,
        heating: MotorHeating | None = None,
    ) -> None:
        self.system, self.task = system, task
        self.options = squat_plant(plant)
        self.plant = plant
        self.heating = heating if heating is not None else squat_heating(plant)
        self.fn = squat_functions(system, task)
        self._q_lo, self._q_hi = system.x_min[: system.nq], system.x_max[: system.nq]
        self.x = None
        self.temperature = None
        if self.heating is not None:
            names = system.joint_names
            self._c_nominal = self.options.joint_vector(self.options.coulomb, names, "coulomb")
            par = system.params
            self._k_motor = par.k_tau * par.k_gear
            self._resistance = par.resistance
            t0 = self.heating.t_ambient if self.heating.t_start is None else self.heating.t_start
            self.temperature = np.full(3, float(t0))

    @property
    def augmented(self) -> np.ndarray:
        """``[q, v, h_bar]``: what the controller sees."""
        return np.concatenate([self.x, [self.h_bar]])

    def reset(self, start: str, temperature: float | None = None) -> np.ndarray:
        """Rest at the ``"lower"`` or ``"upper"`` setpoint, aiming at the other; returns the
        augmented state. ``temperature`` (degC) sets the motors' (with heating; else kept)."""
        if start not in ("lower", "upper"):
            raise ValueError(f"start must be 'lower' or 'upper', got {start!r}")
        if temperature is not None:
            if self.heating is None:
                raise ValueError("temperature given but the plant has no motor heating (use '...+thermal')")
            if not np.isfinite(temperature):
                raise ValueError(f"temperature must be finite, got {temperature!r}")
            self.temperature = np.full(3, float(temperature))
        lo, hi = self.task.setpoints
        self.x, _ = rest_pose(lo if start == "lower" else hi, self.system, self.task)
        self.h_bar = hi if start == "lower" else lo
        self.start = start
        self.k = 0
        self.switches: list[int] = []
        self.fell = False
        self.u_prev = None
        self.violations = {"support": 0, "support_max": 0.0, "joint_limits": 0, "joint_limits_max": 0.0}
        return self.augmented

    def stage_cost(self, x, u, h_bar) -> float:
        """The NMPC stage cost ``L(x, u)`` with setpoint ``h_bar``."""
        return float(self.fn["L"](x, u, h_bar))

    def step(self, u) -> dict[str, Any]:
        """Apply ``u`` for one sample. Returns ``{"x", "h_bar", "L", "switched", "fell",
        "violated"}``: the new plant state, the setpoint aimed at next, the stage cost of this step
        (state before the step, ``u``, this step's setpoint), and the step's events."""
        if self.x is None:
            raise RuntimeError("call reset() before step()")
        if self.fell:
            raise RuntimeError("the robot fell: reset() before stepping again")
        u = self.system.check_control(u)
        task, nq = self.task, self.system.nq
        L = self.stage_cost(self.x, u, self.h_bar)
        options = self.options
        if self.heating is not None:
            c = self._c_nominal.copy()
            c[:3] = self.heating.friction(c[:3], self.temperature)
            options = replace(options, coulomb=tuple(zip(self.system.joint_names, c.tolist(), strict=True)))
        x_next = self.system.simulate(
            self.x, u, task.dt, options=options, u_prev=u if self.u_prev is None else self.u_prev
        )
        if self.heating is not None:
            w = 0.5 * (self.x[nq : nq + 3] + x_next[nq : nq + 3])
            current = (np.asarray(u[:3], float) - self._k_motor * w) / self._resistance
            self.temperature = self.heating.update(self.temperature, current**2 * self._resistance, task.dt)
        q = x_next[:nq]
        v = self.violations
        s = np.asarray(self.fn["support"](q)).ravel()
        violated = False
        if s.min() < -1e-9:
            v["support"] += 1
            v["support_max"] = max(v["support_max"], float(-s.min()))
            violated = True
        lim = max(float(np.max(self._q_lo - q)), float(np.max(q - self._q_hi)))
        if lim > 1e-9:
            v["joint_limits"] += 1
            v["joint_limits_max"] = max(v["joint_limits_max"], lim)
            violated = True
        switched = abs(float(self.fn["height"](q)) - self.h_bar) <= task.switch_tol
        if switched:
            self.switches.append(self.k)
            lo, hi = task.setpoints
            self.h_bar = lo if self.h_bar == hi else hi
        self.fell = abs(float(self.fn["pose"](q))) > task.fall_angle
        self.x, self.u_prev = x_next, u
        self.k += 1
        return {"x": x_next, "h_bar": self.h_bar, "L": L, "switched": switched, "fell": self.fell, "violated": violated}


def run_squat(
    controller,
    plant: str | PlantOptions = "ideal",
    *,
    task: LeoSquatTask = LEO_SQUAT,
    system: System | None = None,
    start: str | None = None,
    seed: int = 0,
    duration: float | None = None,
    progress: bool = False,
    episode: SquatEpisode | None = None,
    temperature: float | None = None,
) -> SquatResult:
    """Run a squat episode of ``controller`` on a plant.

    Parameters
    ----------
    controller : Controller
        Sees the augmented state ``[q, v, h_bar]`` (9,) and returns the three leg voltages.
    plant : str or PlantOptions
        The simulated plant (:data:`SQUAT_PLANTS`, optionally ``+springs``, ``+delay``,
        ``+thermal``: :func:`squat_plant`).
    task : LeoSquatTask
    system : System, optional
        The plant's rigid-body model (default :func:`squat_system`).
    start : {"lower", "upper"}, optional
        The setpoint the robot starts at rest at (it aims at the other); by default chosen at
        random with ``seed`` (the thesis's random start).
    seed : int
    duration : float, optional
        Episode length (default ``task.episode``, 15 s).
    progress : bool
        A tqdm progress bar.
    episode : SquatEpisode, optional
        Run in this episode object (its system, plant and task; e.g. to keep its motor
        temperatures, or for an observation that reads them).
    temperature : float, optional
        Motor temperature at the start (degC; plants with ``+thermal``).

    Returns
    -------
    SquatResult
    """
    from tqdm.auto import tqdm

    check_controller(controller)
    if episode is not None:
        system, plant, task = episode.system, episode.plant, episode.task
    system = system or squat_system()
    episode = episode or SquatEpisode(system, plant, task)
    rng = np.random.default_rng(seed)
    lo, hi = task.setpoints
    if start is None:
        start = "lower" if rng.random() < 0.5 else "upper"
    duration = task.episode if duration is None else float(duration)
    n = int(round(duration / task.dt))
    if n < 1:
        raise ValueError(f"duration {duration} s is shorter than one sample ({task.dt} s)")
    xa = episode.reset(start, temperature)
    nx, nu = system.nx, system.nu
    xs = np.empty((n + 1, nx))
    us = np.empty((n, nu))
    hb = np.empty(n + 1)
    Ls = np.empty(n)
    xs[0], hb[0] = episode.x, episode.h_bar
    stats, failures = [], 0
    t0 = time.perf_counter()
    controller.reset(xa)
    k_end = n
    for k in tqdm(range(n), disable=not progress, desc="squat", leave=False):
        uk = np.asarray(controller(xa, k * task.dt), float).reshape(-1)
        if uk.shape != (nu,):
            raise ValueError(f"{type(controller).__name__} returned a control of shape {uk.shape}, expected ({nu},)")
        st = dict(controller.stats)
        missing = [key for key in REQUIRED_STATS if key not in st]
        if missing:
            raise TypeError(f"{type(controller).__name__}.stats lacks {missing}")
        stats.append(st)
        if not st["success"]:
            failures += 1
        if not np.all(np.isfinite(uk)):
            failures += 1
            uk = np.zeros(nu) if episode.u_prev is None else episode.u_prev
        us[k] = uk
        ev = episode.step(uk)
        Ls[k] = ev["L"]
        xs[k + 1], hb[k + 1] = ev["x"], ev["h_bar"]
        xa = episode.augmented
        if ev["fell"]:
            k_end = k + 1
            break
    xs, us, hb, Ls = xs[: k_end + 1], us[:k_end], hb[: k_end + 1], Ls[:k_end]
    # the setpoint of each step is the one aimed at before it (a switch shows from the next step)
    task_d = {f: getattr(task, f) for f in task.__dataclass_fields__}
    switches = episode.switches
    return SquatResult(
        t=np.arange(k_end + 1) * task.dt,
        x=xs,
        u=us,
        h_bar=hb,
        L=Ls,
        switches=switches,
        L_up=_phase_costs(Ls, hb, switches, hi),
        L_low=_phase_costs(Ls, hb, switches, lo),
        squats=0.5 * len(switches),
        fell=episode.fell,
        violations=dict(episode.violations),
        failures=failures,
        stats=stats,
        meta={
            "plant": plant if isinstance(plant, str) else repr(plant),
            "start": start,
            "seed": seed,
            "controller": type(controller).__name__,
            "duration": duration,
            "motor_temperature": None if episode.temperature is None else episode.temperature.tolist(),
            "wall_s": time.perf_counter() - t0,
            "task": task_d,
        },
    )


def squat_rmse(result: SquatResult, reference: SquatResult) -> float:
    """Root mean squared difference (rad) of the leg joint angles (ankle, knee, hip) of ``result``
    from ``reference`` (e.g. NMPC on the ideal plant from the same start), over their common
    samples."""
    n = min(len(result.x), len(reference.x))
    if n == 0:
        raise ValueError("empty squat result")
    d = result.x[:n, :3] - reference.x[:n, :3]
    return float(np.sqrt(np.mean(d**2)))
