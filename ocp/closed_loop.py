"""Closed-loop simulation of a controller on a system's numeric plant, and trajectory similarity.

>>> import numpy as np, models
>>> from ocrl.ocp.closed_loop import simulate_closed_loop
>>> from ocrl.ocp.controller import ConstantController
>>> cart = models.get_system("cart_pendulum")
>>> res = simulate_closed_loop(cart, ConstantController([0.0]), [0, np.pi, 0, 0], duration=0.5, dt=0.05)
>>> res.x.shape, res.u.shape, res.failures
((11, 4), (10, 1), 0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from ocrl.io import jsonable
from ocrl.models.plant import PlantOptions
from ocrl.models.system import System
from ocrl.ocp.controller import REQUIRED_STATS, check_controller
from ocrl.ocp.cost import QuadraticCost, trajectory_cost
from ocrl.ocp.problem import reference_values

__all__ = ["ClosedLoopResult", "simulate_closed_loop", "r_squared"]


@dataclass
class ClosedLoopResult:
    """A closed-loop run.

    Attributes
    ----------
    t : numpy.ndarray, shape (K + 1,)
        Sample times ``k dt``.
    x : numpy.ndarray, shape (K + 1, nx)
        True plant states ``x_0 .. x_K``.
    u : numpy.ndarray, shape (K, nu)
        Controls applied to the plant (after replacing non-finite ones).
    y : numpy.ndarray, shape (K, nx)
        Measurements given to the controller (``x + noise``).
    stats : list of dict
        The controller's ``stats`` after each of the ``K`` calls (copies, as reported).
    failures : int
        Number of steps whose ``stats["success"]`` was false or whose control was non-finite.
    failed_steps : list of int
        Their indices ``k``.
    nonfinite_controls : int
        Steps whose control had NaN/inf (replaced by the previous control, zeros at ``k = 0``).
    violations : dict
        State-bound violations over ``x_0 .. x_K``: ``per_state`` (name -> number of samples outside
        ``[x_min, x_max]``), ``total`` (sum over states), ``samples`` (samples with any violation),
        ``max`` (largest distance outside a bound, 0 if none), and ``controls`` (name -> number of
        applied controls outside ``[u_min, u_max]``; the plant does not clip).
    cost : float or None
        :func:`~ocrl.ocp.cost.trajectory_cost` of the run when a cost was given.
    timing : dict
        Per phase key ``*_ms`` found in the stats (wall time; ``*_cpu_ms`` the process's CPU time):
        ``{"median", "p95", "max"}`` in milliseconds.
    deadline_misses : int
        Steps whose controller reported ``stats["deadline_miss"]`` (a feedback stopped at its
        deadline; also counted in ``failures``).
    restorations : int
        Failed steps after which the controller restored its plan by the model's rollout
        (``stats["restored"]``, see :class:`~ocrl.ocp.rti.RealTimeIteration`'s ``on_failure``).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    stats: list[dict[str, Any]]
    failures: int
    failed_steps: list[int]
    nonfinite_controls: int
    violations: dict[str, Any]
    cost: float | None
    timing: dict[str, dict[str, float]]
    meta: dict[str, Any] = field(default_factory=dict)
    deadline_misses: int = 0
    restorations: int = 0

    def to_dict(self, include_stats: bool = False) -> dict[str, Any]:
        """JSON-ready dict with keys ``t, x, u, cost, violations, failures, failed_steps,
        nonfinite_controls, deadline_misses, restorations, timing, meta`` (and ``stats`` when ``include_stats``)."""
        out = {
            "t": self.t,
            "x": self.x,
            "u": self.u,
            "cost": self.cost,
            "violations": self.violations,
            "failures": self.failures,
            "failed_steps": self.failed_steps,
            "nonfinite_controls": self.nonfinite_controls,
            "deadline_misses": self.deadline_misses,
            "restorations": self.restorations,
            "timing": self.timing,
            "meta": self.meta,
        }
        if include_stats:
            out["stats"] = self.stats
        return jsonable(out)


def _positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from exc
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return value


def _noise_std(noise_std, nx: int) -> np.ndarray:
    arr = np.asarray(noise_std, dtype=float)
    if arr.ndim == 0:
        arr = np.full(nx, float(arr))
    if arr.shape != (nx,):
        raise ValueError(f"noise_std must be a number or have shape ({nx},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"noise_std must be finite and >= 0, got {arr}")
    return arr


def _violations(system: System, x: np.ndarray, u: np.ndarray) -> dict[str, Any]:
    below = np.clip(system.x_min - x, 0.0, None)
    above = np.clip(x - system.x_max, 0.0, None)
    amount = np.maximum(below, above)
    outside = amount > 0
    u_out = (u < system.u_min) | (u > system.u_max)
    return {
        "per_state": {name: int(n) for name, n in zip(system.state_names, outside.sum(axis=0), strict=True)},
        "total": int(outside.sum()),
        "samples": int(outside.any(axis=1).sum()),
        "max": float(amount.max()) if amount.size else 0.0,
        "controls": {name: int(n) for name, n in zip(system.control_names, u_out.sum(axis=0), strict=True)},
    }


def _timing(stats: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    keys = sorted({k for s in stats for k in s if isinstance(k, str) and k.endswith("_ms")})
    out = {}
    for key in keys:
        vals = np.array([float(s[key]) for s in stats if key in s and s[key] is not None], dtype=float)
        vals = vals[np.isfinite(vals)]
        if vals.size:
            out[key] = {
                "median": float(np.median(vals)),
                "p95": float(np.percentile(vals, 95)),
                "max": float(vals.max()),
            }
    return out


def simulate_closed_loop(
    system: System,
    controller,
    x0,
    duration: float,
    dt: float,
    *,
    p_true=None,
    plant_options: PlantOptions | None = None,
    noise_std=0.0,
    seed: int = 0,
    cost: QuadraticCost | None = None,
    gamma: float = 1.0,
    reference=None,
    progress: bool = False,
) -> ClosedLoopResult:
    """Run ``controller`` on the plant ``system.simulate`` for ``duration`` seconds at sampling time ``dt``.

    Each step ``k = 0 .. K-1`` (``K = floor(duration / dt)``, with a 1e-9 tolerance): measure
    ``y_k = x_k + N(0, diag(noise_std^2))``, ask ``u_k = controller(y_k, k dt)``, then
    ``x_{k+1} = system.simulate(x_k, u_k, dt, p=p_true, options=plant_options, u_prev=u_{k-1})``
    (``u_{-1} = u_0``). ``controller.reset(x0)`` is called first.

    A non-finite control is a failure: it is replaced by the previous applied control (zeros at
    ``k = 0``) and counted, as is every step whose ``stats["success"]`` is false.

    Parameters
    ----------
    system : System
    controller : Controller
        Follows :class:`ocrl.ocp.controller.Controller`.
    x0 : array_like, shape (nx,)
        Initial plant state.
    duration : float
        Length of the run (s), positive.
    dt : float
        Sampling time (s), positive.
    p_true : array_like, shape (np,), optional
        Plant parameters (``system.p0`` by default).
    plant_options : PlantOptions, optional
        Structural plant differences (friction, masses, delay, integrator).
    noise_std : float or array_like, shape (nx,)
        Standard deviation of the additive Gaussian measurement noise.
    seed : int
        Seed of the ``numpy.random.Generator`` of the noise.
    cost : QuadraticCost, optional
        Stage cost for the trajectory cost (3.6) of the run.
    gamma : float
        Discount per sample of the trajectory cost.
    reference : callable, optional
        A time-varying reference ``t -> r`` (as :attr:`ocrl.ocp.OCP.reference`) the cost is scored
        against, e.g. ``ocp.reference``.
    progress : bool
        Show a ``tqdm`` progress bar.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    TypeError
        If ``controller`` does not follow the protocol, or its ``stats`` lack ``status``, ``success``
        or ``iterations``.
    ValueError
        For a bad ``x0`` (shape, NaN), non-positive ``dt``/``duration``, ``duration < dt``, bad
        ``noise_std``, or a control of the wrong shape.
    """
    check_controller(controller)
    x0 = system.check_state(x0)
    dt = _positive("dt", dt)
    duration = _positive("duration", duration)
    n_steps = int(math.floor(duration / dt + 1e-9))
    if n_steps < 1:
        raise ValueError(f"duration ({duration}) must be at least one sampling time dt ({dt})")
    p_true = system.check_params(p_true)
    sigma = _noise_std(noise_std, system.nx)
    if not math.isfinite(gamma) or gamma <= 0:
        raise ValueError(f"gamma must be a positive number, got {gamma!r}")
    rng = np.random.default_rng(seed)

    nx, nu = system.nx, system.nu
    t = np.arange(n_steps + 1) * dt
    x = np.empty((n_steps + 1, nx))
    u = np.empty((n_steps, nu))
    y = np.empty((n_steps, nx))
    x[0] = x0
    stats: list[dict[str, Any]] = []
    failed: list[int] = []
    nonfinite = 0
    u_prev: np.ndarray | None = None

    controller.reset(x0.copy())
    for k in tqdm(range(n_steps), disable=not progress, desc=f"closed loop {system.name}", leave=False):
        noise = rng.standard_normal(nx) * sigma if np.any(sigma > 0) else np.zeros(nx)
        y[k] = x[k] + noise
        uk = np.asarray(controller(y[k].copy(), float(t[k])), dtype=float)
        if uk.ndim == 0 and nu == 1:
            uk = uk.reshape(1)
        if uk.shape != (nu,):
            raise ValueError(
                f"{type(controller).__name__} returned a control of shape {uk.shape} at step {k}, expected ({nu},)"
            )
        st = controller.stats
        if not isinstance(st, dict):
            raise TypeError(f"{type(controller).__name__}.stats must be a dict, got {type(st).__name__}")
        missing = [key for key in REQUIRED_STATS if key not in st]
        if missing:
            raise TypeError(f"{type(controller).__name__}.stats lacks the required key(s) {missing} at step {k}")
        st = dict(st)
        stats.append(st)
        bad = not bool(st["success"])
        if not np.all(np.isfinite(uk)):
            nonfinite += 1
            bad = True
            uk = u_prev.copy() if u_prev is not None else np.zeros(nu)
        if bad:
            failed.append(k)
        u[k] = uk
        try:
            x[k + 1] = system.simulate(
                x[k], uk, dt, p=p_true, options=plant_options, u_prev=uk if u_prev is None else u_prev
            )
        except (FloatingPointError, RuntimeError, ValueError) as exc:
            exc.add_note(f"closed loop: plant step {k} (t = {t[k]:.4g} s) with u = {uk.tolist()}")
            raise
        u_prev = uk

    refs = {}
    if cost is not None and reference is not None:
        xr, ur = reference_values(reference, t, cost.nx, cost.nu, cost.u_ref)
        refs = {"x_ref": xr, "u_ref": ur[:-1]}
    value = None if cost is None else trajectory_cost(x, u, cost, gamma, dt, **refs)
    return ClosedLoopResult(
        t=t,
        x=x,
        u=u,
        y=y,
        stats=stats,
        failures=len(failed),
        failed_steps=failed,
        nonfinite_controls=nonfinite,
        deadline_misses=sum(1 for st in stats if st.get("deadline_miss")),
        restorations=sum(1 for st in stats if st.get("restored")),
        violations=_violations(system, x, u),
        cost=value,
        timing=_timing(stats),
        meta={
            "system": system.name,
            "controller": type(controller).__name__,
            "dt": dt,
            "duration": duration,
            "steps": n_steps,
            "noise_std": sigma.tolist(),
            "seed": seed,
            "gamma": gamma,
            "p_true": p_true.tolist(),
        },
    )


def r_squared(traj, ref) -> np.ndarray | float:
    """Similarity of a trajectory to a reference (SPEC: a method's trajectory vs. the OC one).

    Per column ``R^2 = 1 - sum((traj - ref)^2) / sum((traj - mean(traj))^2)``, following the SPEC
    formula literally: the mean in the denominator is that of ``traj`` (the method's trajectory),
    not of ``ref`` as in the usual coefficient of determination. A constant ``traj`` column gives
    1.0 if it equals ``ref`` and ``-inf`` otherwise.

    Parameters
    ----------
    traj : array_like, shape (K,) or (K, n)
        The method's trajectory ``zeta`` (e.g. columns ``s, phi, sd, phid, F``).
    ref : array_like, same shape
        The reference ``zeta_OC``.

    Returns
    -------
    float or numpy.ndarray, shape (n,)
        A float for 1-D inputs, one value per column otherwise.
    """
    traj_a = np.asarray(traj, dtype=float)
    ref_a = np.asarray(ref, dtype=float)
    if traj_a.shape != ref_a.shape:
        raise ValueError(f"traj and ref must have the same shape, got {traj_a.shape} and {ref_a.shape}")
    if traj_a.ndim not in (1, 2) or traj_a.shape[0] < 1:
        raise ValueError(f"traj must be a non-empty (K,) or (K, n) array, got shape {traj_a.shape}")
    if not (np.all(np.isfinite(traj_a)) and np.all(np.isfinite(ref_a))):
        raise ValueError("traj and ref must be finite")
    one_d = traj_a.ndim == 1
    t2 = traj_a.reshape(len(traj_a), -1)
    r2 = ref_a.reshape(len(ref_a), -1)
    num = np.sum((t2 - r2) ** 2, axis=0)
    den = np.sum((t2 - t2.mean(axis=0)) ** 2, axis=0)
    out = np.empty(t2.shape[1])
    zero = den == 0
    out[~zero] = 1.0 - num[~zero] / den[~zero]
    out[zero] = np.where(num[zero] == 0, 1.0, -np.inf)
    return float(out[0]) if one_d else out
