"""Optimal control: problems as data, multiple shooting, IPOPT and SQP, NMPC, LQR, closed loops.

The steps, as in acados' examples:

1. a problem (:class:`OCP`, usually :meth:`OCP.from_system` on an :class:`ocrl.models.System`),
2. a solver (:class:`IpoptSolver` or :class:`SQPSolver` over :class:`MultipleShooting`) or a
   controller (:class:`RealTimeIteration`, :class:`IdealNMPC`, :class:`LQRController`),
3. a closed loop on the numeric plant (:func:`simulate_closed_loop`), optionally with the faults a
   robot's data has (:class:`Fault`: missing, stale and outlying measurements, impulses, parameter jumps).

Every controller follows one protocol (:class:`Controller`: ``reset(x0)``, ``__call__(x, t) ->
u``, ``stats``), so NMPC, LQR, RL policies and compensated controllers run in the same closed loop.
Built-in problems (the cart-pendulum swing-up, Leo squatting) are in :mod:`ocrl.ocp.problems`.
"""

from ocrl.ocp.closed_loop import ClosedLoopResult, periodic_states, r_squared, simulate_closed_loop, task_outcome
from ocrl.ocp.controller import (
    MEASUREMENT_STATUS,
    STANDARD_STATS,
    ConstantController,
    Controller,
    ControllerBase,
    LinearFeedback,
    check_controller,
    wrap_angles,
)
from ocrl.ocp.cost import QuadraticCost, trajectory_cost
from ocrl.ocp.faults import FAULT_KINDS, Fault
from ocrl.ocp.guesses import interpolation_guess, rest_guess, solve_multistart, structured_guesses
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.lqr import LQRController, discretize, dlqr, linearize
from ocrl.ocp.nmpc import IdealNMPC
from ocrl.ocp.plotting import plot_trajectory
from ocrl.ocp.problem import OCP
from ocrl.ocp.qp import QP_BACKENDS, make_qp
from ocrl.ocp.realtime import realtime_priority
from ocrl.ocp.rti import RTI_QP_BACKENDS, RealTimeIteration, RTIStatus
from ocrl.ocp.solution import OCPSolution
from ocrl.ocp.solvers import SOLVERS, make_solver
from ocrl.ocp.sqp import SQPSolver
from ocrl.ocp.transcription import MultipleShooting

__all__ = [
    "OCP",
    "MultipleShooting",
    "IpoptSolver",
    "SQPSolver",
    "OCPSolution",
    "make_solver",
    "SOLVERS",
    "solve_multistart",
    "structured_guesses",
    "rest_guess",
    "interpolation_guess",
    "RealTimeIteration",
    "RTI_QP_BACKENDS",
    "RTIStatus",
    "realtime_priority",
    "IdealNMPC",
    "LQRController",
    "linearize",
    "discretize",
    "dlqr",
    "Controller",
    "ControllerBase",
    "ConstantController",
    "LinearFeedback",
    "check_controller",
    "wrap_angles",
    "simulate_closed_loop",
    "ClosedLoopResult",
    "periodic_states",
    "task_outcome",
    "Fault",
    "FAULT_KINDS",
    "STANDARD_STATS",
    "MEASUREMENT_STATUS",
    "r_squared",
    "QuadraticCost",
    "trajectory_cost",
    "make_qp",
    "QP_BACKENDS",
    "plot_trajectory",
]
