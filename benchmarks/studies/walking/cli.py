"""The walking study's command: ``ocrl explore``."""

from __future__ import annotations

import argparse
from pathlib import Path

from ocrl.benchmarks.cli_args import finite_float

__all__ = ["add_parsers"]


def _cmd_explore(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.walking.study import EXTRA_COLUMNS, TABLE_COLUMNS, ExploreConfig, exploration_study

    if args.steps < 1 or args.seeds < 1:
        raise ValueError("--steps and --seeds must be >= 1")
    cfg = ExploreConfig(steps=args.steps, episode_seconds=args.episode_seconds)
    res = exploration_study(
        args.out, strategies=args.strategy, seeds=args.seeds, cfg=cfg, workers=args.workers, dask=args.dask
    )
    out = Path(args.out)
    print(f"wrote {out / 'explore.csv'}, {out / 'explore.json'} and {out / 'explore.png'}")

    def fmt(v):
        mean, ci = v
        if mean is None:
            return "-"
        return f"{mean:.3g}" + ("" if ci is None else f" +-{ci:.2g}")

    cols = (*TABLE_COLUMNS, *EXTRA_COLUMNS)
    print(f"{'strategy':9s} " + " ".join(f"{c:>16s}" for c in cols) + "   (thesis Table 2.2 below each)")
    for name, e in res["table"].items():
        print(f"{name:9s} " + " ".join(f"{fmt(e[c]):>16s}" for c in cols))
        if e["thesis"]:
            print(f"{'  thesis':9s} " + " ".join(f"{fmt(e['thesis'][c]):>16s}" for c in TABLE_COLUMNS))
    if res["orderings"]:
        print("thesis orderings reproduced:", res["orderings"])
    return 1 if res["failures"] else 0


def add_parsers(sub) -> None:
    """Register the study's commands on the ``ocrl`` sub-parsers."""
    p_ex = sub.add_parser(
        "explore", help="exploration strategies' hardware damage while SARSA learns Leo walking (Ch. 2, Table 2.2)"
    )
    p_ex.add_argument("--strategy", nargs="+", default=None,
                      help="greedy egreedy pada pada2 ou epada eou oupada acou (default: all)")
    p_ex.add_argument("--steps", type=int, default=100_000,
                      help="learning steps per cell (0.033 s each; authors: 10^6)")
    p_ex.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 per strategy (thesis: 50)")
    p_ex.add_argument("--episode-seconds", type=finite_float, default=25.0, help="episode length (Ch. 2: 25 s)")
    p_ex.add_argument("--workers", type=int, default=1, help="cells run side by side (local process pool)")
    p_ex.add_argument("--dask", default=None, metavar="ADDRESS", help="run the cells on this Dask scheduler")
    p_ex.add_argument("--out", default="results/explore", help="result folder (finished cells are kept)")
    p_ex.set_defaults(func=_cmd_explore)
