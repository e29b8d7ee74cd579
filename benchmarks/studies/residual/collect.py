"""Gather ``ocrl mismatch`` study folders into one record: per problem the baseline, each method's
final regret per seed (mean, spread), the cut of the frozen NMPC's regret, the learning curves and
the wall times; each study's learning figure is drawn beside it (``<problem>_learning.png``,
``<problem>_<folder>_learning.png`` when the folder is not named after the problem).

    python -m ocrl.benchmarks.studies.residual.collect results/residual/cart_pendulum \
        results/residual/acrobot --out benchmarks/records/residual_mismatch
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.benchmarks.mismatch.report import plot_learning
from ocrl.io import write_json

__all__ = ["collect", "main"]


def _stats(xs: list[float]) -> dict[str, Any]:
    ok = [float(x) for x in xs if x is not None]
    if not ok:
        return {"per_seed": xs, "mean": None, "min": None, "max": None, "std": None}
    return {"per_seed": xs, "mean": float(np.mean(ok)), "min": min(ok), "max": max(ok),
            "std": float(np.std(ok, ddof=1)) if len(ok) > 1 else 0.0}


def _second_half(curves: list[dict], frozen: float | None) -> dict[str, Any]:
    """The evaluation episodes of the second half of the budget, all seeds: their mean regret and
    how many kept more than half the frozen NMPC's regret (a failed / extra swing)."""
    late = [r for c in curves for n, r in zip(c["samples"], c["regret"], strict=True)
            if c["samples"] and n > 0.5 * max(c["samples"])]
    ok = [r for r in late if r is not None]
    bad = None if not frozen else sum(r is None or r > 0.5 * frozen for r in late)
    return {"episodes": len(late), "mean_regret": float(np.mean(ok)) if ok else None,
            "above_half_frozen": bad}


def collect(folder: str | Path) -> dict[str, Any]:
    """The record of one study folder (its ``summary.json`` and cells), knob value by knob value."""
    folder = Path(folder)
    s = json.loads((folder / "summary.json").read_text())
    out: dict[str, Any] = {"problem": s["problem"], "knob": s["knob"], "seeds": s["seeds"], "values": []}
    config = s["provenance"]["config"]
    out["settings"] = config["settings"]
    for i, v in enumerate(s["values"]):
        oc = s["oc_cost"][i]
        frozen = s["rows"].get("NMPC", {}).get("regret", [None] * len(s["values"]))[i]
        entry: dict[str, Any] = {"value": v, "oc_cost": oc, "methods": {}}
        for m in s["methods"]:
            if m == "OC":
                continue
            col = s["rows"][m]
            seeds = range(s["seeds"]) if "curves" in col or m == "RL" else (0,)
            cells = [folder / "cells" / f"{m}_v{round(float(v), 9):g}_s{k}.json" for k in seeds]
            runs = [json.loads(c.read_text()) for c in cells if c.exists()]
            regrets = [None if r.get("cost") is None or oc is None else float(r["cost"] - oc) for r in runs]
            st = _stats(regrets)
            rec = {"regret": st, "reached": col["reached"][i], "wall_s": [round(float(r["wall_s"]), 1) for r in runs]}
            if frozen and st["mean"] is not None and m != "NMPC":
                rec["cut_of_frozen_regret"] = 1.0 - st["mean"] / frozen
            if "curves" in col:
                rec["samples"] = col["samples"][i]
                rec["curves"] = col["curves"][i]
                rec["fallbacks"] = col["fallbacks"][i]
                rec["second_half"] = _second_half(col["curves"][i], frozen)
            entry["methods"][m] = rec
        out["values"].append(entry)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", help="ocrl mismatch study folders")
    ap.add_argument("--out", default="benchmarks/records/residual_mismatch")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"studies": [collect(f) for f in args.folders]}
    for f, st in zip(args.folders, record["studies"], strict=True):
        tag = f"{st['problem']}_{Path(f).name}" if Path(f).name != st["problem"] else st["problem"]
        summary = json.loads((Path(f) / "summary.json").read_text())
        plot_learning(summary, out / f"{tag}_learning.png", summary.get("provenance"))
        if (Path(f) / "regret.png").exists():
            shutil.copyfile(Path(f) / "regret.png", out / f"{tag}_regret.png")
        for e in st["values"]:
            print(f"{st['problem']} {st['knob']} = {e['value']:g}: OC cost {e['oc_cost']:.4g}")
            for m, r in e["methods"].items():
                g = r["regret"]
                cut = r.get("cut_of_frozen_regret")
                if g["mean"] is None:
                    print(f"  {m:20s} no finished run")
                    continue
                print(f"  {m:20s} regret mean {g['mean']:.3g} [{g['min']:.3g}, {g['max']:.3g}] per seed "
                      + ", ".join("-" if x is None else f"{x:.3g}" for x in g["per_seed"])
                      + ("" if cut is None else f"; cut {cut:.0%}")
                      + (f"; fallbacks {r['fallbacks']}" if r.get("fallbacks") else "")
                      + (f"; 2nd half: mean {r['second_half']['mean_regret']:.3g}, "
                         f"{r['second_half']['above_half_frozen']}/{r['second_half']['episodes']} above half the "
                         "frozen regret" if r.get("second_half", {}).get("mean_regret") is not None else "")
                      + f"; wall {r['wall_s']} s")
    write_json(out / "summary.json", record)
    print(f"record in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
