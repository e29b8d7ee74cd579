"""Built-in problems as data: the tasks, their OCPs and NMPC controllers.

* :mod:`~ocrl.ocp.problems.swingup`: the cart-pendulum swing-up (:data:`SWINGUP`,
  :func:`swingup_ocp`, :func:`solve_swingup`);
* :mod:`~ocrl.ocp.problems.squat`: Leo squatting between two setpoints (:data:`LEO_SQUAT`,
  :func:`squat_ocp`, :func:`squat_nmpc`).
"""

from ocrl.ocp.problems.squat import LEO_SQUAT, LeoSquatTask, rest_pose, squat_nmpc, squat_ocp, squat_system
from ocrl.ocp.problems.swingup import SWINGUP, SwingUpTask, hanging_cost, solve_swingup, swingup_ocp

__all__ = [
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
