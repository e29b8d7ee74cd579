"""The difference-model study's command: ``ocrl diffmodel``."""

from __future__ import annotations

import argparse
from pathlib import Path

from ocrl.benchmarks.cli_args import finite_float

__all__ = ["add_parsers"]


def _cmd_diffmodel(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.diffmodel.study import diffmodel_study
    from ocrl.learning.diffmodel import DiffModelConfig

    kw = {"system": args.system, "budget": args.budget}
    if args.preset == "thesis-ddpg":
        from ocrl.benchmarks.studies.diffmodel.study import THESIS_DDPG

        kw.update(THESIS_DDPG)
    for name in ("pretrain_steps", "iterations", "retrain_steps", "eval_every", "algo", "pretrain_target",
                 "pretrain_attempts"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    res = diffmodel_study(args.out, DiffModelConfig(**kw), seeds=args.seeds, workers=args.workers, dask=args.dask)
    out = Path(args.out)
    print(f"wrote {out / 'diffmodel.json'}, {out / 'diffmodel.csv'} and {out / 'diffmodel.png'}")
    print(f"true-system samples to reach return {res['target_return']:g} (mean +- 95 % CI over the seeds that did):")
    for m, e in res["methods"].items():
        s = e["samples_to_target"]
        half = "" if s["ci95"] is None else f" +-{s['ci95']:.0f}"
        txt = "not reached" if not s["n"] else f"{s['mean']:.0f}" + half
        thesis = f"   (thesis {e['thesis_samples']})" if e["thesis_samples"] else ""
        print(f"  {m:10s} {txt:>16s} in {s['n']}/{s['of']} seeds{thesis}")
    red = res["mse_reduction"]
    if red.get("n"):
        print(f"difference model: MSE reduced by {100 * red['mean']:.1f} % (thesis 99.8 % on the pendulum)")
    return 1 if res["failures"] else 0


def add_parsers(sub) -> None:
    """Register the study's commands on the ``ocrl`` sub-parsers."""
    p_dm = sub.add_parser(
        "diffmodel", help="difference-model RL against warm and cold start on the true system (Ch. 5, Table 5.2)"
    )
    p_dm.add_argument("--system", choices=["inverted_pendulum", "leo_walk"], default="inverted_pendulum")
    p_dm.add_argument("--budget", type=int, default=90_000, help="true-system samples of the warm and cold baselines")
    p_dm.add_argument("--seeds", type=int, default=3)
    p_dm.add_argument("--algo", choices=["td3", "ddpg", "sac"], default=None, help="default sac")
    p_dm.add_argument("--preset", choices=["thesis-ddpg"], default=None,
                      help="the thesis's DDPG and OU noise (Ch. 5.5.3) for all methods; other flags still apply")
    p_dm.add_argument("--pretrain-steps", type=int, default=None, help="steps on the idealised model (default 40k)")
    p_dm.add_argument("--pretrain-target", type=finite_float, default=None,
                      help="pre-train again (new seed) until the return on the idealised model reaches this")
    p_dm.add_argument("--pretrain-attempts", type=int, default=None, help="at most this many pre-trainings (default 1)")
    p_dm.add_argument("--iterations", type=int, default=None, help="difference-model iterations (default 3)")
    p_dm.add_argument("--retrain-steps", type=int, default=None,
                      help="policy steps on the augmented model per iteration")
    p_dm.add_argument("--eval-every", type=int, default=None, help="true samples between assessments (default 3750)")
    p_dm.add_argument("--workers", type=int, default=1, help="seeds run side by side")
    p_dm.add_argument("--dask", default=None, metavar="ADDRESS")
    p_dm.add_argument("--out", default="results/diffmodel")
    p_dm.set_defaults(func=_cmd_diffmodel)
