"""Faults a closed loop meets on a real robot, as data: missing, stale and outlying measurements,
state impulses and parameter jumps, injected by :func:`ocrl.ocp.simulate_closed_loop`.

>>> from ocrl.ocp.faults import Fault
>>> Fault("missing", t=0.5, samples=3)
Fault(kind='missing', t=0.5, samples=3, entries=None, value=None)

Each fault starts at the first sample whose time is ``>= t`` and lasts ``samples`` samples:

=============  ====================================================================================
kind           what the controller is handed (``y``: the measurement it would have got)
=============  ====================================================================================
``missing``    NaN in ``entries`` (all by default): a dropped packet or a sensor that reports no value
``inf``        ``+inf`` in ``entries``: a sensor that reports garbage
``stale``      the measurement delivered at the previous sample, again (a driver that re-sends its
               last buffered packet); it repeats for every sample of the fault
``outlier``    ``y + value`` in ``entries`` (``value``: a number or one per entry)
``impulse``    nothing changes in ``y``: the *plant* state gets ``value`` (shape ``(nx,)``) added at
               the fault's sample, before it is measured (a push, a velocity kick)
``parameter``  the plant's parameters become ``value`` (shape ``(np,)``) from the fault's sample on
               (a payload picked up, friction that changes); ``samples`` is not used
=============  ====================================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Fault", "FAULT_KINDS", "FaultSchedule"]

#: The kinds of :class:`Fault`.
FAULT_KINDS: tuple[str, ...] = ("missing", "inf", "stale", "outlier", "impulse", "parameter")

_MEASUREMENT_KINDS = ("missing", "inf", "stale", "outlier")


@dataclass(frozen=True)
class Fault:
    """One fault of a closed-loop run (see the module docstring for the kinds).

    Parameters
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    t : float
        Time (s) of the first faulty sample (the first sample at or after ``t``), ``>= 0``.
    samples : int
        Number of consecutive faulty samples (measurement faults), ``>= 1``.
    entries : sequence of int, optional
        Measurement entries affected (all by default) for ``missing``, ``inf`` and ``outlier``.
    value : float or array_like, optional
        The outlier's offset, the impulse's state change or the new plant parameters.
    """

    kind: str
    t: float
    samples: int = 1
    entries: tuple[int, ...] | None = None
    value: object = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; kinds are {FAULT_KINDS}")
        if not (isinstance(self.t, int | float) and math.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"fault {self.kind!r}: t must be a finite time >= 0 s, got {self.t!r}")
        if not (isinstance(self.samples, int | np.integer) and self.samples >= 1):
            raise ValueError(f"fault {self.kind!r}: samples must be an integer >= 1, got {self.samples!r}")
        if self.entries is not None:
            object.__setattr__(self, "entries", tuple(int(i) for i in self.entries))
        if self.kind in ("outlier", "impulse", "parameter"):
            if self.value is None:
                raise ValueError(f"fault {self.kind!r} needs a value (the offset, the state change or the parameters)")
            arr = np.asarray(self.value, float)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"fault {self.kind!r}: value must be finite, got {self.value!r}")
            object.__setattr__(self, "value", float(arr) if arr.ndim == 0 else tuple(arr.reshape(-1).tolist()))
        elif self.value is not None:
            raise ValueError(f"fault {self.kind!r} takes no value, got {self.value!r}")

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        return {"kind": self.kind, "t": self.t, "samples": int(self.samples),
                "entries": None if self.entries is None else list(self.entries),
                "value": list(self.value) if isinstance(self.value, tuple) else self.value}


class FaultSchedule:
    """The faults of one run, resolved to sample indices and checked against the sizes.

    Parameters
    ----------
    faults : sequence of Fault
    dt : float
        Sampling time of the run.
    nx, np_ : int
        Sizes of the state (the measurement) and of the plant's parameters.
    """

    def __init__(self, faults: Sequence[Fault], dt: float, nx: int, np_: int) -> None:
        faults = tuple(faults or ())
        for f in faults:
            if not isinstance(f, Fault):
                raise TypeError(f"faults must be ocrl.ocp.faults.Fault objects, got {type(f).__name__}")
            if f.entries is not None and any(i < 0 or i >= nx for i in f.entries):
                raise ValueError(f"fault {f.kind!r} at t = {f.t}: entries {list(f.entries)} are not in 0..{nx - 1}")
            if f.kind == "outlier" and isinstance(f.value, tuple) and len(f.value) not in (1, nx):
                raise ValueError(f"fault 'outlier' at t = {f.t}: value needs 1 or {nx} entries, got {len(f.value)}")
            if f.kind == "impulse" and np.size(f.value) != nx:
                raise ValueError(f"fault 'impulse' at t = {f.t}: value must be a state change of {nx} entries")
            if f.kind == "parameter" and np.size(f.value) != np_:
                raise ValueError(f"fault 'parameter' at t = {f.t}: value must hold the {np_} plant parameters")
        self.faults = faults
        self.nx = nx
        self._start = [int(math.ceil(f.t / dt - 1e-9)) for f in faults]

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _active(self, k: int, kinds: Sequence[str]):
        for f, k0 in zip(self.faults, self._start, strict=True):
            if f.kind in kinds and k0 <= k < k0 + f.samples:
                yield f

    def parameters(self, k: int, p: np.ndarray) -> np.ndarray:
        """The plant's parameters at sample ``k`` (the last ``parameter`` fault started by then)."""
        for f, k0 in zip(self.faults, self._start, strict=True):
            if f.kind == "parameter" and k0 <= k:
                p = np.asarray(f.value, float)
        return p

    def impulse(self, k: int) -> np.ndarray | None:
        """The state change at sample ``k`` (None without one)."""
        dx = [np.asarray(f.value, float) for f, k0 in zip(self.faults, self._start, strict=True)
              if f.kind == "impulse" and k0 == k]
        return np.sum(dx, axis=0) if dx else None

    def measure(self, k: int, y: np.ndarray, delivered: np.ndarray | None) -> tuple[np.ndarray, str | None]:
        """The measurement handed over at sample ``k`` for the sensor's ``y`` (``delivered``: the one
        handed over at ``k - 1``) and the kind of its fault (None: none)."""
        kind = None
        for f in self._active(k, _MEASUREMENT_KINDS):
            kind = f.kind
            if f.kind == "stale":
                if delivered is not None:
                    y = delivered.copy()
                continue
            idx = list(range(self.nx)) if f.entries is None else list(f.entries)
            y = y.copy()
            if f.kind == "missing":
                y[idx] = np.nan
            elif f.kind == "inf":
                y[idx] = np.inf
            else:
                off = np.broadcast_to(np.asarray(f.value, float), (self.nx,))
                y[idx] = y[idx] + off[idx]
        return y, kind
