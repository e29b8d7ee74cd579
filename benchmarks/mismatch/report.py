"""The figure and the report of a mismatch study (matplotlib Agg; PNG with provenance metadata)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.io import write_atomic
from ocrl.ocp.plotting import save_figure

__all__ = ["plot_regret", "plot_learning", "write_report", "learning_table", "REGRET_FLOOR"]

#: The regret axis is linear within +-max(REGRET_FLOOR, 1e-5 x the largest regret), logarithmic beyond.
REGRET_FLOOR = 1e-6

_STYLE = {
    "iNMPC": ("tab:blue", "-", "o"),
    "NMPC": ("tab:orange", "-", "s"),
    "iNMPC-adapt": ("tab:blue", ":", "^"),
    "NMPC-adapt": ("tab:orange", ":", "v"),
    "RL": ("tab:green", "-", "D"),
    "NMPC-learned": ("tab:red", "-", "P"),
    "NMPC-learned-adapt": ("tab:red", ":", "X"),
    "RL-adapt": ("tab:green", ":", "d"),
    "MPML": ("tab:purple", "-", "*"),
}


def _learning_methods(summary: dict[str, Any]) -> list[str]:
    return [m for m in summary["methods"] if "curves" in summary["rows"].get(m, {})]


def plot_learning(summary: dict[str, Any], path: str | Path, provenance: dict | None = None) -> Path | None:
    """Regret of the evaluation episodes against the plant samples learned from, one panel per knob
    value: each seed a thin line, the mean over seeds thick; the frozen NMPC's (and the adaptive
    NMPC's) regret as horizontal lines. ``None`` (nothing drawn) without a learning method."""
    methods = _learning_methods(summary)
    if not methods:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = summary["values"]
    fig, axes = plt.subplots(1, len(values), figsize=(6.4 * len(values), 4.4), squeeze=False)
    for i, (ax, v) in enumerate(zip(axes[0], values, strict=True)):
        for m in methods:
            color, ls, marker = _STYLE.get(m, ("gray", "-", "."))
            curves = summary["rows"][m]["curves"][i]
            ys = []
            for c in curves:
                y = np.array([np.nan if r is None else r for r in c["regret"]], float)
                ax.plot(c["samples"], y, color=color, ls=ls, lw=0.7, alpha=0.5)
                ys.append((tuple(c["samples"]), y))
            if ys and all(s == ys[0][0] for s, _ in ys):
                ax.plot(ys[0][0], np.nanmean([y for _, y in ys], axis=0), color=color, ls=ls, lw=2.0,
                        marker=marker, ms=4, label=f"{m} (mean of {len(ys)})")
            elif ys:
                ax.plot([], [], color=color, ls=ls, lw=2.0, label=m)
        lowest = min([r for m in methods for c in summary["rows"][m]["curves"][i] for r in c["regret"]
                      if r is not None] or [0.0])
        for m, c in (("NMPC", "tab:orange"), ("NMPC-adapt", "0.3"), ("iNMPC", "tab:blue"), ("RL", "tab:green")):
            r = summary["rows"].get(m, {}).get("regret", [None] * len(values))[i]
            if r is not None:
                lowest = min(lowest, r)
                label = {"NMPC": "NMPC (frozen)", "iNMPC": "iNMPC (frozen)", "RL": "RL (nominal policy)"}.get(m, m)
                ax.axhline(r, color=c, ls="--", lw=1.0, label=label)
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_xlabel("plant samples learned from")
        ax.set_ylabel("regret of the evaluation episode")
        ax.set_yscale("symlog", linthresh=1.0)
        if lowest >= 0:
            ax.set_ylim(bottom=0.0)
        ax.set_title(f"{summary['problem']}: {summary['knob']} = {v:g}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    meta = {"Software": "ocrl mismatch"}
    if provenance is not None:
        meta["Description"] = json.dumps(provenance, default=str)
    return save_figure(fig, path, metadata=meta)


def learning_table(summary: dict[str, Any]) -> list[str]:
    """Markdown lines: per learning method and value, the final regret per seed, mean and spread,
    the cut of the frozen NMPC's regret, the samples, the fallbacks and the wall time."""
    methods = _learning_methods(summary)
    if not methods:
        return []
    frozen = summary["rows"].get("NMPC", {}).get("regret")
    lines = ["", "Methods that learn on the plant (final evaluation episode; spread = min..max over seeds):", "",
             "| method | value | samples | regret per seed | mean | spread | cut of frozen NMPC's regret | "
             "fallbacks | wall s per seed |", "|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        col = summary["rows"][m]
        for i, v in enumerate(summary["values"]):
            finals = [c["regret"][-1] if c["regret"] else None for c in col["curves"][i]]
            ok = [r for r in finals if r is not None]
            mean = float(np.mean(ok)) if ok else None
            cut = "-"
            if mean is not None and frozen and frozen[i] is not None and frozen[i] > 0:
                cut = f"{1 - mean / frozen[i]:.0%}"
            spread = f"{min(ok):.3g}..{max(ok):.3g}" if ok else "-"
            fb = col["fallbacks"][i]
            lines.append(f"| {m} | {v:g} | {_fmt(col['samples'][i])} | "
                         + ", ".join(_fmt(r, 3) for r in finals) + f" | {_fmt(mean, 3)} | {spread} | {cut} | "
                         + ("-" if fb is None else ", ".join(str(x) for x in fb)) + " | "
                         + ", ".join(f"{x:.0f}" for x in col["wall_s"][i]) + " |")
    return lines


def plot_regret(summary: dict[str, Any], path: str | Path, provenance: dict | None = None) -> Path:
    """Regret against the knob on a log axis (95 % bands for several seeds); values where OC found
    no solution are shaded grey, values where OC's solution does not reach the goal hatched red,
    points whose closed loops did not reach the goal drawn hollow; the models' nominal value is
    marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    v = np.asarray(summary["values"], float)
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    drawn = missed = False
    biggest = max([abs(r) for m in summary["methods"] for r in summary["rows"][m]["regret"] if r is not None] or [1.0])
    for m in summary["methods"]:
        if m == "OC":
            continue
        col = summary["rows"][m]
        y = np.array([np.nan if r is None else r for r in col["regret"]], float)
        color, ls, marker = _STYLE.get(m, ("gray", "-", "."))
        ax.plot(v, y, color=color, ls=ls, marker=marker, label=m)
        reached = np.array([r is None or r >= 1 for r in col.get("reached", [None] * len(v))])
        if not reached.all():
            ax.plot(v[~reached], y[~reached], color=color, ls="none", marker=marker, mfc="white", ms=8)
            missed = True
        drawn |= bool(np.any(np.isfinite(y)))
        lo = np.array([np.nan if r is None else r for r in col["ci_low"]], float)
        hi = np.array([np.nan if r is None else r for r in col["ci_high"]], float)
        if np.any(np.isfinite(lo)):
            ax.fill_between(v, lo, hi, color=color, alpha=0.15, lw=0)
    for x, ok in zip(v, summary["oc_converged"], strict=True):
        if not ok:
            ax.axvspan(x - 0.5 * _spacing(v), x + 0.5 * _spacing(v), color="0.85", lw=0)
    unreached = [x for x, ok in zip(v, summary.get("oc_reached", [None] * len(v)), strict=True) if ok is False]
    for i, x in enumerate(unreached):
        ax.axvspan(x - 0.5 * _spacing(v), x + 0.5 * _spacing(v), facecolor="none",
                   edgecolor=(0.84, 0.15, 0.16, 0.35), hatch="//", lw=0,
                   label="OC does not reach the goal: regret not meaningful" if i == 0 else None)
    if missed:
        ax.plot([], [], ls="none", marker="o", mfc="white", color="0.3", label="hollow: did not reach the goal")
    if summary.get("nominal") is not None:
        ax.axvline(summary["nominal"], color="black", lw=0.8, ls="--", label="model's value")
    if drawn:  # logarithmic beyond +-REGRET_FLOOR, linear inside (a closed loop may beat a local OC)
        ax.set_yscale("symlog", linthresh=max(REGRET_FLOOR, 1e-5 * biggest))
    ax.set_xlabel(summary["knob"] + " of the plant")
    ax.set_ylabel("regret (cost - OC cost with the plant's value)")
    title = f"{summary['problem']}: regret against {summary['knob']}"
    if unreached:
        title += "\n(OC does not reach the goal at the hatched values)"
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    meta = {"Software": "ocrl mismatch"}
    if provenance is not None:
        meta["Description"] = json.dumps(provenance, default=str)
    return save_figure(fig, path, metadata=meta)


def _spacing(v: np.ndarray) -> float:
    return float(np.min(np.diff(v))) if v.size > 1 else 1.0


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}g}"


def write_report(summary: dict[str, Any], path: str | Path) -> Path:
    """``report.md``: the regret table, failed steps and violations per method, the estimates."""
    values = summary["values"]
    lines = [f"# Mismatch study: {summary['problem']}, knob `{summary['knob']}`", ""]
    if summary.get("nominal") is not None:
        lines.append(f"The controllers' model has {summary['knob']} = {summary['nominal']:g}; the plant has the "
                     "value of each column. Regret = the closed loop's trajectory cost minus OC's with the "
                     "plant's value.")
    else:
        lines.append("The plant option is not in any model; OC (the baseline) is the nominal model's optimum, so "
                     "a regret may be negative.")
    if summary["estimate"]:
        lines.append(f"The adaptive methods estimate {', '.join(summary['estimate'])} with MHE.")
    w = summary.get("weights")
    if w:
        lines += ["", f"The task: from x0 = {_vec(w['x0'])} to the goal {_vec(w['goal'])} in {w['horizon']:g} s "
                  f"(dt {w['dt']:g} s, discount {w['gamma']:g}), stage cost (x - goal)' diag(q) (x - goal) + u' "
                  f"diag(r) u with q = {_vec(w['q'])}, r = {_vec(w['r'])}; |u| <= {_vec(w['u_max'])}"
                  + (f"; the RTI methods predict {w['rti_horizon']:g} s" if w.get("rti_horizon") else "") + ". "
                  f"A run *reached the goal* when its final state is within {w['goal_tol']:g} of the goal in every "
                  f"state (angles wrapped), and *settled* when it stayed there over its last {w['settle_window']:g} s."]
    warnings = summary.get("warnings") or []
    if warnings:
        lines += ["", "**Warnings: tasks that failed, whatever the solvers reported.**", ""]
        lines += [f"- **{w}**" for w in warnings]
    lines += ["", "| method | " + " | ".join(f"{v:g}" for v in values) + " |",
              "|---|" + "---|" * len(values)]
    oc_reached = summary.get("oc_reached") or [None] * len(values)
    lines.append("| OC cost | " + " | ".join(
        ("no solution" if c is None else _fmt(c) + (" (does not reach the goal)" if ok is False else ""))
        for c, ok in zip(summary["oc_cost"], oc_reached, strict=True)) + " |")
    for m in summary["methods"]:
        if m == "OC":
            continue
        col = summary["rows"][m]
        cells = []
        for i in range(len(values)):
            r = col["regret"][i]
            txt = _fmt(r)
            if col["failures"][i]:
                txt += f" ({col['failures'][i]} failed)"
            if col["violation_samples"][i]:
                txt += " [bounds violated]"
            reached, settled = (col.get(k, [None] * len(values))[i] for k in ("reached", "settled"))
            if reached is not None and reached < 1:
                txt += " (did not reach the goal)" if reached == 0 else f" ({1 - reached:.0%} did not reach the goal)"
            elif settled is not None and settled < 1:
                txt += " (not settled)"
            cells.append(txt)
        lines.append(f"| {m} regret | " + " | ".join(cells) + " |")
    for m in summary["methods"]:
        hats = summary["rows"][m]["p_hat_final"]
        if any(h is not None for h in hats):
            lines.append(f"| {m} final estimate | " + " | ".join("-" if h is None else ", ".join(f"{x:.4g}" for x in h)
                                                                 for h in hats) + " |")
    for m in summary["methods"]:
        errs = summary["rows"][m]["final_error"]
        if any(e is not None for e in errs):
            lines.append(f"| {m} final distance to goal | " + " | ".join(_fmt(e, 3) for e in errs) + " |")
    negative = [m for m in summary["methods"] if any(r is not None and r < 0 for r in summary["rows"][m]["regret"])]
    if negative:
        lines += ["", f"Negative regrets ({', '.join(negative)}): the closed loop found a cheaper trajectory than OC, "
                  "whose multistart solution there is a local optimum of the OCP."]
    if summary.get("break_even"):
        lines += ["", "RL's regret is first below the frozen NMPC's at: "
                  + ", ".join(f"{m}: {'nowhere' if b is None else f'{b:g}'}" for m, b in summary["break_even"].items())]
    lines += learning_table(summary)
    if _learning_methods(summary):
        lines += ["", "![learning curves](learning.png)"]
    if summary.get("failed_cells"):
        lines += ["", "Cells that raised (not in the table):"]
        lines += [f"- {f['cell']}: {f['error']}" for f in summary["failed_cells"]]
    lines += ["", "![regret](regret.png)", ""]
    return write_atomic(path, "\n".join(lines).encode())
