"""Statistics of study cells: means with Student-t confidence intervals.

NumPy and SciPy are imported when called: worker processes import the engine before their
thread counts are set.

>>> r = mean_ci([1.0, 2.0, 3.0])
>>> r["mean"], round(r["ci_high"] - r["mean"], 4), r["n"]
(2.0, 2.4841, 3)
>>> mean_ci95([1.0, None, 3.0])["n"]
2
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["mean_ci", "mean_ci95"]


def mean_ci(values: Sequence[float], confidence: float = 0.95) -> dict[str, Any]:
    """Mean and two-sided ``confidence`` interval of the mean with Student's t distribution.

    Parameters
    ----------
    values : sequence of float
        Samples (non-finite ones are ignored).
    confidence : float
        Coverage of the interval.

    Returns
    -------
    dict
        ``mean``, ``ci_low``, ``ci_high``, ``n``; ``mean`` is ``None`` for no samples and the
        interval is ``None`` for fewer than two samples.
    """
    import numpy as np
    from scipy import stats

    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(a.size)
    if n == 0:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0}
    m = float(a.mean())
    if n < 2:
        return {"mean": m, "ci_low": None, "ci_high": None, "n": 1}
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * a.std(ddof=1) / math.sqrt(n))
    return {"mean": m, "ci_low": m - half, "ci_high": m + half, "n": n}


def mean_ci95(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean and 95 % CI half-width of the values that are not ``None`` (:func:`mean_ci`).

    Returns ``{"mean", "ci95", "n", "of"}``: ``n`` of the ``of`` values given were used; ``mean``
    is ``None`` without values and ``ci95`` below two.
    """
    vals = list(values)
    c = mean_ci([float(v) for v in vals if v is not None])
    half = None if c["ci_high"] is None else c["ci_high"] - c["mean"]
    return {"mean": c["mean"], "ci95": half, "n": c["n"], "of": len(vals)}
