"""Initial guesses and the multistart that makes default solves find the best known optimum.

Swing-up OCPs have poor local optima ("barely move", or swinging the wrong way). The
strategy here is deliberately simple and reported: a few *structured* guesses are solved,
and the best converged one wins:

* ``rest``: stay at ``x0`` with zero control (finds the "barely move" optimum cheaply);
* ``interp_F``: the states move on a straight line from ``x0`` to the cost's reference state
  ``x_ref``, reached after the fraction ``F`` of the horizon and held there; rates are the
  finite differences of the positions, controls zero.

For the cart-pendulum this is "the pendulum turns from pi to 0 in T/2 or T". A scan over
mu in {0, 0.05, ..., 0.2} and T in {3, 5} s (fractions 1/4, 1/2, 3/4, 1) found the best optimum
every time within {rest, 1/2, 1}; 1/4 never won alone and cost up to 400 iterations. Every
candidate is solved to the full tolerance (screening with a loose tolerance saved only a few
per cent of the iterations, since interior-point iterations converge fast at the end).
"""

from __future__ import annotations

import numpy as np

from ocrl.ocp.solution import OCPSolution
from ocrl.ocp.transcription import MultipleShooting

__all__ = ["rest_guess", "interpolation_guess", "structured_guesses", "solve_multistart"]

DEFAULT_FRACTIONS = (0.5, 1.0)


def rest_guess(ms: MultipleShooting, x0=None) -> tuple[np.ndarray, np.ndarray]:
    """Hold ``x0`` with zero control."""
    x0 = ms.check_x0(x0)
    return np.tile(x0, (ms.N + 1, 1)), np.zeros((ms.N, ms.nu))


def interpolation_guess(ms: MultipleShooting, fraction: float, x0=None, x_goal=None) -> tuple[np.ndarray, np.ndarray]:
    """Straight line from ``x0`` to ``x_goal`` (default: the cost's ``x_ref``) over ``fraction`` of the horizon.

    Requires the state to be ``[q, v]`` with ``v = dq/dt`` (as every :class:`ocrl.models.System`); the
    rates of the guess are the finite differences of the interpolated positions.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    x0 = ms.check_x0(x0)
    ocp = ms.ocp
    if x_goal is None:
        x_goal = ocp.cost.x_ref if ocp.cost is not None else np.zeros(ms.nx)
    x_goal = np.clip(np.asarray(x_goal, float), ocp.x_min, ocp.x_max)
    s = np.clip(ms.t / (fraction * ocp.horizon), 0.0, 1.0)[:, None]
    x = x0 + s * (x_goal - x0)
    nq = ms.nx // 2
    if 2 * nq == ms.nx:
        x[:, nq:] = np.gradient(x[:, :nq], ocp.dt, axis=0)
    x = np.clip(x, ocp.x_min, ocp.x_max)
    return x, np.zeros((ms.N, ms.nu))


def structured_guesses(ms: MultipleShooting, x0=None, fractions=DEFAULT_FRACTIONS) -> dict[str, tuple]:
    """The default candidate set: ``rest`` and ``interp_F`` for each fraction ``F``."""
    out = {"rest": rest_guess(ms, x0)}
    for f in fractions:
        out[f"interp_{f:g}"] = interpolation_guess(ms, f, x0)
    return out


def solve_multistart(
    solver,
    x0=None,
    p=None,
    guesses: dict[str, tuple] | None = None,
    t0: float = 0.0,
) -> OCPSolution:
    """Solve from every guess and keep the best converged solution.

    Parameters
    ----------
    solver : IpoptSolver or SQPSolver
        Any solver with ``solve(x0, p, guess)``.
    guesses : dict name -> (x, u), optional
        Candidates; default :func:`structured_guesses`.
    t0 : float
        Time of the first node (for a time-varying reference).

    Returns
    -------
    OCPSolution
        The winner; ``info["multistart"]`` lists every candidate's cost, status and iterations,
        ``info["guess"]`` names the winner; time and iterations are the totals over candidates.
    """
    ms = solver.ms
    guesses = guesses or structured_guesses(ms, x0)
    candidates, report = {}, {}
    for name, g in guesses.items():
        sol = solver.solve(x0, p, guess=g, t0=t0) if t0 else solver.solve(x0, p, guess=g)
        candidates[name] = sol
        report[name] = {"cost": sol.cost, "status": sol.status, "success": sol.success, "iterations": sol.iterations}
    ok = {k: s for k, s in candidates.items() if s.success and np.isfinite(s.cost)}
    pool = ok or candidates
    best_name = min(pool, key=lambda k: pool[k].cost)
    best = candidates[best_name]
    total_time = sum(s.solve_time_s for s in candidates.values())
    total_iter = sum(s.iterations for s in candidates.values())
    best.solve_time_s = total_time
    best.iterations = total_iter
    best.info.update({"guess": best_name, "multistart": report, "strategy": "structured guesses"})
    return best
