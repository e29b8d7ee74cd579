"""The controller protocol of ocrl and a few simple controllers.

Every controller of the toolbox (NMPC, LQR, RL policies, compensated controllers) follows
:class:`Controller`: ``reset(x0)`` before a run, ``u = controller(x, t)`` once per sample, and
``controller.stats`` describing the last call. :class:`ControllerBase` implements the
bookkeeping (timing of the phases, status, control checks) so that a concrete controller only
writes :meth:`ControllerBase._compute`.

>>> from ocrl.ocp.controller import LinearFeedback
>>> ctrl = LinearFeedback([[1.0, 2.0]], u_min=[-1.0], u_max=[1.0])
>>> ctrl.reset([0.1, 0.0])
>>> ctrl([0.1, 0.0], 0.0)
array([-0.1])
>>> sorted(ctrl.stats)  # doctest: +NORMALIZE_WHITESPACE
['deadline_miss', 'feedback_cpu_ms', 'feedback_ms', 'iterations', 'measurement', 'preparation_cpu_ms',
 'preparation_ms', 'restored', 'saturated', 'status', 'success']

The stats vocabulary, the same for every controller of the toolbox (:data:`STANDARD_STATS`; the
closed loop counts failures, restorations, deadline misses and measurement faults from them,
through any wrapper):

=======================  ===========================================================================
key                      meaning
=======================  ===========================================================================
``status``               the controller's own word on the call (``"solved"``, ``"qp_failed:..."``,
                         ``"ok"``, ``"policy"``...)
``success``              the control came from the controller's normal path (a failed solver step:
                         ``False``; its fallback control is still applied)
``iterations``           solver iterations of the call (0 where there is no solver)
``restored``             after a failed step the plan was restored (e.g. by the model's rollout)
``deadline_miss``        the feedback was stopped at its deadline
``measurement``          what the controller made of the measurement (:data:`MEASUREMENT_STATUS`):
                         ``"ok"``, ``"missing"`` (no finite entry: the controller acted on its own
                         prediction of the state), ``"partial"`` (the non-finite entries were filled
                         from that prediction) or ``"rejected"`` (an estimator's gate refused it)
``feedback_ms``          wall time from the measurement to the control (``feedback_cpu_ms``: the
                         process's CPU time over the same span)
``preparation_ms``       wall time of the work for the next sample done after the control was sent
                         (0 for controllers without such a phase; ``preparation_cpu_ms`` likewise)
=======================  ===========================================================================

A measurement with NaN or inf entries is data, not an error: :class:`ControllerBase` fills the
missing entries from :meth:`ControllerBase.predicted_state` (a model-based controller's prediction
of the current state; by default the last finite value of each entry, held) and reports it in
``stats["measurement"]``. A wrong shape is still refused at once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Controller",
    "ControllerBase",
    "ConstantController",
    "LinearFeedback",
    "REQUIRED_STATS",
    "STANDARD_STATS",
    "MEASUREMENT_STATUS",
    "check_controller",
    "wrap_angles",
]

#: Keys every ``stats`` dict must have (besides the phase times ``*_ms``).
REQUIRED_STATS: tuple[str, ...] = ("status", "success", "iterations")

#: Keys every controller of the toolbox reports after each call (see the module docstring's table).
STANDARD_STATS: tuple[str, ...] = (
    "status", "success", "iterations", "restored", "deadline_miss", "measurement",
    "feedback_ms", "feedback_cpu_ms", "preparation_ms", "preparation_cpu_ms",
)

#: Values of ``stats["measurement"]``: the measurement was used as it came (``"ok"``), had no
#: finite entry (``"missing"``), had some (``"partial"``), or was refused by an estimator's
#: innovation gate (``"rejected"``). In all but ``"ok"`` the controller acted on its prediction
#: for the entries it could not use.
MEASUREMENT_STATUS: tuple[str, ...] = ("ok", "missing", "partial", "rejected")


@runtime_checkable
class Controller(Protocol):
    """What a controller of ocrl looks like (structural: no inheritance needed).

    Methods
    -------
    reset(x0)
        Prepare a new run starting at the state ``x0`` (warm starts, internal memory).
    __call__(x, t) -> numpy.ndarray
        The control, shape ``(nu,)``, for the measured/estimated state ``x`` at time ``t`` (s).

    Attributes
    ----------
    stats : dict
        About the *last* call: at least ``status`` (str), ``success`` (bool) and ``iterations``
        (int), and the phase times in milliseconds, ``feedback_ms`` and optionally
        ``preparation_ms`` (any key ending in ``_ms`` is treated as a phase time).
    """

    def reset(self, x0: np.ndarray) -> None: ...

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray: ...

    @property
    def stats(self) -> dict[str, Any]: ...


def check_controller(controller: object) -> None:
    """Raise ``TypeError`` naming what ``controller`` lacks of the :class:`Controller` protocol."""
    missing = [name for name in ("reset", "__call__", "stats") if not hasattr(controller, name)]
    if not missing:
        bad = [name for name in ("reset", "__call__") if not callable(getattr(controller, name))]
        if not bad:
            return
        missing = [f"{name} (not callable)" for name in bad]
    raise TypeError(
        f"{type(controller).__name__} does not follow the ocp.controller.Controller protocol: "
        f"missing {', '.join(missing)}; a controller needs reset(x0), __call__(x, t) -> u and a stats dict"
    )


def wrap_angles(dx, indices: Sequence[int]) -> np.ndarray:
    """Wrap the entries ``indices`` of a state difference into ``(-pi, pi]`` (returns a copy)."""
    dx = np.array(dx, dtype=float)
    if len(indices):
        idx = list(indices)
        dx[idx] = np.pi - np.mod(np.pi - dx[idx], 2 * np.pi)
    return dx


def _finite(a: np.ndarray) -> bool:
    """Every entry of the vector ``a`` is finite (a dot product: one pass, no temporary arrays; an
    overflow of it is checked entry by entry)."""
    s = float(a @ a) if a.ndim == 1 else float(np.sum(a * a))
    return math.isfinite(s) or bool(np.isfinite(a).all())


def _bound(value, n: int, fill: float, name: str) -> np.ndarray:
    if value is None:
        return np.full(n, fill)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or np.any(np.isnan(arr)):
        raise ValueError(f"{name} must be a number or have shape ({n},) without NaN, got {value!r}")
    return arr


class ControllerBase:
    """Bookkeeping shared by the controllers: stats of the last call, phase timing, control checks,
    and measurements with missing entries.

    A subclass implements :meth:`_compute` (the feedback phase) and optionally :meth:`_prepare`
    (work for the *next* sample done after the control is known, timed as ``preparation_ms``),
    :meth:`_reset` and :meth:`predicted_state`. Inside them it may call :meth:`set_status` to
    report solver status, iterations and extra keys, :meth:`timed` to time further phases and
    :meth:`set_phase_times` to report phase times it measured itself (a wrapper's, from its inner
    controller). Phases timed between two calls (e.g. a separate ``prepare()`` method) are
    reported in the stats of the next call. Every call's stats hold :data:`STANDARD_STATS`.

    A measurement with NaN or inf entries is not an error: those entries are filled from
    :meth:`predicted_state` (for each entry without a prediction, its last finite value) before
    :meth:`_compute` sees the state, and ``stats["measurement"]`` says so (``"partial"`` or
    ``"missing"``). When no value is known at all (the first measurement of a run started without
    ``x0`` is missing), the last applied control (zeros at first) is held and the call reports
    ``status="measurement_missing"``, ``success=False``. A subclass that handles missing entries
    itself (an estimator in front of a controller) sets ``handles_missing = True`` and gets the
    measurement as it came.

    Parameters
    ----------
    nu : int
        Number of controls.
    nx : int, optional
        Number of states; when given, ``x`` is checked for shape ``(nx,)``.
    u_min, u_max : array_like, optional
        Control bounds used by :meth:`clip` (``-inf``/``+inf`` when omitted).
    """

    #: The subclass's :meth:`_compute` takes measurements with non-finite entries as they are.
    handles_missing: bool = False

    def __init__(self, nu: int, nx: int | None = None, u_min=None, u_max=None) -> None:
        if int(nu) < 1:
            raise ValueError(f"nu must be >= 1, got {nu!r}")
        self.nu = int(nu)
        self.nx = None if nx is None else int(nx)
        self.u_min = _bound(u_min, self.nu, -np.inf, "u_min")
        self.u_max = _bound(u_max, self.nu, np.inf, "u_max")
        if np.any(self.u_min > self.u_max):
            raise ValueError(f"u_min must be <= u_max, got {self.u_min} and {self.u_max}")
        self._pending_ms: dict[str, float] = {}
        self._phase_override: dict[str, float] = {}
        self._call: dict[str, Any] = {}
        self._stats: dict[str, Any] = self._reset_stats()
        self._held_x: np.ndarray | None = None
        self._u_last: np.ndarray | None = None

    # ------------------------------------------------------------------ protocol
    @property
    def stats(self) -> dict[str, Any]:
        """Statistics of the last call (a copy): :data:`STANDARD_STATS` and the controller's own keys."""
        return dict(self._stats)

    def reset(self, x0=None) -> None:
        """Start a new run at ``x0``: clear pending timings and stats, then call :meth:`_reset`.

        ``x0`` must be finite (a run starts from a known state)."""
        if x0 is not None:
            x0 = self._check_x(x0, "x0")
            if not np.all(np.isfinite(x0)):
                raise ValueError(f"{type(self).__name__}: x0 contains NaN or inf: {x0}")
        self._pending_ms = {}
        self._phase_override = {}
        self._stats = self._reset_stats()
        self._held_x = None if x0 is None else x0.copy()
        self._u_last = None
        self._reset(x0)

    def __call__(self, x, t: float) -> np.ndarray:
        """The control for state ``x`` at time ``t``; updates :attr:`stats`."""
        # the phases are timed inline (a context manager costs microseconds on a hot path)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        self._t_call = wall0
        x = self._check_x(x, "x")
        t = float(t)
        self._call = {"status": "ok", "success": True, "iterations": 0, "restored": False, "deadline_miss": False,
                      "measurement": "ok"}
        self._phase_override = {}
        pending = self._pending_ms
        if _finite(x):
            self._held_x = x.copy()
            known = True
        else:
            x, known = self._fill_measurement(x)
        u = self._compute(x, t) if known else self._hold_control()
        wall1, cpu1 = time.perf_counter(), time.process_time()
        pending["feedback_ms"] = pending.get("feedback_ms", 0.0) + 1e3 * (wall1 - wall0)
        pending["feedback_cpu_ms"] = pending.get("feedback_cpu_ms", 0.0) + 1e3 * (cpu1 - cpu0)
        u = np.asarray(u, dtype=float)
        if u.ndim == 0 and self.nu == 1:
            u = u.reshape(1)
        if u.shape != (self.nu,):
            raise ValueError(f"{type(self).__name__}._compute returned shape {u.shape}, expected ({self.nu},)")
        if _finite(u):
            self._u_last = u.copy()  # the last applied control (a preparation may use it)
        else:
            self.set_status("nonfinite_control", success=False)
        if known and type(self)._prepare is not ControllerBase._prepare:
            self._prepare(x, t, u)
            wall2, cpu2 = time.perf_counter(), time.process_time()
            pending["preparation_ms"] = pending.get("preparation_ms", 0.0) + 1e3 * (wall2 - wall1)
            pending["preparation_cpu_ms"] = pending.get("preparation_cpu_ms", 0.0) + 1e3 * (cpu2 - cpu1)
        else:
            pending.setdefault("preparation_ms", 0.0)
            pending.setdefault("preparation_cpu_ms", 0.0)
        self._stats = {**self._call, **pending, **self._phase_override}
        self._pending_ms = {}
        return u

    def predicted_state(self) -> np.ndarray | None:
        """The controller's prediction of the current sample's state, used for the missing entries
        of a measurement (``None``: no prediction; the last finite value of each entry is held).

        Model-based controllers override it (an NMPC's plan predicts the next state)."""
        return None

    # ------------------------------------------------------------------ helpers for subclasses
    @contextmanager
    def timed(self, phase: str) -> Iterator[None]:
        """Context manager adding the wall time of its block to ``stats[f"{phase}_ms"]`` and the
        process's CPU time to ``stats[f"{phase}_cpu_ms"]`` (all threads: a solver's helper threads
        count too)."""
        name = phase[:-3] if phase.endswith("_ms") else phase
        start, cpu = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            wall_ms, cpu_ms = 1e3 * (time.perf_counter() - start), 1e3 * (time.process_time() - cpu)
            self._pending_ms[f"{name}_ms"] = self._pending_ms.get(f"{name}_ms", 0.0) + wall_ms
            self._pending_ms[f"{name}_cpu_ms"] = self._pending_ms.get(f"{name}_cpu_ms", 0.0) + cpu_ms

    def set_status(self, status: str, success: bool = True, iterations: int = 0, **extra: Any) -> None:
        """Report the outcome of the current call (extra keyword arguments become stats keys)."""
        self._call.update(status=str(status), success=bool(success), iterations=int(iterations), **extra)

    def set_phase_times(self, **ms: float) -> None:
        """Phase times of the current call measured by the subclass itself (keys ending in ``_ms``),
        replacing this class's own timing of them: a wrapper reports its inner controller's
        feedback and preparation (done inside the wrapper's call) as what they are."""
        bad = [k for k in ms if not k.endswith("_ms")]
        if bad:
            raise ValueError(f"phase times are keys ending in _ms, got {bad}")
        self._phase_override.update({k: float(v) for k, v in ms.items()})

    def clip(self, u) -> np.ndarray:
        """``u`` clipped to ``[u_min, u_max]``."""
        return np.clip(np.asarray(u, dtype=float), self.u_min, self.u_max)

    def _check_x(self, x, name: str) -> np.ndarray:
        """``x`` as a float vector of the controller's state size (non-finite entries are data)."""
        try:
            arr = np.asarray(x, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{type(self).__name__}: {name} must be an array of numbers, got {type(x).__name__}") \
                from exc
        if arr.ndim == 0 and self.nx in (None, 1):
            arr = arr.reshape(1)
        if self.nx is None:
            if arr.ndim != 1:
                raise ValueError(f"{type(self).__name__}: {name} must be a vector, got shape {np.shape(x)}")
            return arr
        if arr.shape != (self.nx,):
            raise ValueError(f"{type(self).__name__}: {name} must have shape ({self.nx},), got {np.shape(x)}")
        return arr

    def _fill_measurement(self, x: np.ndarray) -> tuple[np.ndarray, bool]:
        """The state :meth:`_compute` acts on for a measurement with non-finite entries, and whether
        a value is known for every entry."""
        bad = ~np.isfinite(x)
        if not bad.any():  # finite after all (its squared norm overflowed)
            self._held_x = x.copy()
            return x, True
        if self.handles_missing:
            self._call["measurement"] = "missing" if bad.all() else "partial"
            return x, True
        self._call["measurement"] = "missing" if bad.all() else "partial"
        fill = np.full(x.shape, np.nan)
        pred = self.predicted_state()
        if pred is not None and np.shape(pred) == x.shape:
            fill = np.asarray(pred, dtype=float).copy()
        held = self._held_x
        if held is not None and held.shape == x.shape:
            fill = np.where(np.isfinite(fill), fill, held)
        x = np.where(bad, fill, x)
        if not np.all(np.isfinite(x)):
            return x, False
        self._held_x = x.copy()
        return x, True

    def _hold_control(self) -> np.ndarray:
        """The control of a call with nothing known about the state: the last one applied (zeros at first)."""
        self.set_status("measurement_missing", success=False)
        u = np.zeros(self.nu) if self._u_last is None else self._u_last
        return self.clip(u)

    @staticmethod
    def _reset_stats() -> dict[str, Any]:
        return {"status": "reset", "success": True, "iterations": 0, "restored": False, "deadline_miss": False,
                "measurement": "ok", "feedback_ms": 0.0, "feedback_cpu_ms": 0.0, "preparation_ms": 0.0,
                "preparation_cpu_ms": 0.0}

    # ------------------------------------------------------------------ to override
    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        """The feedback phase: return the control, shape ``(nu,)``."""
        raise NotImplementedError(f"{type(self).__name__} must implement _compute(x, t)")

    def _prepare(self, x: np.ndarray, t: float, u: np.ndarray) -> None:
        """Optional preparation phase for the next sample (timed as ``preparation_ms`` when overridden)."""

    def _reset(self, x0: np.ndarray | None) -> None:
        """Optional: reset internal memory for a run starting at ``x0``."""


class ConstantController(ControllerBase):
    """Always the same control ``u`` (e.g. "stand still": ``ConstantController([0.0])``).

    Parameters
    ----------
    u : array_like, shape (nu,)
        The control.
    """

    def __init__(self, u) -> None:
        u = np.atleast_1d(np.asarray(u, dtype=float))
        if u.ndim != 1 or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be a finite vector, got {u!r}")
        super().__init__(nu=u.size)
        self.u = u

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        return self.u.copy()

    def __repr__(self) -> str:
        return f"ConstantController({self.u.tolist()})"


class LinearFeedback(ControllerBase):
    """Linear state feedback ``u = clip(u_ref - K (x - x_ref), u_min, u_max)``.

    Parameters
    ----------
    K : array_like, shape (nu, nx)
        Feedback gain.
    x_ref : array_like, shape (nx,), optional
        Reference state (zeros by default).
    u_ref : array_like, shape (nu,), optional
        Feedforward control (zeros by default).
    u_min, u_max : array_like, shape (nu,), optional
        Control bounds (unbounded by default).
    wrap : sequence of int, optional
        Indices of angle states: ``x - x_ref`` is wrapped into ``(-pi, pi]`` there before the gain
        is applied (for the cart-pendulum ``wrap=(1,)``).

    Notes
    -----
    ``stats`` has ``saturated`` (bool), whether the clipping changed the control.
    """

    def __init__(self, K, x_ref=None, u_ref=None, u_min=None, u_max=None, wrap: Sequence[int] | None = None) -> None:
        K = np.atleast_2d(np.asarray(K, dtype=float))
        if K.ndim != 2 or not np.all(np.isfinite(K)):
            raise ValueError(f"K must be a finite (nu, nx) matrix, got shape {K.shape}")
        nu, nx = K.shape
        super().__init__(nu=nu, nx=nx, u_min=u_min, u_max=u_max)
        self.K = K
        self.x_ref = np.zeros(nx) if x_ref is None else self._vector(x_ref, nx, "x_ref")
        self.u_ref = np.zeros(nu) if u_ref is None else self._vector(u_ref, nu, "u_ref")
        wrap = tuple(int(i) for i in (wrap or ()))
        if any(i < -nx or i >= nx for i in wrap):
            raise ValueError(f"wrap indices must be state indices in [0, {nx}), got {wrap}")
        self.wrap = wrap

    @staticmethod
    def _vector(value, n: int, name: str) -> np.ndarray:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be a finite vector of shape ({n},), got {np.shape(value)}")
        return arr

    def error(self, x) -> np.ndarray:
        """``x - x_ref`` with the :attr:`wrap` entries wrapped into ``(-pi, pi]``."""
        return wrap_angles(np.asarray(x, dtype=float) - self.x_ref, self.wrap)

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        u = self.u_ref - self.K @ self.error(x)
        uc = self.clip(u)
        saturated = bool(np.any(uc != u))
        self.set_status("saturated" if saturated else "ok", success=True, iterations=0, saturated=saturated)
        return uc
