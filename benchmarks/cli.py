"""The ``ocrl`` command line: the models' commands here, each study's from its folder
(``benchmarks/studies/<study>/cli.py``)."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main", "build_parser"]


def _cmd_models_list(args: argparse.Namespace) -> int:
    from ocrl import models

    for name in models.list_systems():
        print(models.get_system(name))
    return 0


def _models_check(args: argparse.Namespace) -> int:
    from ocrl import models
    from ocrl.models.check import model_twin_errors, twin_errors
    from ocrl.models.robots import load_example_robot

    names = args.systems or models.list_systems()
    report = {"tolerance": args.tol, "samples": args.samples, "seed": args.seed, "systems": {}}
    ok = True
    for name in names:
        errs = twin_errors(models.get_system(name), args.samples, args.seed)
        report["systems"][name] = errs
        ok &= max(errs.values()) <= args.tol
    for robot in args.robots:
        errs = model_twin_errors(load_example_robot(robot), args.samples, args.seed)
        report["systems"][f"example-robot-data:{robot}"] = errs
        ok &= max(errs.values()) <= args.tol
    report["ok"] = bool(ok)
    print(json.dumps(report, indent=2))
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ocrl`` (one sub-command per job)."""
    parser = argparse.ArgumentParser(
        prog="ocrl", description="ocrl: optimal control, NMPC, estimation and RL compensators for robots."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p_models = sub.add_parser("models", help="list the robot models and check their CasADi twins")
    msub = p_models.add_subparsers(dest="action", metavar="ACTION")
    msub.required = True
    p_list = msub.add_parser("list", help="list the systems with their states, controls and parameters")
    p_list.set_defaults(func=_cmd_models_list)
    p_check = msub.add_parser("check", help="compare every system's CasADi twin with Pinocchio (JSON report)")
    p_check.add_argument("--systems", nargs="*", help="systems to check (default: all)")
    p_check.add_argument("--robots", nargs="*", default=["double_pendulum"], help="example-robot-data robots")
    p_check.add_argument("--samples", type=int, default=20, help="random states per system")
    p_check.add_argument("--seed", type=int, default=0)
    p_check.add_argument("--tol", type=float, default=1e-9, help="largest accepted relative error")
    p_check.set_defaults(func=_models_check)

    from ocrl.benchmarks.mismatch.cli import add_parsers as mismatch
    from ocrl.benchmarks.studies.curriculum.cli import add_parsers as curriculum
    from ocrl.benchmarks.studies.diffmodel.cli import add_parsers as diffmodel
    from ocrl.benchmarks.studies.squat.cli import add_parsers as squat
    from ocrl.benchmarks.studies.swingup.cli import add_parsers as swingup
    from ocrl.benchmarks.studies.walking.cli import add_parsers as walking

    swingup(sub)
    squat(sub)
    walking(sub)
    diffmodel(sub)
    curriculum(sub)
    mismatch(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ocrl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"ocrl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
