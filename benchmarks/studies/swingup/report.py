"""``report.md``: the thesis's Tables 3.2 and 3.3 and reference findings side by side with ours."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from ocrl.benchmarks.studies.swingup.methods import R2_KEYS, STOCHASTIC
from ocrl.benchmarks.studies.swingup.summary import THESIS, UPRIGHT_TOL
from ocrl.io import write_atomic
from ocrl.ocp.problems.swingup import SWINGUP

__all__ = ["write_report", "render_report"]

_R2_HEAD = ("s", "φ", "ṡ", "φ̇", "F_s")


def _f(v: float | None, fmt: str = ".3g") -> str:
    return "—" if v is None else format(v, fmt)


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def _mu(v: float | None) -> str:
    return "none in range" if v is None else f"{v:g}"


def _r2_rows(summary: dict[str, Any]) -> list[str]:
    r2 = summary.get("r2", {})
    lines = [
        "| Methods | source | " + " | ".join(_R2_HEAD) + " |",
        "| --- | --- | " + " | ".join("---:" for _ in _R2_HEAD) + " |",
    ]

    def line(name, src, vals):
        lines.append(f"| {name} | {src} | " + " | ".join(vals) + " |")

    specs = [
        ("“RL” - “OC”, R² mean trajectory", "RL mean trajectory", "RL", "mean_trajectory"),
        ("“RL” - “OC”, mean R²", "RL mean R2", "RL", "mean_r2"),
        ("“NMPC” - “OC”", "NMPC", "NMPC", "r2"),
        ("“iNMPC” - “OC”", "iNMPC", "iNMPC", "r2"),
    ]
    for label, tkey, m, field in specs:
        line(label, "thesis", [f"{THESIS['r2'][tkey][k]:.1f}" for k in R2_KEYS])
        ours = r2.get(m, {}).get(field)
        line(label, "ours", [_pct(ours[k]) if ours else "—" for k in R2_KEYS])
    for m in ("RL-adapt", "iNMPC-adapt", "NMPC-adapt"):
        if m in r2:
            field = "mean_trajectory" if m in STOCHASTIC else "r2"
            line(f"“{m}” - “OC”" + (", R² mean trajectory" if m in STOCHASTIC else ""), "ours (not in thesis)",
                 [_pct(r2[m][field][k]) for k in R2_KEYS])
    return lines


def _intervals(best: list[dict[str, Any]], key: str) -> str:
    runs: list[list] = []
    for b in best:
        m = b[key]
        if m is None:
            continue
        if runs and runs[-1][0] == m:
            runs[-1][2] = b["mu"]
        else:
            runs.append([m, b["mu"], b["mu"]])
    if not runs:
        return "—"
    return "; ".join(f"“{m}” for μ = {a:g}" + ("" if a == z else f"…{z:g}") for m, a, z in runs)


def _table33(summary: dict[str, Any]) -> list[str]:
    r2 = summary.get("r2", {})
    sim = None
    if "RL" in r2:
        sim = min(r2["RL"]["mean_r2"].values())
    best = summary.get("best", [])
    adaptive = Counter(b["adaptive"] for b in best if b["mu"] > 0 and b["adaptive"])
    e = summary.get("energy", {})
    rows = [
        ("Achieved similarity of “iNMPC” and “RL” methods on the ideal system (min over components of the "
         "mean R² of “RL”)", "more than 90.3 %", "—" if sim is None else f"more than {100 * sim:.1f} %"),
        ("Break-even point: the difference in energy consumed by ideal and noisy systems after which "
         "“RL-adapt” performance becomes better than “iNMPC”", "6.1 % (μ = 0.04)",
         "—" if e.get("pct") is None else f"{e['pct']:.1f} % (μ = {e['mu']:g})"),
        ("Best performing algorithm under parametric uncertainties (adaptive methods, most often lowest mean "
         "regret over μ > 0)", "“iNMPC-adapt”", f"“{adaptive.most_common(1)[0][0]}”" if adaptive else "—"),
        ("Best performing algorithm under structural uncertainties (among iNMPC, NMPC, RL, RL-adapt)",
         "“iNMPC” before the break-even point and “RL-adapt” after the break-even point",
         _intervals(best, "structural")),
    ]
    out = ["| Category | thesis | ours |", "| --- | --- | --- |"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return out


def _findings(summary: dict[str, Any]) -> list[str]:
    cross = summary["break_even"]["crossings"]
    fv = summary.get("first_violation_mu", {})
    out = ["| finding | thesis | ours |", "| --- | ---: | ---: |"]
    for name, label in (("RL-adapt vs iNMPC", "break-even: “RL-adapt” below “iNMPC” from μ ="),
                        ("RL vs iNMPC", "frozen “RL” below “iNMPC” from μ ="),
                        ("RL-adapt vs NMPC-adapt (better up to)", "“RL-adapt” below “NMPC-adapt” up to μ =")):
        c = cross[name]
        ours = c["ours"]
        if ours is None:
            txt = "not found"
        elif "mu_interp" in ours:
            txt = f"{ours['mu']:g}" + (f" (interpolated {ours['mu_interp']:.3f})" if ours["mu_interp"] is not None
                                       else " (already at the first μ)")
        else:
            txt = f"{ours['mu']:g}" + (" (throughout the range)" if ours["throughout"] else "")
        out.append(f"| {label} | {c['thesis_mu']:g} | {txt} |")
    for m, t in THESIS["first_violation_mu"].items():
        if m in fv:
            out.append(f"| “{m}” first violates the cart limits at μ = | {t:g} | {_mu(fv[m])} |")
    reg = summary["regret"]
    for m in ("iNMPC-adapt", "NMPC-adapt"):
        if m in reg:
            vals = [v for v in reg[m]["mean"] if v is not None]
            if vals:
                out.append(f"| “{m}” regret over μ (min … max) | flat | {min(vals):.3g} … {max(vals):.3g} |")
    return out


def _task_warnings(summary: dict[str, Any]) -> list[str]:
    """Bold warnings where OC or a controller did not swing up, whatever its solver reported (the RL
    methods' budget is discussed with the break-even point)."""
    rates, mus, out = summary.get("swing_up_rate", {}), summary["mu"], []
    for m in summary["methods"]:
        if m in STOCHASTIC:
            continue
        bad = [f"{mu:g}" for mu, r in zip(mus, rates.get(m) or [], strict=False) if r is not None and r < 1]
        if not bad:
            continue
        if m == "OC":
            out.append(f"**OC did not reach the goal (the pendulum upright) at μ = {', '.join(bad)}: regrets against "
                       "it are not meaningful there.**")
        else:
            out.append(f"**“{m}” did not swing up at μ = {', '.join(bad)}** (its cells there end with the pendulum "
                       f"more than {UPRIGHT_TOL:g} rad from upright), though its regret is counted.")
    return [*out, ""] if out else []


def _regret_table(summary: dict[str, Any]) -> list[str]:
    ms = [m for m in summary["methods"] if m != "OC"]
    rates = summary.get("swing_up_rate", {})
    out = ["| μ | " + " | ".join(ms) + " |", "| ---: | " + " | ".join("---:" for _ in ms) + " |"]
    for i, mu in enumerate(summary["mu"]):
        cells = []
        for m in ms:
            c = summary["regret"][m]
            if c["n_cells"][i] == 0:
                cells.append("—")
                continue
            s = _f(c["mean"][i]) if c["mean"][i] is not None else "not drawn"
            if c["ci_low"][i] is not None:
                s += f" [{_f(c['ci_low'][i])}, {_f(c['ci_high'][i])}]"
            if c["n_violated"][i]:
                s += f" ({c['n_violated'][i]}/{c['n_cells'][i]} violated)"
            rate = (rates.get(m) or [None] * len(summary["mu"]))[i]
            if rate is not None and rate < 1:
                s += " (not upright)" if rate == 0 else f" ({1 - rate:.0%} not upright)"
            cells.append(s)
        out.append(f"| {mu:g} | " + " | ".join(cells) + " |")
    return out


def _why(summary: dict[str, Any]) -> list[str]:
    cfg = summary.get("config", {})
    be = summary["break_even"]
    reg = summary["regret"]
    mus = summary["mu"]
    lines = [
        "The break-even point is where the regret of the frozen “iNMPC”, which grows with the model-plant "
        "mismatch, reaches the regret of “RL-adapt”, which at small μ is set by how close the learned policy "
        "gets to OC. It therefore moves with both curves, and ours differ from the thesis's for these reasons:",
        "",
        f"- **RL algorithm and budget.** The thesis learned 2·10⁵ episodes (2·10⁷ steps) with a tile-coding "
        f"actor-critic and adapted for 5 % more; we train `{cfg.get('rl_algo')}` for {cfg.get('rl_steps')} steps "
        f"{_schedule_note(cfg)}per seed with {cfg.get('seeds')} seed(s) and adapt for {cfg.get('adapt_fraction')} "
        "of that; our learner "
        "trains from exploring starts grown from upright to the whole circle (a start-state curriculum) with a "
        "decaying learning rate and a replay buffer that also holds every transition's mirror image, and keeps "
        "the best of its policies assessed by their own task cost from the hanging start; RL-adapt restarts the "
        "decay and keeps its starting policy unless it finds a cheaper one on the new system "
        "(`benchmarks/studies/swingup/rl.py`). Its swing-up is about as cheap as OC's (regret ~1 of the 11.7 "
        "that hanging costs) but can take a different cart path, which R² measures and the regret does not. A policy "
        "closer to OC lowers RL-adapt's regret and moves the break-even to smaller μ; a weaker policy moves it "
        "to larger μ or removes it.",
        "- **The NMPC implementation.** Our iNMPC and RTI NMPC (multiple shooting, IPOPT / RTI with the "
        "project's QP backends, Pinocchio plant instead of RBDL) react to the unknown friction with their own "
        "regret curve; where our frozen NMPC loses less than the thesis's, the break-even comes later.",
        f"- **Grid and statistics.** The μ grid has step {_step(mus)} here, so a crossing is located only to "
        "that resolution (the interpolated value is also given); with few seeds the RL means have wide "
        "confidence intervals, and cells that violate the cart limits are left out of the means.",
        "- **The energy measure** is ad hoc in the thesis (not defined there); ours is defined below, so the "
        "percentage is comparable only in spirit.",
    ]
    rates = summary.get("swing_up_rate", {})
    for m in ("RL", "RL-adapt"):
        r0 = (rates.get(m) or [None])[0]
        if r0 is not None and r0 < 0.5:
            lines += ["", f"**“{m}” has not learned the swing-up at this budget:** only {r0:.0%} of its runs at "
                      f"μ = {mus[0]:g} end upright (regret there {_f(reg[m]['mean'][0])}; hanging still is 11.98 "
                      "above OC). Any crossing with it below is where the frozen NMPC's regret grows past that "
                      "of a policy that hardly swings up — not the thesis's break-even, which needs an RL "
                      "policy close to OC. More RL steps (profile `paper`, or `--rl-steps`) are needed."]
            break
    if be["mu"] is None:
        if "RL-adapt" in reg and "iNMPC" in reg:
            lines += ["", "**In this run no break-even point was found:** “RL-adapt”'s mean regret stays above "
                      "“iNMPC”'s over the whole μ range (or one of the curves is missing), which points to an RL "
                      "budget too small for the learned policy to come close to OC."]
        else:
            lines += ["", "**This run did not include both “RL-adapt” and “iNMPC”, so no break-even point "
                      "could be computed.**"]
    else:
        i = mus.index(be["mu"])
        lines += ["", f"In this run, at μ = {be['mu']:g} “RL-adapt” has mean regret "
                  f"{_f(reg['RL-adapt']['mean'][i])} and “iNMPC” {_f(reg['iNMPC']['mean'][i])} (thesis: break-even "
                  f"at 0.04)."]
    return lines


def _step(mus: list[float]) -> str:
    if len(mus) < 2:
        return "— (one value)"
    return f"{min(b - a for a, b in zip(mus, mus[1:], strict=False)):g}"


def render_report(summary: dict[str, Any]) -> str:
    """The Markdown text of ``report.md`` for a ``summary.json`` dict."""
    cfg = summary.get("config", {})
    prov = summary.get("provenance", {})
    wall = summary.get("wall_s", {})
    e = summary.get("energy", {})
    lines = [
        f"# Break-even regret study — profile `{summary.get('profile')}`",
        "",
        f"Methods {', '.join(summary['methods'])}; μ = {', '.join(f'{m:g}' for m in summary['mu'])}; "
        f"{cfg.get('seeds')} seed(s) for the stochastic methods (RL, RL-adapt, the learned NMPC; OC and the "
        "other NMPC methods are deterministic without noise and run once, seed 0). "
        f"Cells: {summary.get('cells', {}).get('finished')} finished of "
        f"{summary.get('cells', {}).get('planned')} planned, {summary.get('cells', {}).get('failed')} failed."
        + ("" if summary.get("complete") else " **The study is incomplete: rerun the same command to finish it.**"),
        "",
        f"Wall time of this invocation: {_f(wall.get('run'), '.1f')} s; of all {wall.get('invocations')} "
        f"invocation(s) on this folder {_f(wall.get('all_runs'), '.1f')} s; summed cell time "
        f"{_f(wall.get('cells_total'), '.1f')} s, RL training {_f(wall.get('training_all_runs'), '.1f')} s. "
        "Figures: `regret.png` (Fig. 3.4), `trajectories.png` (Fig. 3.3)"
        + (", `learning.png` (the learned methods' learning curves)." if summary.get("learning") else "."),
        "",
        *_task_warnings(summary),
        "## Table 3.2 — similarity to OC at μ = 0 (R², %)",
        "",
        *_r2_rows(summary),
        "",
        "## Table 3.3 — summary of results",
        "",
        *_table33(summary),
        "",
        "## Reference findings (Ch. 3.6, Fig. 3.4)",
        "",
        *_findings(summary),
        "",
        "## Why our break-even point differs from the thesis's 0.04",
        "",
        *_why(summary),
        "",
        "## Mean regret per method and μ (95 % confidence interval for RL methods)",
        "",
        *_regret_table(summary),
        "",
        *_learned_rows(summary),
        "## Definitions",
        "",
        "- Trajectory cost (3.6) 𝓛 = Σ γ^i L(x_i, u_i) T_s; regret = 𝓛_method − 𝓛_OC(μ), OC re-solved with "
        "the true μ (so OC's regret is 0).",
        f"- The weights every cell is scored with: L(x, u) = x' W x + u' V u with W = diag("
        f"{', '.join(f'{w:g}' for w in SWINGUP.W.diagonal())}), V = {SWINGUP.V[0, 0]:g}, γ = {SWINGUP.gamma:g}, "
        f"T_s = {SWINGUP.dt:g} s, from x0 = [0, π, 0, 0] over {SWINGUP.horizon:g} s.",
        f"- A run *swings up* when it ends with the pendulum within {UPRIGHT_TOL:g} rad of upright (angle wrapped); "
        "“not upright” in the regret table marks the share of a method's cells that did not.",
        "- A cell *violates* when any sample leaves the cart limits |s| ≤ 2.4 m; such cells are left out of the "
        "mean regret (the thesis does not draw them) and counted separately.",
        "- Mean and 95 % confidence interval of the mean with Student's t distribution over the seeds.",
        "- R² = 1 − Σ(ζ − ζ_OC)² / Σ(ζ − mean ζ)² per component, the mean taken over the method's trajectory "
        "(the thesis's formula); for RL both of the mean trajectory over seeds and the mean over seeds.",
        f"- Energy: {e.get('definition')}. Here E(0) = {_f(e.get('E0'), '.4g')}, "
        f"E(μ*) = {_f(e.get('E_mu'), '.4g')} (J); at the thesis's break-even μ = 0.04 our measure gives "
        f"{_f(e.get('pct_at_thesis_mu'), '.1f')} % (thesis: 6.1 %).",
        "",
        "## Provenance",
        "",
        "```json",
        json.dumps({"config": cfg, "versions": prov.get("versions"), "git_commit": prov.get("git_commit"),
                    "python": prov.get("python"), "platform": prov.get("platform"),
                    "time_utc": prov.get("time_utc")}, indent=2),
        "```",
        "",
    ]
    return "\n".join(lines)


def _learned_rows(summary: dict[str, Any]) -> list[str]:
    """The learned methods per mu: final evaluation regret over the seeds, against NMPC-adapt's
    (the "within 2x" criterion) and frozen NMPC's."""
    learning = summary.get("learning") or {}
    if not learning:
        return []
    lines = ["## NMPC on a learned model (not in the thesis)", "",
             "Final evaluation episode (no exploration) after the residual was learned on the plant at that μ; "
             "mean, median and range over the seeds; ratio = mean / NMPC-adapt's regret (the 2x criterion); "
             "cut = 1 − mean / frozen NMPC's regret; fallbacks = rounds whose fit the gate refused. "
             "Learning curves: `learning.png`, `learning/*.json`.", "",
             "| method | μ | mean | median | min – max | seeds | ratio to NMPC-adapt | cut vs NMPC | fallbacks |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for m, per_mu in learning.items():
        for key, c in per_mu.items():
            fb = [f for f in c["fallbacks"] if f is not None]
            cut = "—" if c["cut_vs_nmpc"] is None else f"{100 * c['cut_vs_nmpc']:.1f} %"
            lines.append(f"| {m} | {key} | {_f(c['mean'])} | {_f(c['median'])} | {_f(c['min'])} – {_f(c['max'])} | "
                         f"{len(c['seeds'])} | {_f(c['ratio_to_nmpc_adapt'])} | {cut} | {sum(fb)} |")
    return [*lines, ""]


def write_report(summary: dict[str, Any], path: str | Path) -> Path:
    """Write :func:`render_report` to ``path``."""
    path = Path(path)
    write_atomic(path, render_report(summary).encode())
    return path


def _schedule_note(cfg: dict) -> str:
    """``"(a M-step schedule stopped there) "`` when the profile stops its learner early."""
    plan = cfg.get("rl_schedule_steps")
    return f"(a {plan}-step schedule stopped there) " if plan else ""
