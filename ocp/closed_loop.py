"""Closed-loop simulation of a controller on a system's numeric plant, and trajectory similarity.

>>> import numpy as np
>>> from ocrl import models
>>> from ocrl.ocp.closed_loop import simulate_closed_loop
>>> from ocrl.ocp.controller import ConstantController
>>> cart = models.get_system("cart_pendulum")
>>> res = simulate_closed_loop(cart, ConstantController([0.0]), [0, np.pi, 0, 0], duration=0.5, dt=0.05)
>>> res.x.shape, res.u.shape, res.failures
((11, 4), (10, 1), 0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from tqdm import tqdm

from ocrl.io import jsonable
from ocrl.models.plant import PlantOptions
from ocrl.models.system import System
from ocrl.ocp.controller import REQUIRED_STATS, check_controller, wrap_angles
from ocrl.ocp.cost import QuadraticCost, trajectory_cost
from ocrl.ocp.faults import Fault, FaultSchedule
from ocrl.ocp.problem import OCP, as_vector, reference_values

__all__ = ["ClosedLoopResult", "simulate_closed_loop", "r_squared", "periodic_states", "task_outcome"]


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
        The plant's limits (the System's bounds) over ``x_0 .. x_K``: ``per_state`` (name -> number of
        samples outside ``[x_min, x_max]``), ``total`` (sum over states), ``samples`` (samples with
        any violation), ``max`` (largest distance outside a bound, 0 if none), and ``controls``
        (name -> number of applied controls outside ``[u_min, u_max]``; the plant does not clip).
        ``violations["ocp"]``: the same against the *controller's* problem (its
        :class:`~ocrl.ocp.OCP` state bounds and path constraints ``g(x_k, u_k) >= 0``, the
        constraints it was asked to keep; ``None`` when the controller has no ``ocp``):
        ``per_state``, ``samples``, ``max`` (state bounds), ``path_samples``, ``path_max`` (the
        largest ``-g``), ``controls`` and ``any_samples`` (samples violating either), all with a
        tolerance of 1e-6.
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
    outcome : dict or None
        Whether the task was achieved, whatever the solver said (``None`` without a target):
        ``target`` (the state at the end it was scored against), ``final_error`` (the 2-norm of
        ``x_K - target``, angles of :func:`periodic_states` wrapped into ``(-pi, pi]``),
        ``final_errors`` (per state), ``max_error_last`` (the largest 2-norm error over the last
        ``settle_window`` seconds), ``settle_tol``, ``settle_window`` and ``settled`` (every state
        within ``settle_tol`` of the target over that window).
    measurements : dict
        ``injected`` (fault kind -> faulty samples handed to the controller, see
        :mod:`ocrl.ocp.faults`) and ``reported`` (``stats["measurement"]`` value -> samples, for the
        values other than ``"ok"``: how the controller took them).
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
    outcome: dict[str, Any] | None = None
    measurements: dict[str, Any] = field(default_factory=dict)

    @property
    def settled(self) -> bool | None:
        """``outcome["settled"]`` (None without a target)."""
        return None if self.outcome is None else bool(self.outcome["settled"])

    def to_dict(self, include_stats: bool = False) -> dict[str, Any]:
        """JSON-ready dict with keys ``t, x, u, cost, violations, failures, failed_steps,
        nonfinite_controls, deadline_misses, restorations, outcome, measurements, timing, meta`` (and
        ``stats`` when ``include_stats``)."""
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
            "outcome": self.outcome,
            "measurements": self.measurements,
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


def _plant_params(system: System, p, what: str) -> np.ndarray:
    """Plant parameters, checked against the bounds the System declares (a negative friction or
    mass is not a plant)."""
    p = system.check_params(p)
    bad = np.nonzero((p < system.p_min) | (p > system.p_max))[0]
    if bad.size:
        names = [system.param_names[i] for i in bad]
        raise ValueError(f"{what}: {names} = {p[bad].tolist()} outside the bounds {system.name} declares "
                         f"[{system.p_min[bad].tolist()}, {system.p_max[bad].tolist()}]")
    return p


def _per_state(name: str, value, nx: int) -> np.ndarray:
    """A number or one per state, finite and >= 0."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(nx, float(arr))
    if arr.shape != (nx,):
        raise ValueError(f"{name} must be a number or have shape ({nx},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {arr}")
    return arr


