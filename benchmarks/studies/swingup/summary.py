"""Statistics of the regret study: means with t-distribution confidence intervals, crossings of
the mean-regret curves (break-even points), first constraint violations, R^2 at mu = 0 and the
thesis's energy-difference measure.

Cells that violated the cart's position bounds are left out of the mean regret (the thesis does
not draw such runs); their number per method and mu is reported as ``n_violated``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ocrl.benchmarks.engine.stats import mean_ci
from ocrl.benchmarks.studies.swingup.methods import FROZEN, LEARNED_METHODS, METHODS, R2_KEYS, STOCHASTIC

__all__ = [
    "THESIS",
    "regret_table",
    "first_below",
    "below_up_to",
    "first_violation",
    "energy_consumed",
    "energy_difference_pct",
    "r2_at_zero",
    "crossings",
    "build_summary",
    "learning_summary",
]

#: The thesis's reference findings (Ch. 3.6, Tables 3.2-3.3, Fig. 3.4), R^2 in percent.
THESIS: dict[str, Any] = {
    "r2": {
        "RL mean trajectory": dict(zip(R2_KEYS, (98.1, 99.8, 96.4, 98.4, 92.9), strict=True)),
        "RL mean R2": dict(zip(R2_KEYS, (93.9, 99.8, 95.3, 98.2, 90.3), strict=True)),
        "NMPC": dict(zip(R2_KEYS, (56.6, 98.6, 66.7, 86.9, 48.2), strict=True)),
        "iNMPC": dict(zip(R2_KEYS, (100.0,) * 5, strict=True)),
    },
    "break_even": {"RL-adapt vs iNMPC": 0.04, "RL vs iNMPC": 0.09, "RL-adapt vs NMPC-adapt (better up to)": 0.07},
    "first_violation_mu": {"RL": 0.12, "iNMPC": 0.18, "NMPC": 0.19},
    "energy_difference_pct": 6.1,
    "similarity_RL_iNMPC_pct": 90.3,
}


def regret_table(rows: Sequence[dict[str, Any]], methods: Sequence[str], mus: Sequence[float]) -> dict[str, Any]:
    """Per method, lists aligned with ``mus``: ``mean``, ``ci_low``, ``ci_high``, ``n`` (cells in the
    mean), ``n_violated`` (left out), ``n_cells`` (finished cells).

    ``rows`` are finished cells (``status == "ok"``) with ``method``, ``mu``, ``regret``, ``violated``.
    """
    out: dict[str, Any] = {}
    for m in methods:
        cols: dict[str, list] = {k: [] for k in ("mean", "ci_low", "ci_high", "n", "n_violated", "n_cells")}
        for mu in mus:
            sel = [r for r in rows if r["method"] == m and abs(r["mu"] - mu) < 1e-9]
            ok = [r["regret"] for r in sel if not r["violated"]]
            st = mean_ci(ok)
            for k in ("mean", "ci_low", "ci_high", "n"):
                cols[k].append(st[k])
            cols["n_violated"].append(sum(bool(r["violated"]) for r in sel))
            cols["n_cells"].append(len(sel))
        out[m] = cols
    return out


def _pairs(mus, a, b):
    return [(mu, x, y) for mu, x, y in zip(mus, a, b, strict=True) if x is not None and y is not None]


def first_below(mus: Sequence[float], a: Sequence[float | None], b: Sequence[float | None]) -> dict[str, Any] | None:
    """The first mu where curve ``a`` is below curve ``b`` (points where either is missing are skipped).

    Returns
    -------
    dict or None
        ``mu`` (grid point), ``mu_interp`` (where the linear interpolation of ``a - b`` between the
        previous grid point and ``mu`` is zero; ``None`` if ``a < b`` already at the first point),
        ``below_at_start``. ``None`` if ``a`` never drops below ``b``.
    """
    pts = _pairs(mus, a, b)
    for i, (mu, x, y) in enumerate(pts):
        if x < y:
            if i == 0:
                return {"mu": mu, "mu_interp": None, "below_at_start": True}
            mu0, x0, y0 = pts[i - 1]
            d0, d1 = x0 - y0, x - y
            return {"mu": mu, "mu_interp": mu0 + (mu - mu0) * d0 / (d0 - d1), "below_at_start": False}
    return None


def below_up_to(mus: Sequence[float], a: Sequence[float | None], b: Sequence[float | None]) -> dict[str, Any] | None:
    """The largest mu up to which ``a`` stays below ``b`` from the first point on ("better up to").

    Returns
    -------
    dict or None
        ``mu`` (last grid point of the initial run with ``a < b``), ``throughout`` (``a < b`` at
        every point); ``None`` if ``a`` is not below ``b`` at the first common point.
    """
    pts = _pairs(mus, a, b)
    last = None
    for mu, x, y in pts:
        if x < y:
            last = mu
        else:
            break
    if last is None:
        return None
    return {"mu": last, "throughout": last == pts[-1][0]}


def first_violation(rows: Sequence[dict[str, Any]], method: str) -> float | None:
    """The smallest mu at which a finished cell of ``method`` violated the cart bounds (``None``: never)."""
    mus = sorted(r["mu"] for r in rows if r["method"] == method and r["violated"])
    return mus[0] if mus else None


def energy_consumed(x: np.ndarray, u: np.ndarray, dt: float) -> float:
    """Mechanical work of the cart force along a trajectory: ``E = sum_k |F_k * sd_k| * T_s``.

    This is our definition of the thesis's ad-hoc "energy consumed" (Ch. 3.6): ``F_k`` is the force
    held over sample ``k`` and ``sd_k`` the cart velocity at its start, ``k = 0 .. K-1``.
    """
    x = np.asarray(x, float)
    u = np.asarray(u, float).reshape(len(u), -1)
    k = min(len(u), len(x))
    return float(np.sum(np.abs(u[:k, 0] * x[:k, 2])) * dt)


def energy_difference_pct(e_mu: float, e_0: float) -> float:
    """``100 (E(mu*) - E(0)) / E(0)``: relative difference of the OC energies of two systems."""
    return 100.0 * (e_mu - e_0) / e_0


def _r2(traj_x, traj_u, oc_x, oc_u) -> dict[str, float]:
    from ocrl.ocp.closed_loop import r_squared

    k = min(len(traj_u), len(oc_u), len(traj_x) - 1, len(oc_x) - 1)
    rx = np.atleast_1d(r_squared(np.asarray(traj_x)[: k + 1], np.asarray(oc_x)[: k + 1]))
    ru = np.atleast_1d(r_squared(np.asarray(traj_u).reshape(len(traj_u), -1)[:k],
                                 np.asarray(oc_u).reshape(len(oc_u), -1)[:k]))
    return dict(zip(R2_KEYS, [float(v) for v in (*rx, *ru)], strict=True))


def r2_at_zero(
    rows: Sequence[dict[str, Any]],
    methods: Sequence[str],
    load: Callable[[str, float, int], dict[str, Any] | None],
) -> dict[str, Any]:
    """R^2 per component of each method's mu = 0 trajectory against OC's (fractions, not percent).

    For the stochastic methods: ``mean_trajectory`` (the mean over seeds of the non-violating runs
    against OC, Table 3.2 row 1) and ``mean_r2`` (mean of the per-seed values, row 2); for the
    others ``r2``. Methods or OC without a finished mu = 0 cell are left out.
    """
    oc_rows = [r for r in rows if r["method"] == "OC" and abs(r["mu"]) < 1e-12]
    if not oc_rows:
        return {}
    oc = load("OC", 0.0, oc_rows[0]["seed"])
    if oc is None:
        return {}
    out: dict[str, Any] = {}
    for m in methods:
        if m == "OC":
            continue
        sel = [r for r in rows if r["method"] == m and abs(r["mu"]) < 1e-12 and not r["violated"]]
        trajs = [t for t in (load(m, 0.0, r["seed"]) for r in sel) if t is not None]
        if not trajs:
            continue
        if m in STOCHASTIC:
            k = min(len(t["u"]) for t in trajs)
            xs = np.mean([t["x"][: k + 1] for t in trajs], axis=0)
            us = np.mean([t["u"][:k] for t in trajs], axis=0)
            per = [_r2(t["x"], t["u"], oc["x"], oc["u"]) for t in trajs]
            out[m] = {
                "mean_trajectory": _r2(xs, us, oc["x"], oc["u"]),
                "mean_r2": {c: float(np.mean([p[c] for p in per])) for c in R2_KEYS},
                "n": len(trajs),
            }
        else:
            out[m] = {"r2": _r2(trajs[0]["x"], trajs[0]["u"], oc["x"], oc["u"]), "n": 1}
    return out


def crossings(table: dict[str, Any], mus: Sequence[float]) -> dict[str, Any]:
    """The crossings of the thesis's Table 3.3 / Fig. 3.4 on the mean-regret curves.

    ``RL-adapt vs iNMPC`` (the break-even point) and ``RL vs iNMPC``: the first mu where the RL
    method's mean regret is below iNMPC's; ``RL-adapt vs NMPC-adapt (better up to)``: the largest mu
    up to which RL-adapt stays below NMPC-adapt. Each entry has our value and the thesis's.
    """
    def mean(m):
        return table[m]["mean"] if m in table else [None] * len(mus)

    out = {}
    for name, (a, b) in {"RL-adapt vs iNMPC": ("RL-adapt", "iNMPC"), "RL vs iNMPC": ("RL", "iNMPC")}.items():
        res = first_below(mus, mean(a), mean(b)) if a in table and b in table else None
        out[name] = {"ours": res, "thesis_mu": THESIS["break_even"][name], "a": a, "b": b,
                     "rule": "first mu with a < b"}
    name = "RL-adapt vs NMPC-adapt (better up to)"
    res = below_up_to(mus, mean("RL-adapt"), mean("NMPC-adapt")) if {"RL-adapt", "NMPC-adapt"} <= set(table) else None
    out[name] = {"ours": res, "thesis_mu": THESIS["break_even"][name], "a": "RL-adapt", "b": "NMPC-adapt",
                 "rule": "last mu of the initial run with a < b"}
    return out


def build_summary(
    rows: Sequence[dict[str, Any]],
    methods: Sequence[str],
    mus: Sequence[float],
    load: Callable[[str, float, int], dict[str, Any] | None],
    load_learning: Callable[[str, float, int], dict[str, Any] | None] | None = None,
) -> dict[str, Any]:
    """The statistics part of ``summary.json`` from the finished cells of the selection.

    Returns
    -------
    dict
        ``methods``, ``mu``, ``regret`` (:func:`regret_table`), ``break_even`` (``mu``, ``mu_interp``
        of RL-adapt vs iNMPC, the thesis value and ``crossings``), ``first_violation_mu``, ``r2``,
        ``energy`` (at the break-even point), ``best`` (lowest mean regret per mu) and, with
        ``load_learning``, ``learning`` (:func:`learning_summary`, the learned methods).
    """
    methods = [m for m in METHODS if m in methods]
    table = regret_table(rows, methods, mus)
    cross = crossings(table, mus)
    be = cross["RL-adapt vs iNMPC"]["ours"]
    energy: dict[str, Any] = {
        "definition": "E(mu) = sum_k |F_k * sd_k| * T_s along OC's trajectory on the plant with friction mu; "
        "pct = 100 (E(mu*) - E(0)) / E(0) at the break-even mu*",
        "thesis_pct": THESIS["energy_difference_pct"],
        "mu": None,
        "E0": None,
        "E_mu": None,
        "pct": None,
    }
    oc_energy: dict[float, float] = {}
    for r in rows:
        if r["method"] == "OC":
            t = load("OC", r["mu"], r["seed"])
            if t is not None:
                oc_energy[r["mu"]] = energy_consumed(t["x"], t["u"], t["dt"])
    if 0.0 in oc_energy:
        e0 = oc_energy[0.0]
        energy["per_mu_pct"] = [None if m not in oc_energy else energy_difference_pct(oc_energy[m], e0) for m in mus]
        thesis_mu = THESIS["break_even"]["RL-adapt vs iNMPC"]
        if thesis_mu in oc_energy:
            energy["pct_at_thesis_mu"] = energy_difference_pct(oc_energy[thesis_mu], e0)
        if be is not None and be["mu"] in oc_energy:
            e1 = oc_energy[be["mu"]]
            energy.update(mu=be["mu"], E0=e0, E_mu=e1, pct=energy_difference_pct(e1, e0))
    swing_up = {m: [swing_up_rate(rows, m, mu, load) for mu in mus] for m in methods}
    best = []
    for i, mu in enumerate(mus):
        cand = {m: table[m]["mean"][i] for m in methods if m != "OC" and table[m]["mean"][i] is not None}
        best.append({"mu": mu, "adaptive": _argmin(cand, ("iNMPC-adapt", "NMPC-adapt", "RL-adapt",
                                                           "NMPC-learned-adapt")),
                     "structural": _argmin(cand, ("iNMPC", "NMPC", "RL", "RL-adapt"))})
    return {
        "methods": list(methods),
        "mu": list(mus),
        "regret": table,
        "break_even": {
            "mu": be["mu"] if be else None,
            "mu_interp": be["mu_interp"] if be else None,
            "thesis_mu": THESIS["break_even"]["RL-adapt vs iNMPC"],
            "rule": "first mu where RL-adapt's mean regret is below iNMPC's",
            "crossings": cross,
        },
        "first_violation_mu": {m: first_violation(rows, m) for m in FROZEN if m in methods},
        "thesis_first_violation_mu": THESIS["first_violation_mu"],
        "r2": r2_at_zero(rows, methods, load),
        "energy": energy,
        "energy_difference_pct": energy["pct"],
        "swing_up_rate": swing_up,
        "swing_up_rule": f"fraction of a method's cells at mu whose final state is upright (|phi| < {UPRIGHT_TOL} rad, "
        "angle wrapped)",
        "best": best,
        "learning": learning_summary(rows, methods, mus, table, load_learning) if load_learning else {},
    }


#: Angle tolerance (rad) of "the pendulum ended upright" in :func:`swing_up_rate`.
UPRIGHT_TOL = 0.2


def swing_up_rate(rows, method: str, mu: float, load) -> float | None:
    """Fraction of ``method``'s cells at ``mu`` whose trajectory ends with the pendulum upright.

    A policy that never learned the swing-up can still have a moderate regret (hanging still costs
    only 11.98 more than OC); this says whether a regret curve is one of swinging up at all.
    """
    n = ok = 0
    for r in rows:
        if r["method"] != method or r["mu"] != mu:
            continue
        t = load(method, r["mu"], r["seed"])
        if t is None:
            continue
        phi = float(np.asarray(t["x"])[-1][1])
        n += 1
        ok += int(abs(np.pi - np.mod(np.pi - phi, 2 * np.pi)) < UPRIGHT_TOL)
    return ok / n if n else None


def _argmin(cand: dict[str, float], among: Sequence[str]) -> str | None:
    c = {m: v for m, v in cand.items() if m in among}
    return min(c, key=c.get) if c else None


def learning_summary(
    rows: Sequence[dict[str, Any]],
    methods: Sequence[str],
    mus: Sequence[float],
    table: dict[str, Any],
    load_learning: Callable[[str, float, int], dict[str, Any] | None],
) -> dict[str, Any]:
    """Per learned method and mu (key ``f"{mu:g}"``): the final evaluation regret per seed, its
    median, min and max, the ratio of the mean to NMPC-adapt's regret (the "within 2x" criterion)
    and the cut against frozen NMPC (``1 - mean / NMPC``), the fallbacks and samples per seed, and
    the learning curve (evaluation regret per round: median, min, max over the seeds at each
    sample count the seeds share)."""
    out: dict[str, Any] = {}
    for m in [m for m in methods if m in LEARNED_METHODS]:
        per_mu: dict[str, Any] = {}
        for i, mu in enumerate(mus):
            sel = sorted((r for r in rows if r["method"] == m and abs(r["mu"] - mu) < 1e-9), key=lambda r: r["seed"])
            if not sel:
                continue
            docs = [load_learning(m, r["mu"], r["seed"]) for r in sel]
            regrets = [float(r["regret"]) for r in sel]
            mean = float(np.mean(regrets))
            ref = {k: (table.get(k, {}).get("mean") or [None] * len(mus))[i] for k in ("NMPC-adapt", "NMPC")}
            curves = [{int(h["samples"]): float(h["regret"]) for h in d["rounds"]} for d in docs if d]
            common = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
            per_mu[f"{mu:g}"] = {
                "mu": mu,
                "seeds": [int(r["seed"]) for r in sel],
                "regret": regrets,
                "mean": mean,
                "median": float(np.median(regrets)),
                "min": float(np.min(regrets)),
                "max": float(np.max(regrets)),
                "ratio_to_nmpc_adapt": None if not ref["NMPC-adapt"] else mean / ref["NMPC-adapt"],
                "median_ratio_to_nmpc_adapt": None if not ref["NMPC-adapt"] else float(np.median(regrets))
                / ref["NMPC-adapt"],
                "cut_vs_nmpc": None if not ref["NMPC"] else 1.0 - mean / ref["NMPC"],
                "fallbacks": [d["fallbacks"] if d else None for d in docs],
                "samples": [d["samples"] if d else None for d in docs],
                "mu_hat_final": [d.get("mu_hat_final") if d else None for d in docs],
                "curve_samples": common,
                "curve_median": [float(np.median([c[n] for c in curves])) for n in common],
                "curve_min": [float(np.min([c[n] for c in curves])) for n in common],
                "curve_max": [float(np.max([c[n] for c in curves])) for n in common],
            }
        out[m] = per_mu
    return out
