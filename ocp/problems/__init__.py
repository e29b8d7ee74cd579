"""Problems as data: generic ones for any System, and the built-in tasks with their OCPs and NMPC.

* :mod:`~ocrl.ocp.problems.generic`: :func:`regulation_ocp`, :func:`point_to_point_ocp`
  (terminal equality or set), :func:`tracking_ocp` (a time-varying reference), for any System;

* :mod:`~ocrl.ocp.problems.swingup`: the cart-pendulum swing-up (:data:`SWINGUP`,
  :func:`swingup_ocp`, :func:`solve_swingup`);
* :mod:`~ocrl.ocp.problems.squat`: Leo squatting between two setpoints (:data:`LEO_SQUAT`,
  :func:`squat_ocp`, :func:`squat_nmpc`).
"""

from ocrl.ocp.problems.generic import point_to_point_ocp, regulation_ocp, tracking_ocp
from ocrl.ocp.problems.squat import LEO_SQUAT, LeoSquatTask, rest_pose, squat_nmpc, squat_ocp, squat_system
from ocrl.ocp.problems.swingup import SWINGUP, SwingUpTask, hanging_cost, solve_swingup, swingup_ocp

__all__ = [
    "regulation_ocp",
    "point_to_point_ocp",
    "tracking_ocp",
    "SwingUpTask",
    "SWINGUP",
    "swingup_ocp",
    "solve_swingup",
    "hanging_cost",
    "LeoSquatTask",
    "LEO_SQUAT",
    "squat_system",
    "squat_ocp",
    "squat_nmpc",
    "rest_pose",
]