def _bound_violations(x: np.ndarray, u: np.ndarray, x_min, x_max, u_min, u_max, state_names, control_names,
                      tol: float = 0.0) -> tuple[dict[str, Any], np.ndarray]:
    """Samples of ``x`` outside ``[x_min, x_max]`` and controls outside ``[u_min, u_max]`` by more
    than ``tol``: the counts, and which samples violate a state bound."""
    amount = np.maximum(np.clip(x_min - x, 0.0, None), np.clip(x - x_max, 0.0, None))
    outside = amount > tol
    u_out = (u < u_min - tol) | (u > u_max + tol)
    counts = {
        "per_state": {name: int(n) for name, n in zip(state_names, outside.sum(axis=0), strict=True)},
        "total": int(outside.sum()),
        "samples": int(outside.any(axis=1).sum()),
        "max": float(amount.max()) if amount.size else 0.0,
        "controls": {name: int(n) for name, n in zip(control_names, u_out.sum(axis=0), strict=True)},
    }
    return counts, outside.any(axis=1)


def _violations(system: System, x: np.ndarray, u: np.ndarray) -> dict[str, Any]:
    return _bound_violations(x, u, system.x_min, system.x_max, system.u_min, system.u_max, system.state_names,
                             system.control_names)[0]


def periodic_states(system: System) -> tuple[int, ...]:
    """Indices of the state entries that are angles without position limits (the ``q`` of a
    revolute joint whose bounds are infinite): their errors are wrapped into ``(-pi, pi]``."""
    out = []
    for j in list(system.pin_model.joints)[1:]:
        if j.nq == 1 and j.shortname().startswith("JointModelR"):  # revolute, one angle
            i = int(j.idx_q)
            if not (np.isfinite(system.x_min[i]) or np.isfinite(system.x_max[i])):
                out.append(i)
    return tuple(out)


def _controller_ocp(controller) -> OCP | None:
    """The problem the controller was asked to solve (``controller.ocp``: RTI, iNMPC, and the
    wrappers that expose their inner controller's), or None."""
    ocp = getattr(controller, "ocp", None)
    return ocp if isinstance(ocp, OCP) else None


def _ocp_violations(ocp: OCP, x: np.ndarray, u: np.ndarray, tol: float = 1e-6) -> dict[str, Any]:
    """Violations of the controller's own bounds and path constraints along the run."""
    names = ocp.state_names or tuple(str(i) for i in range(ocp.nx))
    cnames = ocp.control_names or tuple(str(i) for i in range(ocp.nu))
    out, any_sample = _bound_violations(x, u, ocp.x_min, ocp.x_max, ocp.u_min, ocp.u_max, names, cnames, tol)
    path_samples, path_max = 0, 0.0
    if ocp.path_constraints is not None and len(u):
        xs, us = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu)
        g = ca.Function("g", [xs, us], [as_vector(ocp.path_constraints(xs, us), "path_constraints(x, u)")])
        G = np.asarray(g.map(len(u))(x[:-1].T, u.T)).T  # (K, ng)
        short = np.clip(-G, 0.0, None).max(axis=1)
        bad = short > tol
        path_samples, path_max = int(bad.sum()), float(short.max(initial=0.0))
        any_sample[:-1] |= bad
    return {**out, "path_samples": path_samples, "path_max": path_max, "any_samples": int(any_sample.sum())}


def _target_values(target, t: np.ndarray, nx: int) -> np.ndarray:
    """The target state at each time ``t`` (a fixed state or a reference ``t -> r``)."""
    if callable(target):
        r = np.asarray(target(t), float)
        if r.ndim == 1 and nx == 1:
            r = r.reshape(-1, 1)
        if r.ndim != 2 or r.shape[0] != t.size or r.shape[1] < nx:
            raise ValueError(f"target(t) for {t.size} times must return shape ({t.size}, {nx}), got {r.shape}")
        return r[:, :nx]
    arr = np.asarray(target, float).reshape(-1)
    if arr.shape != (nx,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"target must be a finite state of {nx} entries or a callable t -> state, got {target!r}")
    return np.tile(arr, (t.size, 1))


