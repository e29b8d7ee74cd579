"""Leo squatting (thesis Ch. 4.5): feet fixed to the ground, both legs driven together.

The planar chain is rooted at the (fixed) foot: ``foot -ankle-> shank -knee-> thigh -hip->
torso -shoulder-> arm``. One leg carries doubled masses and inertias and, since both legs'
motors push with the same voltage, doubled motor torque; the arm is single. All joints
rotate about +y (Leo's convention): positive ankle tilts the shank forward, the knee is
negative when bent, the hip is positive when the torso leans forward, and
``pose = ankle + knee + hip`` is the torso pitch.

Geometry and inertias come from the authors' released RBDL squat model, with the values
that are more exact than the thesis's rounded Table A.1 (torso 0.94226 kg, upper leg 0.19978 kg / 0.116 m, lower
leg 0.13691 kg / 0.1085 m, foot 0.07319 kg / 0.081 m). The boom is lumped into the torso as
a virtual point mass at the hip, ``(m_b y_b^2 + J_b) / L_b^2``, which reproduces Table A.1's
"torso + boom" row (1.260 kg, J 8.71 g m^2, y_c 97 mm). Heel and toe lie at
(-0.0315, -0.04859) and (0.0495, -0.04859) m in the foot frame; the heel is the world origin.

Voltage control through the DC-motor model of App. A.1,
``tau = n K_tau K_G (U - K_tau K_G phid) / R`` (n = 2 motors for the leg joints, 1 for the
shoulder). The arm is ``"actuated"`` (its voltage is a fourth control, as in the thesis's
simulated experiment), ``"pd"`` (held by a voltage PD controller inside the model, 3 controls)
or ``"fixed"`` (locked, 3 joints).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np
import pinocchio as pin

from ocrl.models.system import System
from ocrl.models.urdf_gen import urdf_joint as _joint
from ocrl.models.urdf_gen import urdf_link as _link

__all__ = ["LeoSquatParams", "build_leo_squat", "leo_squat_urdf", "URDF_PATH"]

URDF_PATH = resources.files("ocrl.models") / "urdf" / "leo_squat.urdf"

JOINTS = ("ankle", "knee", "hip", "shoulder")


@dataclass(frozen=True)
class LeoSquatParams:
    """Parameters of the squatting Leo (thesis Table A.1, refined by the authors' released RBDL model)."""

    # torso
    torso_mass: float = 0.94226
    torso_com: tuple[float, float] = (-0.00102, 0.009945)  # w.r.t. the root point (x, z)
    torso_iyy: float = 0.004676374
    torso_height: float = 0.24155
    hip_from_root: tuple[float, float] = (0.00273, -0.24155 / 2)
    # boom (lumped into the torso at the hip)
    boom_mass: float = 0.860
    boom_com: float = 0.835
    boom_length: float = 1.70
    boom_izz: float = 0.31863
    # arm
    arm_mass: float = 0.095
    arm_com: tuple[float, float] = (0.05308, -0.14260)
    arm_iyy: float = 0.00087318718
    shoulder_from_root: tuple[float, float] = (-0.00543, 0.091275)
    arm_zero_angle: float = -0.26
    # legs (one leg; the model doubles masses and inertias)
    upper_leg_mass: float = 0.19978
    upper_leg_length: float = 0.116
    upper_leg_com: tuple[float, float] = (0.00285, -0.00481)  # w.r.t. the leg's middle, frame at hip
    upper_leg_iyy: float = 0.000273133
    lower_leg_mass: float = 0.13691
    lower_leg_length: float = 0.1085
    lower_leg_com: tuple[float, float] = (0.00804 + 0.00405, -0.00867)  # w.r.t. the middle, frame at knee
    lower_leg_iyy: float = 0.000153379
    ankle_from_knee_x: float = 0.00405
    foot_mass: float = 0.07319
    foot_com: tuple[float, float] = (0.00048 + 0.009, 0.00461 - 0.03559)
    foot_iyy: float = 0.000048812
    heel: tuple[float, float] = (-0.0315, -0.04859)
    toe: tuple[float, float] = (0.0495, -0.04859)
    # joint limits (Ch. 4.5.2); the shoulder's are not given in the thesis
    q_min: tuple[float, ...] = (-1.57, -2.53, -0.61, -np.pi)
    q_max: tuple[float, ...] = (1.45, -0.02, 2.53, np.pi)
    # motor (App. A.1) and voltage bound (squat NMPC)
    k_tau: float = 6.33e-3
    k_gear: float = 212.6
    resistance: float = 4.6
    u_max: float = 10.0
    leg_motors: int = 2
    # arm handling and its PD controller (our choice: the thesis gives no gains)
    arm: str = "actuated"
    arm_kp: float = 10.0  # V/rad
    arm_kd: float = 0.5  # V s/rad
    arm_ref: float = 0.0
    g: float = 9.81
    # viscous friction in every joint (the model parameter b; Ch. 5's true Leo has 0.03)
    viscous: float = 0.0

    def __post_init__(self) -> None:
        if self.arm not in ("actuated", "pd", "fixed"):
            raise ValueError(f"arm must be 'actuated', 'pd' or 'fixed', got {self.arm!r}")

    @property
    def boom_virtual_mass(self) -> float:
        return (self.boom_com**2 * self.boom_mass + self.boom_izz) / self.boom_length**2


def leo_squat_urdf(par: LeoSquatParams = LeoSquatParams()) -> str:
    """URDF text of the squatting Leo for the given parameters (the shipped file uses the defaults)."""
    lu, ll = par.upper_leg_length, par.lower_leg_length
    # Shank frame at the ankle: the knee lies at (-ankle_from_knee_x, ll) above it.
    knee = (-par.ankle_from_knee_x, ll)
    shank_com = (knee[0] + par.lower_leg_com[0], knee[1] + par.lower_leg_com[1] - ll / 2)
    thigh_com = (par.upper_leg_com[0], lu + par.upper_leg_com[1] - lu / 2)
    # Torso frame at the hip; the root point is -hip_from_root away.
    root = (-par.hip_from_root[0], -par.hip_from_root[1])
    tc = (root[0] + par.torso_com[0], root[1] + par.torso_com[1])
    mt, mb = par.torso_mass, par.boom_virtual_mass
    m_tb = mt + mb
    c_tb = (mt * tc[0] / m_tb, mt * tc[1] / m_tb)  # boom virtual mass sits at the hip (0, 0)
    i_tb = par.torso_iyy + mt * ((tc[0] - c_tb[0]) ** 2 + (tc[1] - c_tb[1]) ** 2) + mb * (c_tb[0] ** 2 + c_tb[1] ** 2)
    shoulder = (root[0] + par.shoulder_from_root[0], root[1] + par.shoulder_from_root[1])
    qmin, qmax = par.q_min, par.q_max
    foot_origin = (-par.heel[0], -par.heel[1])
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by models.leo_squat.leo_squat_urdf(); do not edit by hand. -->\n",
        '<robot name="leo_squat">\n',
        '  <link name="world"/>\n',
        _link("foot", 2 * par.foot_mass, par.foot_com, 2 * par.foot_iyy),
        _joint("foot_fixed", "fixed", "world", "foot", foot_origin),
        '  <link name="heel"/>\n',
        _joint("heel_fixed", "fixed", "foot", "heel", par.heel),
        '  <link name="toe"/>\n',
        _joint("toe_fixed", "fixed", "foot", "toe", par.toe),
        _link("shank", 2 * par.lower_leg_mass, shank_com, 2 * par.lower_leg_iyy),
        _joint("ankle", "revolute", "foot", "shank", (0.0, 0.0), limits=(qmin[0], qmax[0])),
        _link("thigh", 2 * par.upper_leg_mass, thigh_com, 2 * par.upper_leg_iyy),
        _joint("knee", "revolute", "shank", "thigh", knee, limits=(qmin[1], qmax[1])),
        _link("torso", m_tb, c_tb, i_tb),
        _joint("hip", "revolute", "thigh", "torso", (0.0, lu), limits=(qmin[2], qmax[2])),
        '  <link name="root"/>\n',
        _joint("root_fixed", "fixed", "torso", "root", root),
        _link("arm", par.arm_mass, par.arm_com, par.arm_iyy),
        # RBDL's joint_frame E = R_y(arm_zero_angle) maps parent to child coordinates;
        # the URDF origin is the child's orientation in the parent, its transpose.
        _joint("shoulder", "revolute", "torso", "arm", shoulder, pitch=-par.arm_zero_angle, limits=(qmin[3], qmax[3])),
        "</robot>\n",
    ]
    return "".join(parts)


