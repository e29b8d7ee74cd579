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
>>> sorted(ctrl.stats)
['feedback_cpu_ms', 'feedback_ms', 'iterations', 'saturated', 'status', 'success']
"""

from __future__ import annotations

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
    "check_controller",
    "wrap_angles",
]

#: Keys every ``stats`` dict must have (besides the phase times ``*_ms``).
REQUIRED_STATS: tuple[str, ...] = ("status", "success", "iterations")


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
    """Bookkeeping shared by the controllers: stats of the last call, phase timing, control checks.

    A subclass implements :meth:`_compute` (the feedback phase) and optionally :meth:`_prepare`
    (work for the *next* sample done after the control is known, timed as ``preparation_ms``) and
    :meth:`_reset`. Inside them it may call :meth:`set_status` to report solver status,
    iterations and extra keys, and :meth:`timed` to time further phases. Phases timed between
    two calls (e.g. a separate ``prepare()`` method) are reported in the stats of the next call.

    Parameters
    ----------
    nu : int
        Number of controls.
    nx : int, optional
        Number of states; when given, ``x`` is checked for shape ``(nx,)`` and finiteness.
    u_min, u_max : array_like, optional
        Control bounds used by :meth:`clip` (``-inf``/``+inf`` when omitted).
    """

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
        self._call: dict[str, Any] = {}
        self._stats: dict[str, Any] = self._reset_stats()

    # ------------------------------------------------------------------ protocol
    @property
    def stats(self) -> dict[str, Any]:
        """Statistics of the last call (a copy): ``status``, ``success``, ``iterations``, ``*_ms``..."""
        return dict(self._stats)

    def reset(self, x0=None) -> None:
        """Start a new run at ``x0``: clear pending timings and stats, then call :meth:`_reset`."""
        if x0 is not None:
            x0 = self._check_x(x0, "x0")
        self._pending_ms = {}
        self._stats = self._reset_stats()
        self._reset(x0)

    def __call__(self, x, t: float) -> np.ndarray:
        """The control for state ``x`` at time ``t``; updates :attr:`stats`."""
        self._t_call = time.perf_counter()
        x = self._check_x(x, "x")
        t = float(t)
        self._call = {"status": "ok", "success": True, "iterations": 0}
        with self.timed("feedback"):
            u = self._compute(x, t)
        u = np.asarray(u, dtype=float)
        if u.ndim == 0 and self.nu == 1:
            u = u.reshape(1)
        if u.shape != (self.nu,):
            raise ValueError(f"{type(self).__name__}._compute returned shape {u.shape}, expected ({self.nu},)")
        if not np.all(np.isfinite(u)):
            self.set_status("nonfinite_control", success=False)
        if type(self)._prepare is not ControllerBase._prepare:
            with self.timed("preparation"):
                self._prepare(x, t, u)
        self._stats = {**self._call, **self._pending_ms}
        self._pending_ms = {}
        return u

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

    def clip(self, u) -> np.ndarray:
        """``u`` clipped to ``[u_min, u_max]``."""
        return np.clip(np.asarray(u, dtype=float), self.u_min, self.u_max)

    def _check_x(self, x, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if self.nx is None:
            return arr
        if arr.ndim == 0 and self.nx == 1:
            arr = arr.reshape(1)
        if arr.shape != (self.nx,):
            raise ValueError(f"{type(self).__name__}: {name} must have shape ({self.nx},), got {np.shape(x)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{type(self).__name__}: {name} contains NaN or inf: {arr}")
        return arr

    @staticmethod
    def _reset_stats() -> dict[str, Any]:
        return {"status": "reset", "success": True, "iterations": 0, "feedback_ms": 0.0}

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
