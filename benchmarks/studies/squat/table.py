"""Our Table 4.1 beside the thesis's: NMPC on the ideal and the Coulomb plant, and trained
compensators (run directories of ``ocrl squat --controller cal|mpml``), each tested by one
deterministic 15 s episode from either setpoint.

Columns: squats (mean of the two starts), L_up and L_low (mean), RMSE of the leg angles against
NMPC on the ideal plant from the same start, and L relative to ideal NMPC's - the thesis's L has
another scale (see :class:`ocrl.ocp.problems.squat.LeoSquatTask`), so the ratios are what compare.

``python -m ocrl.benchmarks.studies.squat.table [--runs DIR ...] [--out FILE.json]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ocrl.io import provenance

STARTS = ("lower", "upper")


def _row(results: list, refs: list) -> dict:
    from ocrl.benchmarks.studies.squat.episode import squat_rmse

    return {
        "squats": float(np.mean([r.squats for r in results])),
        "L_up": float(np.nanmean([r.L_up for r in results])),
        "L_low": float(np.nanmean([r.L_low for r in results])),
        "rmse": float(np.mean([squat_rmse(r, ref) for r, ref in zip(results, refs, strict=True)])),
        "falls": int(sum(r.fell for r in results)),
        "violations": int(sum(r.violations["support"] + r.violations["joint_limits"] for r in results)),
    }


def squat_table(runs: list[str | Path] = (), plant: str = "coulomb") -> dict:
    """Rows of NMPC (ideal, ``plant``) and of each trained run (tested on ``plant``)."""
    from ocrl.benchmarks.studies.squat.episode import THESIS_TABLE_4_1, run_squat
    from ocrl.benchmarks.studies.squat.rl import evaluate_compensator
    from ocrl.learning.sb3 import load_config
    from ocrl.ocp.problems.squat import squat_nmpc, squat_system

    system = squat_system()
    nmpc = squat_nmpc(system=system)
    ideal = [run_squat(nmpc, "ideal", system=system, start=s) for s in STARTS]
    rows = [{"method": "NMPC", "plant": "ideal", **_row(ideal, ideal), "thesis": THESIS_TABLE_4_1["nmpc_ideal"]}]
    real = [run_squat(nmpc, plant, system=system, start=s) for s in STARTS]
    thesis_real = THESIS_TABLE_4_1.get(f"nmpc_{plant}")
    rows.append({"method": "NMPC", "plant": plant, **_row(real, ideal), "thesis": thesis_real})
    for run in runs:
        cfg = load_config(run)
        mode, gamma = cfg.env_kwargs["mode"], cfg.hyperparams.get("gamma")
        res = [evaluate_compensator(run, plant=plant, start=s, rmse=False)["result"] for s in STARTS]
        key = f"cal_g{gamma:g}_{plant}" if mode == "cal" else f"{mode}_{plant}"
        safety = Path(run) / "safety.json"
        rows.append({
            "method": f"{mode.upper()} gamma={gamma:g}", "plant": plant, "run": str(run), "train_steps": cfg.steps,
            **_row(res, ideal), "thesis": THESIS_TABLE_4_1.get(key),
            "training_safety": json.loads(safety.read_text()) if safety.exists() else None,
        })
    ref_up, ref_low = rows[0]["L_up"], rows[0]["L_low"]
    t_up, t_low = THESIS_TABLE_4_1["nmpc_ideal"]["L_up_x10"], THESIS_TABLE_4_1["nmpc_ideal"]["L_low_x10"]
    for r in rows:
        r["L_up_rel"], r["L_low_rel"] = r["L_up"] / ref_up, r["L_low"] / ref_low
        if r["thesis"]:
            r["thesis_L_up_rel"] = r["thesis"]["L_up_x10"] / t_up
            r["thesis_L_low_rel"] = r["thesis"]["L_low_x10"] / t_low
    for r in rows:
        if r.get("training_safety"):
            r["training_safety"].pop("history", None)  # the totals suffice here
    return {"rows": rows}


def markdown(table: dict) -> str:
    """The rows as a Markdown table (ours / thesis)."""
    lines = [
        "| method | plant | squats (thesis) | L_up / ideal NMPC (thesis) | L_low / ideal NMPC (thesis) | RMSE rad |",
        "|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        t = r.get("thesis") or {}

        def pair(ours, theirs, fmt):
            return f"{ours:{fmt}}" + (f" ({theirs:{fmt}})" if theirs is not None else "")

        lines.append(
            f"| {r['method']} | {r['plant']} | {pair(r['squats'], t.get('squats'), '.2g')} | "
            f"{pair(r['L_up_rel'], r.get('thesis_L_up_rel'), '.2f')} | "
            f"{pair(r['L_low_rel'], r.get('thesis_L_low_rel'), '.2f')} | {r['rmse']:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="*", default=[], help="run directories of trained compensators")
    ap.add_argument("--plant", default="coulomb")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    table = squat_table(args.runs, args.plant)
    table["provenance"] = provenance(vars(args))
    from ocrl.io import jsonable

    text = json.dumps(jsonable(table), indent=2, default=float)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(markdown(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