def build_leo_squat(**kwargs) -> System:
    """Build the squatting-Leo ``System``; keyword arguments override :class:`LeoSquatParams`."""
    par = LeoSquatParams(**kwargs)
    if par == LeoSquatParams(
        arm=par.arm, arm_kp=par.arm_kp, arm_kd=par.arm_kd, arm_ref=par.arm_ref, viscous=par.viscous
    ):
        model = pin.buildModelFromUrdf(str(URDF_PATH))
    else:
        model = pin.buildModelFromXML(leo_squat_urdf(par))
    model.name = "leo_squat"
    model.gravity = pin.Motion(np.array([0, 0, -par.g]), np.zeros(3))
    njoint = 4
    if par.arm == "fixed":
        model = pin.buildReducedModel(model, [model.getJointId("shoulder")], np.zeros(model.nq))
        model.name = "leo_squat"
        njoint = 3
    k = par.k_tau * par.k_gear
    gain, back_emf = k / par.resistance, k * k / par.resistance
    n_leg = float(par.leg_motors)
    kp, kd, qref = par.arm_kp, par.arm_kd, par.arm_ref
    arm = par.arm

    def motor(U, w, n):
        return n * (gain * U - back_emf * w)

    def actuation(q, v, u, p, cat):
        tau = [motor(u[i], v[i], n_leg) - p[0] * v[i] for i in range(3)]
        if arm == "actuated":
            tau.append(motor(u[3], v[3], 1.0) - p[0] * v[3])
        elif arm == "pd":
            tau.append(motor(kp * (qref - q[3]) - kd * v[3], v[3], 1.0) - p[0] * v[3])
        return cat(tau)

    names = JOINTS[:njoint]
    controls = tuple(f"U_{j}" for j in (names if arm == "actuated" else JOINTS[:3]))
    nu = len(controls)
    return System(
        name="leo_squat",
        pin_model=model,
        actuation=actuation,
        state_names=tuple(names) + tuple(f"{j}_d" for j in names),
        control_names=controls,
        param_names=("b",),
        p0=np.array([par.viscous]),
        p_min=np.array([0.0]),  # a viscous friction: b >= 0
        u_min=-par.u_max * np.ones(nu),
        u_max=par.u_max * np.ones(nu),
        x_min=np.concatenate([par.q_min[:njoint], -np.inf * np.ones(njoint)]),
        x_max=np.concatenate([par.q_max[:njoint], np.inf * np.ones(njoint)]),
        params=par,
        substep=0.001,
    )
