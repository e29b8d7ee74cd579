"""Robot models of ocrl: Pinocchio models with CasADi twins and numeric plants.

A :class:`System` is a robot model as data: its Pinocchio model, the symbolic dynamics
``ode(x, u, p) -> xdot`` (CasADi, built once) that controllers and estimators use, and the numeric
plant ``simulate`` (Pinocchio's ABA, independent of CasADi) whose structural mismatch
(:class:`PlantOptions`: friction, added masses, springs, delay) the controller's model lacks.

>>> from ocrl import models
>>> s = models.get_system("cart_pendulum", mu=0.1)
>>> s.nx, s.nu, s.param_names
(4, 1, ('mu',))
>>> s.ode.name_in(), s.ode.name_out()
(['x', 'u', 'p'], ['xdot'])
"""

from __future__ import annotations

import difflib
from collections.abc import Callable

from ocrl.models.cart_pendulum import CartPendulumParams, build_cart_pendulum
from ocrl.models.check import model_twin_errors, twin_errors
from ocrl.models.heating import MotorHeating
from ocrl.models.inverted_pendulum import InvertedPendulumParams, build_inverted_pendulum
from ocrl.models.leo_squat import LeoSquatParams, build_leo_squat
from ocrl.models.leo_walk import LeoWalkParams, build_leo_walk
from ocrl.models.plant import PlantOptions
from ocrl.models.rbd import SymbolicRigidBody, UnsupportedJointError
from ocrl.models.residual import FitReport, MLPResidual
from ocrl.models.residual_system import ResidualSystem, residual_targets
from ocrl.models.robots import list_example_robots, load_example_robot
from ocrl.models.system import System, rk4_steps
from ocrl.models.urdf_system import URDF_PARAMETERS, from_urdf

__all__ = [
    "System",
    "MLPResidual",
    "ResidualSystem",
    "FitReport",
    "residual_targets",
    "from_urdf",
    "URDF_PARAMETERS",
    "PlantOptions",
    "SymbolicRigidBody",
    "UnsupportedJointError",
    "get_system",
    "list_systems",
    "CartPendulumParams",
    "InvertedPendulumParams",
    "LeoSquatParams",
    "LeoWalkParams",
    "MotorHeating",
    "load_example_robot",
    "list_example_robots",
    "twin_errors",
    "model_twin_errors",
    "rk4_steps",
]

_REGISTRY: dict[str, tuple[Callable[..., System], type]] = {
    "cart_pendulum": (build_cart_pendulum, CartPendulumParams),
    "inverted_pendulum": (build_inverted_pendulum, InvertedPendulumParams),
    "leo_squat": (build_leo_squat, LeoSquatParams),
    "leo_walk": (build_leo_walk, LeoWalkParams),
}


def list_systems() -> list[str]:
    """Names accepted by :func:`get_system`."""
    return sorted(_REGISTRY)


def get_system(name: str, **params) -> System:
    """Build a system by name.

    Parameters
    ----------
    name : {"cart_pendulum", "inverted_pendulum", "leo_squat", "leo_walk"}
        The system.
    **params
        Overrides of the system's parameter dataclass, e.g. ``mu=0.1`` for the cart-pendulum
        (see :class:`CartPendulumParams`, :class:`InvertedPendulumParams`, :class:`LeoSquatParams`,
        :class:`LeoWalkParams`).

    Returns
    -------
    System

    Raises
    ------
    ValueError
        For an unknown system name or parameter.
    """
    if name not in _REGISTRY:
        close = difflib.get_close_matches(str(name), _REGISTRY, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown system {name!r}{hint} Known systems: {list_systems()}")
    builder, ptype = _REGISTRY[name]
    fields = set(ptype.__dataclass_fields__)
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for system {name!r}; known: {sorted(fields)}")
    return builder(**params)
