"""What every estimator asks of its caller: the parameters to estimate, and a prediction model whose
integrator resolves the system (defaults from the :class:`~ocrl.models.System`, never from one robot)."""

from __future__ import annotations

import numpy as np

from ocrl.models.system import System

__all__ = ["check_estimate", "default_substeps", "estimate_bounds"]


def check_estimate(system: System, estimate) -> tuple[str, ...]:
    """The names of the parameters to estimate, validated against ``system.param_names``."""
    if estimate is None:
        raise ValueError(f"say which parameters of {system.name} to estimate: estimate=(...) from "
                         f"{list(system.param_names)}")
    if isinstance(estimate, str):
        estimate = (estimate,)
    estimate = tuple(estimate)
    if len(estimate) == 0:
        raise ValueError("estimate at least one parameter (or use a state observer)")
    unknown = [n for n in estimate if n not in system.param_names]
    if unknown:
        raise ValueError(f"{system.name} has no parameter(s) {unknown} to estimate; "
                         f"its parameters are {list(system.param_names)}")
    return estimate


def default_substeps(system: System, dt: float, substeps: int | None) -> int:
    """RK4 substeps per sample of an estimator's prediction model: as given, or the system's own
    resolution (``ceil(dt / system.substep)``, the steps its plant takes)."""
    if substeps is None:
        return max(1, int(np.ceil(dt / system.substep - 1e-9)))
    if int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    return int(substeps)


def estimate_bounds(system: System, estimate: tuple[str, ...], p_bounds: dict | None, p_full: np.ndarray,
                    idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)`` of the estimated parameters: the System's declared ones (``p_min``,
    ``p_max``), overridden by ``p_bounds`` (name -> (lo, hi)); the start ``p_full[idx]`` must lie
    inside them.

    Raises
    ------
    ValueError
        For bounds of a parameter that is not estimated, ``lo > hi`` or NaN, or a start outside.
    """
    bounds = system.param_bounds(estimate)
    extra = sorted(set(p_bounds or {}) - set(estimate))
    if extra:
        raise ValueError(f"p_bounds names {extra}, which are not estimated (estimate={list(estimate)})")
    bounds.update({k: tuple(v) for k, v in (p_bounds or {}).items()})
    lo = np.array([float(bounds[n][0]) for n in estimate])
    hi = np.array([float(bounds[n][1]) for n in estimate])
    if np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo > hi):
        raise ValueError(f"p_bounds must be (lo, hi) with lo <= hi, got {bounds}")
    pe0 = p_full[idx]
    if np.any(pe0 < lo) or np.any(pe0 > hi):
        raise ValueError(f"p_init {dict(zip(estimate, pe0.tolist(), strict=True))} is outside the bounds {bounds}")
    return lo, hi
