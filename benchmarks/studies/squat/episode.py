"""Squat episodes of a controller on a plant, and their measures (the thesis's Ch. 4.5.4).

``L_up`` / ``L_low`` the stage cost summed while reaching the upper / lower setpoint (mean over
the completed reaches), ``squats`` (half a squat per reached setpoint), ``falls``,
``violations`` (centre of mass off the foot, joint limits), and the RMSE of the joint angles
against a reference run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ocrl.learning.envs.leo_squat import SquatEpisode
from ocrl.models.plant import PlantOptions
from ocrl.models.system import System
from ocrl.ocp.controller import REQUIRED_STATS, check_controller
from ocrl.ocp.problems.squat import LEO_SQUAT, LeoSquatTask, squat_system

__all__ = ["THESIS_TABLE_4_1", "SquatResult", "run_squat", "squat_rmse"]


#: Table 4.1 of the thesis (simulation; L x 10, RMSE x 1e4), for the comparison in reports. The
#: thesis's L has its own scale (its NMPC and reward weights are 1000x the printed ones, see
#: :class:`~ocrl.ocp.problems.squat.LeoSquatTask`); ratios between its rows are what compares.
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
