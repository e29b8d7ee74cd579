"""Cart-pendulum of the thesis's Chapter 3 and Appendix A.2.

State ``x = [s, phi, sd, phid]`` with ``phi = 0`` upright and ``phi > 0`` tilting the
pendulum towards ``+s``; control ``u = [F]``, the horizontal force on the cart. The
pendulum joint has the viscous friction torque ``-kappa * mu * phid`` with ``mu`` the
model parameter ``p = [mu]`` (ideal model: ``mu = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ocrl.models.system import System

__all__ = ["CartPendulumParams", "build_cart_pendulum", "closed_form_ode"]


@dataclass(frozen=True)
class CartPendulumParams:
    """Physical parameters (thesis App. A.2: cart 10 kg, point mass 1 kg on a 0.5 m massless rod)."""

    m_cart: float = 10.0
    m_pend: float = 1.0
    length: float = 0.5
    g: float = 9.81
    kappa: float = 1.0
    mu: float = 0.0
    s_max: float = 2.4
    f_max: float = 150.0


def _pin_model(par: CartPendulumParams) -> pin.Model:
    model = pin.Model()
    model.name = "cart_pendulum"
    model.gravity = pin.Motion(np.array([0, 0, -par.g]), np.zeros(3))
    j_cart = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "cart")
    # The cart's rotational inertia never matters (it only translates); keep it tiny but positive.
    model.appendBodyToJoint(j_cart, pin.Inertia(par.m_cart, np.zeros(3), 1e-3 * np.eye(3)), pin.SE3.Identity())
    j_pend = model.addJoint(j_cart, pin.JointModelRY(), pin.SE3.Identity(), "pendulum")
    # Point mass on a massless rod: zero rotational inertia about its centre of mass.
    model.appendBodyToJoint(
        j_pend, pin.Inertia(par.m_pend, np.array([0, 0, par.length]), np.zeros((3, 3))), pin.SE3.Identity()
    )
    model.addBodyFrame("cart_body", j_cart, pin.SE3.Identity(), 0)
    model.addFrame(
        pin.Frame("tip", j_pend, 0, pin.SE3(np.eye(3), np.array([0, 0, par.length])), pin.FrameType.OP_FRAME)
    )
    model.lowerPositionLimit = np.array([-par.s_max, -np.inf])
    model.upperPositionLimit = np.array([par.s_max, np.inf])
    return model


def build_cart_pendulum(**kwargs) -> System:
    """Build the cart-pendulum ``System``; keyword arguments override :class:`CartPendulumParams`."""
    par = CartPendulumParams(**kwargs)
    kappa = par.kappa

    def actuation(q, v, u, p, cat):
        return cat([u[0], -kappa * p[0] * v[1]])

    inf = np.inf
    return System(
        name="cart_pendulum",
        pin_model=_pin_model(par),
        actuation=actuation,
        state_names=("s", "phi", "sd", "phid"),
        control_names=("F",),
        param_names=("mu",),
        p0=np.array([par.mu]),
        p_min=np.array([0.0]),  # a friction coefficient: mu >= 0
        u_min=np.array([-par.f_max]),
        u_max=np.array([par.f_max]),
        x_min=np.array([-par.s_max, -inf, -inf, -inf]),
        x_max=np.array([par.s_max, inf, inf, inf]),
        params=par,
        substep=0.005,
    )


def closed_form_ode(x, u, mu, par: CartPendulumParams = CartPendulumParams()) -> np.ndarray:
    """Textbook (Lagrangian) equations of the cart-pendulum, for checking the rigid-body path.

    With ``M = m_cart``, ``m = m_pend``::

        (M + m) sdd + m l cos(phi) phidd - m l sin(phi) phid^2 = F
        m l cos(phi) sdd + m l^2 phidd - m g l sin(phi)        = -kappa mu phid
    """
    s, phi, sd, phid = np.asarray(x, float)
    F = float(np.asarray(u, float).reshape(-1)[0])
    M, m, l, g = par.m_cart, par.m_pend, par.length, par.g
    H = np.array([[M + m, m * l * np.cos(phi)], [m * l * np.cos(phi), m * l**2]])
    rhs = np.array([F + m * l * np.sin(phi) * phid**2, m * g * l * np.sin(phi) - par.kappa * mu * phid])
    sdd, phidd = np.linalg.solve(H, rhs)
    return np.array([sd, phid, sdd, phidd])
