"""1-DoF motor-driven inverted pendulum of the thesis's Chapter 5.

State ``x = [phi, phid]`` with ``phi = 0`` upright (start hanging at ``phi = pi``); control
``u = [U]``, the motor voltage, ``|U| <= 3 V``.

The thesis gives m = 0.055 kg, l = 0.042 m and the 3 V bound "so that the pendulum cannot
swing up in one go", but not the motor. That pendulum is the Delft (DCSC) lab pendulum used
throughout the RL literature of the group (Busoniu et al. 2010; Grondman 2015), whose
identified constants we take: total inertia about the axis J = 1.91e-4 kg m^2, joint damping
b = 3e-6 N m s, motor constant K = 0.0536 N m/A, resistance R = 9.5 Ohm, so that

    J phidd = m g l sin(phi) - b phid - (K^2 / R) phid + (K / R) U.

They are consistent with the thesis's remark: the largest motor torque K/R * 3 V = 0.0169 N m
is below the gravity torque m g l = 0.0227 N m, so a swing-up needs several swings. (The Leo
motor of App. A.1 would give 0.88 N m and swing up at once, so it is not the motor meant.)
The rod is modelled as a body with its centre of mass at l and the rotational inertia
J - m l^2 about it; the Ch. 5 "true" pendulum (m = 0.090 kg) is this plant with 0.035 kg
added at the centre of mass (``PlantOptions(added_mass={"pendulum": 0.035})``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ocrl.models.system import System

__all__ = ["InvertedPendulumParams", "build_inverted_pendulum"]


@dataclass(frozen=True)
class InvertedPendulumParams:
    """Physical parameters (Ch. 5.5.1 and the DCSC pendulum constants)."""

    mass: float = 0.055
    length: float = 0.042
    inertia: float = 1.91e-4
    damping: float = 3e-6
    motor_k: float = 0.0536
    motor_r: float = 9.5
    g: float = 9.81
    u_max: float = 3.0

    def __post_init__(self) -> None:
        if self.inertia <= self.mass * self.length**2:
            raise ValueError(
                f"inertia {self.inertia} must exceed m l^2 = {self.mass * self.length**2:.3g} (point-mass part)"
            )


def build_inverted_pendulum(**kwargs) -> System:
    """Build the inverted-pendulum ``System``; keyword arguments override :class:`InvertedPendulumParams`."""
    par = InvertedPendulumParams(**kwargs)
    model = pin.Model()
    model.name = "inverted_pendulum"
    model.gravity = pin.Motion(np.array([0, 0, -par.g]), np.zeros(3))
    j = model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "pendulum")
    Ic = (par.inertia - par.mass * par.length**2) * np.eye(3)
    model.appendBodyToJoint(j, pin.Inertia(par.mass, np.array([0, 0, par.length]), Ic), pin.SE3.Identity())
    gain, back_emf = par.motor_k / par.motor_r, par.motor_k**2 / par.motor_r

    def actuation(q, v, u, p, cat):
        return cat([gain * u[0] - back_emf * v[0] - p[0] * v[0]])

    inf = np.inf
    return System(
        name="inverted_pendulum",
        pin_model=model,
        actuation=actuation,
        state_names=("phi", "phid"),
        control_names=("U",),
        param_names=("b",),
        p0=np.array([par.damping]),
        p_min=np.array([0.0]),  # a viscous damping: b >= 0
        u_min=np.array([-par.u_max]),
        u_max=np.array([par.u_max]),
        x_min=np.array([-inf, -inf]),
        x_max=np.array([inf, inf]),
        params=par,
        substep=0.005,
    )
