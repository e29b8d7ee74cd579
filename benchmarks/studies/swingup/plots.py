"""Figures of the regret study (matplotlib, Agg backend): ``regret.png`` like the thesis's
Fig. 3.4 and ``trajectories.png`` like Fig. 3.3. Each PNG carries the configuration and package
versions as a ``Description`` text chunk."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.studies.swingup.methods import METHODS, STOCHASTIC

__all__ = ["STYLE", "plot_regret", "plot_trajectories", "plot_learning", "REGRET_FLOOR"]

#: Regret values at or below this are drawn at it on the log axis (iNMPC is ~0 at mu = 0).
REGRET_FLOOR = 1e-5

STYLE: dict[str, dict[str, Any]] = {
    "OC": {"color": "black", "ls": "--", "marker": ""},
    "iNMPC": {"color": "tab:blue", "ls": "-", "marker": "o"},
    "NMPC": {"color": "tab:orange", "ls": "-", "marker": "s"},
    "iNMPC-adapt": {"color": "tab:blue", "ls": ":", "marker": "^"},
    "NMPC-adapt": {"color": "tab:orange", "ls": ":", "marker": "v"},
    "RL": {"color": "tab:green", "ls": "-", "marker": "D"},
    "RL-adapt": {"color": "tab:green", "ls": ":", "marker": "P"},
    "NMPC-learned": {"color": "tab:purple", "ls": "-", "marker": "X"},
    "NMPC-learned-adapt": {"color": "tab:purple", "ls": ":", "marker": "*"},
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, provenance: dict | None) -> None:
    from ocrl.ocp.plotting import save_figure

    meta = {"Software": "ocrl regret"}
    if provenance is not None:
        meta["Description"] = json.dumps(provenance, default=str)
    save_figure(fig, path, metadata=meta)


def plot_regret(summary: dict[str, Any], path: str | Path, provenance: dict | None = None) -> Path:
    """Mean regret vs mu on a log axis with 95 % confidence bands (stochastic methods); runs that
    violated the cart bounds are not drawn. Marks our break-even point and the thesis's (0.04);
    points where some of a method's runs did not end upright are drawn hollow, values of mu where
    OC did not reach the goal are hatched."""
    plt = _plt()
    path = Path(path)
    mus = np.asarray(summary["mu"], float)
    rates = summary.get("swing_up_rate", {})
    hollow = False
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for m in summary["methods"]:
        if m == "OC":
            continue
        col = summary["regret"][m]
        mean = np.array([np.nan if v is None else max(v, REGRET_FLOOR) for v in col["mean"]])
        if np.all(np.isnan(mean)):
            continue
        st = STYLE.get(m, {})
        ax.plot(mus, mean, label=m, color=st.get("color"), ls=st.get("ls", "-"), marker=st.get("marker", "o"), ms=4)
        rate = np.array([np.nan if r is None else r for r in (rates.get(m) or [None] * len(mus))], float)
        low = rate < 1
        if np.any(low):
            ax.plot(mus[low], mean[low], ls="none", color=st.get("color"), marker=st.get("marker", "o"), ms=8,
                    mfc="white")
            hollow = True
        if m in STOCHASTIC:
            lo = np.array([np.nan if v is None else max(v, REGRET_FLOOR) for v in col["ci_low"]])
            hi = np.array([np.nan if v is None else max(v, REGRET_FLOOR) for v in col["ci_high"]])
            ax.fill_between(mus, lo, hi, color=st.get("color"), alpha=0.15, lw=0)
    be = summary.get("break_even", {})
    if be.get("mu") is not None:
        ax.axvline(be["mu"], color="tab:red", lw=1, ls="--", label=f"break-even (ours) {be['mu']:g}")
    ax.axvline(be.get("thesis_mu", 0.04), color="grey", lw=1, ls=":", label="break-even (thesis) 0.04")
    half = 0.5 * (float(np.min(np.diff(mus))) if mus.size > 1 else 0.01)
    oc_bad = [mu for mu, r in zip(mus, rates.get("OC") or [], strict=False) if r is not None and r < 1]
    for i, mu in enumerate(oc_bad):
        ax.axvspan(mu - half, mu + half, facecolor="none", edgecolor=(0.84, 0.15, 0.16, 0.35), hatch="//", lw=0,
                   label="OC not upright: regret not meaningful" if i == 0 else None)
    if hollow:
        ax.plot([], [], ls="none", marker="o", mfc="white", color="0.3", label="hollow: not every run upright")
    ax.set_yscale("log")
    ax.set_xlabel(r"pendulum friction $\mu$ [N s m$^{-2}$]")
    ax.set_ylabel("regret")
    ax.set_title(f"Regret of the swing-up against OC (profile {summary.get('profile', '?')}; "
                 f"values <= {REGRET_FLOOR:g} drawn at {REGRET_FLOOR:g})", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, ncol=2)
    _save(fig, path, provenance)
    plt.close(fig)
    return path


def plot_trajectories(
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
    load: Callable[[str, float, int], dict[str, Any] | None],
    path: str | Path,
    provenance: dict | None = None,
) -> Path:
    """States ``s, phi, sd, phid`` and force ``F`` at mu = 0 of every method and OC; for the
    stochastic methods the mean over seeds with a +-1 std band (non-violating runs)."""
    plt = _plt()
    path = Path(path)
    names = ("s [m]", r"$\phi$ [rad]", r"$\dot s$ [m/s]", r"$\dot\phi$ [rad/s]", "F [N]")
    fig, axes = plt.subplots(5, 1, figsize=(7.5, 10), sharex=True)
    for m in [m for m in METHODS if m in summary["methods"]]:
        sel = [r for r in rows if r["method"] == m and abs(r["mu"]) < 1e-12 and not r["violated"]]
        trajs = [t for t in (load(m, 0.0, r["seed"]) for r in sel) if t is not None]
        if not trajs:
            continue
        k = min(len(t["u"]) for t in trajs)
        dt = trajs[0]["dt"]
        z = np.array([np.column_stack([t["x"][:k], t["u"][:k, :1]]) for t in trajs])  # (n, k, 5)
        t_axis = np.arange(k) * dt
        st = STYLE.get(m, {})
        mean = z.mean(axis=0)
        label = m if len(trajs) == 1 else f"{m} (mean of {len(trajs)})"
        top = {"zorder": 5, "lw": 1.6} if m == "OC" else {"lw": 1.3}
        for j, ax in enumerate(axes):
            ax.plot(t_axis, mean[:, j], color=st.get("color"), ls=st.get("ls", "-"), label=label, **top)
            if len(trajs) > 1:
                sd = z.std(axis=0)
                ax.fill_between(t_axis, mean[:, j] - sd[:, j], mean[:, j] + sd[:, j], color=st.get("color"),
                                alpha=0.15, lw=0)
    for ax, n in zip(axes, names, strict=True):
        ax.set_ylabel(n)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(r"Swing-up trajectories at $\mu = 0$ (like the thesis's Fig. 3.3)", fontsize=10)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7, ncol=3)
    _save(fig, path, provenance)
    plt.close(fig)
    return path


def plot_learning(summary: dict[str, Any], path: str | Path, provenance: dict | None = None) -> Path | None:
    """The learned methods' learning curves: regret of each round's evaluation episode (no
    exploration) against the plant samples collected, one panel per method, one line per mu (the
    median over seeds, the seeds' range shaded), NMPC-adapt's regret at that mu as a dotted line.
    Returns ``None`` (and writes nothing) when the summary has no learning curves."""
    learning = summary.get("learning") or {}
    methods = [m for m in METHODS if learning.get(m)]
    if not methods:
        return None
    plt = _plt()
    path = Path(path)
    fig, axes = plt.subplots(1, len(methods), figsize=(6.0 * len(methods), 4.2), sharey=True, squeeze=False)
    cmap = plt.get_cmap("viridis")
    mus = summary["mu"]
    adapt = summary["regret"].get("NMPC-adapt", {}).get("mean")
    for ax, m in zip(axes[0], methods, strict=True):
        for i, mu in enumerate(mus):
            cell = learning[m].get(f"{mu:g}")
            if not cell or not cell.get("curve_samples"):
                continue
            c = cmap(i / max(len(mus) - 1, 1))
            n = np.asarray(cell["curve_samples"], float)
            med = np.maximum(np.asarray(cell["curve_median"], float), REGRET_FLOOR)
            lo = np.maximum(np.asarray(cell["curve_min"], float), REGRET_FLOOR)
            hi = np.maximum(np.asarray(cell["curve_max"], float), REGRET_FLOOR)
            ax.plot(n, med, color=c, marker="o", ms=3, lw=1.2, label=f"mu = {mu:g}")
            ax.fill_between(n, lo, hi, color=c, alpha=0.12, lw=0)
            if adapt is not None and adapt[i] is not None:
                ax.axhline(max(adapt[i], REGRET_FLOOR), color=c, ls=":", lw=0.9)
        ax.set_yscale("log")
        ax.set_xlabel("plant samples collected")
        ax.set_title(f"{m}: evaluation regret per round (median, range over seeds)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("regret (dotted: NMPC-adapt at that mu)")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=7, ncol=2)
    _save(fig, path, provenance)
    plt.close(fig)
    return path
