"""Regret against the plant's joint damping on the acrobot: OC, NMPC and adaptive NMPC.

A mismatch study (``ocrl.benchmarks.mismatch``) on example-robot-data's double pendulum driven
at joint2: the controllers' model keeps the URDF's damping (0.05 N m s/rad), the plant's takes
each value; each method swings the plant up from hanging and is scored against OC with the
plant's damping. Finished cells are kept in ``--out`` and a second call resumes. The same study
from the command line:

    ocrl mismatch --problem acrobot --knob damping:joint2 --values 0:0.1:0.025

    python examples/acrobot_regret.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse

from ocrl.benchmarks.mismatch import get_problem, parse_values, run_mismatch


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two damping values and the RTI methods only")
    ap.add_argument("--out", default="results/examples/acrobot_regret")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    if args.quick:
        values, methods = (0.05, 0.1), ("OC", "NMPC", "NMPC-adapt")
    else:
        values, methods = parse_values("0:0.1:0.025"), ("OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt")
    summary = run_mismatch(get_problem("acrobot"), "damping:joint2", values, args.out, methods=methods,
                           workers=args.workers)
    for m in methods[1:]:
        print(f"{m:12s} regret " + "  ".join(f"{v:g}: {r:.3g}" for v, r in zip(values, summary["rows"][m]["regret"],
                                                                         strict=True)))
    print(f"regret plot: {args.out}/regret.png, table: {args.out}/report.md")
    return summary


if __name__ == "__main__":
    main()
