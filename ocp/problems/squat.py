"""Leo squatting: the task as data, its OCP and its NMPC.

Steps, as in acados' examples: the model (:func:`squat_system`, Leo with its feet fixed, the
shoulder held by a PD controller, three voltages for ankle, knee and hip of both legs), the task
(:class:`LeoSquatTask`), the problem (:func:`squat_ocp`) and the controller (:func:`squat_nmpc`).
The episode (setpoint switches, falls, the plants with their mismatch) is
:class:`ocrl.learning.envs.leo_squat.SquatEpisode`.

The setpoint height ``h_bar`` is part of the controller's state: the OCP's state is
``[q (4), v (4), h_bar]`` with ``h_bar' = 0``, so one compiled NLP serves both setpoints and
a controller sees what an RL state of the task holds (angles, rates, setpoint).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ocrl import models
from ocrl.models.system import System
from ocrl.ocp.problem import OCP

__all__ = [
    "LeoSquatTask",
    "LEO_SQUAT",
    "squat_system",
    "squat_functions",
    "squat_ocp",
    "squat_nmpc",
    "rest_pose",
]


@dataclass(frozen=True)
class LeoSquatTask:
    """Leo's squatting task of the thesis's Ch. 4.5: reach the upper and lower setpoints in turn.

    The NMPC stage cost (Ch. 4.5.2) is the least-squares ``L = |r|^2`` of the residuals ``r = (
    w_height (height - h_bar), w_com (x_c - x_c0), w_pose (pose - pose_ref), w_vel phid_legs)``
    with ``height`` the root point's height,
    ``x_c`` the horizontal centre of mass, ``pose = ankle + knee + hip`` (the torso pitch) and
    ``phid_legs`` the rates of ankle, knee and hip. The objective is its plain sum over the
    1 s horizon ((4.2a): a Lagrange term, no discount, no terminal cost). The setpoint
    switches when the root point is within ``switch_tol`` of it.

    The weights multiply the residuals, not their squares. The thesis prints ``L = 0.05 (height -
    h_bar)^2 + ...``, but the authors' released NMPC (MUSCOD least squares, ikoryakovskiy/grl,
    ``nmpc_leo_squat_*``) and RL reward (``rbdl_leo_squatting_task.cpp``) square weighted
    residuals, ``(50 (height - h_bar))^2 + (100 (x_c - x_c0))^2 + (50 (pose - 0.3))^2 + (3
    phid)^2``: the thesis's numbers divided by 1000, which gives the same optimum. Read as
    weights of squares instead, the rate penalty is 17x stronger relative to the height error and
    the NMPC creeps (measured: 0.006 m/s, one setpoint in ~12 s instead of ~2.5 s).

    ``com_ref`` (``x_c0``) ``None`` is the middle of the foot, between heel and toe, as in the
    authors' code (``support_center``). Joint rates are bounded by ``v_max`` in the NMPC (the
    authors' MUSCOD problem: 10 rad/s; not in the thesis).
    """

    setpoints: tuple[float, float] = (0.28, 0.35)
    switch_tol: float = 0.01
    w_height: float = 0.05
    w_com: float = 0.10
    w_pose: float = 0.05
    pose_ref: float = 0.3
    w_vel: float = 0.003
    com_ref: float | None = None
    horizon: float = 1.0
    dt: float = 1.0 / 30.0
    episode: float = 15.0
    u_max: float = 10.0
    fall_angle: float = 1.0  # rad (57.3 deg) of torso pitch
    v_max: float = 10.0

    def __post_init__(self) -> None:
        lo, hi = self.setpoints
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"setpoints must be two heights 0 < lower < upper, got {self.setpoints!r}")
        for name in ("switch_tol", "horizon", "dt", "episode", "u_max", "fall_angle", "v_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")

    @property
    def n_intervals(self) -> int:
        return int(round(self.horizon / self.dt))

    @property
    def n_steps(self) -> int:
        return int(round(self.episode / self.dt))


#: Leo's squat with the thesis's numbers.
LEO_SQUAT = LeoSquatTask()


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

def squat_functions(system: System, task: LeoSquatTask = LEO_SQUAT) -> dict[str, ca.Function]:
    """CasADi functions of the squat (built once per system and task, cached in ``system.extras``).

    ``height(q)`` root point height, ``com_x(q)`` horizontal centre of mass, ``pose(q)`` torso
    pitch (ankle + knee + hip), ``support(q)`` = (x_toe - x_c, x_c - x_heel) (>= 0: statically
    stable), ``residual(x, u, h_bar)`` and ``L = |residual|^2`` the stage cost of Ch. 4.5.2
    (``x`` the 8 plant states; see :class:`~ocrl.ocp.problems.squat.LeoSquatTask` for the weights).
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
        # the compiled kernel (HPIPM) where there is a compiler; without one, OSQP on the condensed
        # QP (ProxSuite's dense QP hit its iteration cap under exploring compensations of +-2 V)
        from ocrl.ocp.kernel import kernel_available

        kwargs.setdefault("qp", "auto" if kernel_available() else "osqp")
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