def task_outcome(x, t, target, *, wrap: Sequence[int] = (), settle_tol=0.1, settle_window: float = 1.0
                 ) -> dict[str, Any]:
    """Whether a trajectory achieved its task: how far it ends from the target and whether it stayed
    there over its last ``settle_window`` seconds (what :attr:`ClosedLoopResult.outcome` holds; also
    for stored or planned trajectories, e.g. an OC solution's).

    Parameters
    ----------
    x : array_like, shape (K + 1, nx)
        The states.
    t : array_like, shape (K + 1,), or float
        Their times, or the sampling time.
    target : array_like, shape (nx,), or callable
        The target state, or ``t -> state`` for an array of times (a reference).
    wrap : sequence of int
        Angle entries whose errors are wrapped into ``(-pi, pi]``.
    settle_tol : float or array_like, shape (nx,)
        Largest error of each state over the last ``settle_window`` seconds for ``settled``.
    settle_window : float
        Length (s) of the final stretch looked at.

    Returns
    -------
    dict
        ``target`` (at the end), ``final_error`` (2-norm), ``final_errors`` (per state, absolute),
        ``max_error_last`` (largest 2-norm error over the window), ``settle_tol``, ``settle_window``,
        ``settled``.
    """
    x = np.asarray(x, float)
    if x.ndim != 2 or len(x) < 1:
        raise ValueError(f"x must be a (K + 1, nx) array of states, got shape {x.shape}")
    nx = x.shape[1]
    t = np.arange(len(x)) * float(t) if np.ndim(t) == 0 else np.asarray(t, float)
    if t.shape != (len(x),):
        raise ValueError(f"t must give one time per state ({len(x)}), got shape {t.shape}")
    tol = _per_state("settle_tol", settle_tol, nx)
    if np.any(tol <= 0):
        raise ValueError(f"settle_tol must be positive, got {settle_tol!r}")
    settle_window = _positive("settle_window", settle_window)
    ref = _target_values(target, t, nx)
    err = np.array([wrap_angles(xi - ri, tuple(wrap)) for xi, ri in zip(x, ref, strict=True)])
    dist = np.linalg.norm(err, axis=1)
    last = t >= t[-1] - settle_window - 1e-9
    return {
        "target": ref[-1].tolist(),
        "final_error": float(dist[-1]),
        "final_errors": np.abs(err[-1]).tolist(),
        "max_error_last": float(dist[last].max()),
        "settle_tol": tol.tolist() if np.ptp(tol) else float(tol[0]),
        "settle_window": float(settle_window),
        "settled": bool(np.all(np.abs(err[last]) <= tol)),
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
    faults: Sequence[Fault] | None = None,
    target=None,
    settle_tol=0.1,
    settle_window: float = 1.0,
    wrap: Sequence[int] | None = None,
    constraints: OCP | None = None,
    progress: bool = False,
) -> ClosedLoopResult:
    """Run ``controller`` on the plant ``system.simulate`` for ``duration`` seconds at sampling time ``dt``.

    Each step ``k = 0 .. K-1`` (``K = floor(duration / dt)``, with a 1e-9 tolerance): measure
    ``y_k = x_k + N(0, diag(noise_std^2))`` (then apply the measurement ``faults`` of that sample),
    ask ``u_k = controller(y_k, k dt)``, then ``x_{k+1} = system.simulate(x_k, u_k, dt, p=p_true,
    options=plant_options, u_prev=u_{k-1})`` (``u_{-1} = u_0``). ``controller.reset(x0)`` is
    called first.

    A non-finite control is a failure: it is replaced by the previous applied control (zeros at
    ``k = 0``) and counted, as is every step whose ``stats["success"]`` is false. Faulty
    measurements (NaN/inf entries, stale or outlying values) are handed to the controller as they
    are: it reports in ``stats["measurement"]`` what it made of them (see
    :data:`ocrl.ocp.controller.MEASUREMENT_STATUS`), and :attr:`ClosedLoopResult.measurements`
    counts both. The task's outcome (distance to the target at the end and over the last
    ``settle_window`` seconds) and the violations of the controller's own constraints are
    reported besides the solver's status: a run whose every step was ``solved`` may still miss
    its goal.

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
    faults : sequence of Fault, optional
        Measurement faults, state impulses and plant parameter jumps (:mod:`ocrl.ocp.faults`).
    target : array_like or callable, optional
        The state the task should end in (or ``t -> state``) for :attr:`ClosedLoopResult.outcome`;
        default: ``reference`` when given, else ``cost.x_ref``; no outcome without any of them.
    settle_tol : float or array_like, shape (nx,)
        Largest error of each state from the target over the last ``settle_window`` seconds for
        ``outcome["settled"]``.
    settle_window : float
        Length (s) of the final stretch the outcome looks at.
    wrap : sequence of int, optional
        State entries whose errors are wrapped into ``(-pi, pi]`` (default:
        :func:`periodic_states`, the unbounded revolute joints).
    constraints : OCP, optional
        Whose state bounds and path constraints ``violations["ocp"]`` counts (default: the
        controller's ``ocp``, also through :class:`~ocrl.estimation.AdaptiveController` and
        :class:`~ocrl.learning.CompensatedController`).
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
        ``noise_std``, ``faults``, ``target`` or ``settle_tol``, plant parameters outside the
        bounds the System declares (``p_min``, ``p_max``), or a control of the wrong shape.
    """
    check_controller(controller)
    x0 = system.check_state(x0)
    dt = _positive("dt", dt)
    duration = _positive("duration", duration)
    n_steps = int(math.floor(duration / dt + 1e-9))
    if n_steps < 1:
        raise ValueError(f"duration ({duration}) must be at least one sampling time dt ({dt})")
    p_true = _plant_params(system, p_true, "p_true")
    sigma = _per_state("noise_std", noise_std, system.nx)
    if not math.isfinite(gamma) or gamma <= 0:
        raise ValueError(f"gamma must be a positive number, got {gamma!r}")
    schedule = FaultSchedule(faults or (), dt, system.nx, system.np)
    for f in schedule.faults:
        if f.kind == "parameter":
            _plant_params(system, f.value, f"the parameters of the fault at t = {f.t:g} s")
    tol = _per_state("settle_tol", settle_tol, system.nx)
    if np.any(tol <= 0):
        raise ValueError(f"settle_tol must be positive, got {settle_tol!r}")
    settle_window = _positive("settle_window", settle_window)
    if target is not None:
        _target_values(target, np.zeros(1), system.nx)  # a bad target is refused before the run
    wrap = periodic_states(system) if wrap is None else tuple(int(i) for i in wrap)
    if any(i < 0 or i >= system.nx for i in wrap):
        raise ValueError(f"wrap indices must be state indices in 0..{system.nx - 1}, got {list(wrap)}")
    if constraints is not None and not isinstance(constraints, OCP):
        raise TypeError(f"constraints must be an OCP, got {type(constraints).__name__}")
    ocp = constraints if constraints is not None else _controller_ocp(controller)
    if ocp is not None and ocp.nx != system.nx:
        ocp = None  # a controller of another state (e.g. a reduced model): its bounds do not apply here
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
    injected: dict[str, int] = {}
    delivered: np.ndarray | None = None

    controller.reset(x0.copy())
    for k in tqdm(range(n_steps), disable=not progress, desc=f"closed loop {system.name}", leave=False):
        if schedule:
            dx = schedule.impulse(k)
            if dx is not None:
                x[k] = x[k] + dx
                injected["impulse"] = injected.get("impulse", 0) + 1
        noise = rng.standard_normal(nx) * sigma if np.any(sigma > 0) else np.zeros(nx)
        y[k] = x[k] + noise
        if schedule:
            y[k], kind = schedule.measure(k, y[k], delivered)
            if kind is not None:
                injected[kind] = injected.get(kind, 0) + 1
            delivered = y[k].copy()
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
        pk = schedule.parameters(k, p_true) if schedule else p_true
        try:
            x[k + 1] = system.simulate(
                x[k], uk, dt, p=pk, options=plant_options, u_prev=uk if u_prev is None else u_prev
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
    if target is None:
        target = reference if reference is not None else (None if cost is None else cost.x_ref)
    outcome = None if target is None else task_outcome(x, t, target, wrap=wrap, settle_tol=tol,
                                                       settle_window=settle_window)
    violations = _violations(system, x, u)
    violations["ocp"] = None if ocp is None else _ocp_violations(ocp, x, u)
    reported: dict[str, int] = {}
    for st in stats:
        m = st.get("measurement", "ok")
        if m != "ok":
            reported[str(m)] = reported.get(str(m), 0) + 1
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
        violations=violations,
        cost=value,
        timing=_timing(stats),
        outcome=outcome,
        measurements={"injected": injected, "reported": reported},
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
            "faults": [f.to_dict() for f in schedule.faults],
        },
    )


def r_squared(traj, ref) -> np.ndarray | float:
    """Similarity of a trajectory to a reference (the thesis's Ch. 3.4: a method's trajectory vs. the OC one).

    Per column ``R^2 = 1 - sum((traj - ref)^2) / sum((traj - mean(traj))^2)``, following the thesis's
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
