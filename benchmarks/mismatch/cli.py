"""``ocrl mismatch``: a regret study against one plant knob, for a named problem or any robot."""

from __future__ import annotations

import argparse
import json
import math
import os

from ocrl.benchmarks.cli_args import finite_float, positive_int

__all__ = ["add_parsers"]

DEFAULT_OUT = "results/mismatch"


def _floats(text: str) -> tuple[float, ...]:
    """A comma list of numbers; ``pi`` and ``-pi`` are understood."""
    out = []
    for part in text.split(","):
        part = part.strip()
        sign = -1.0 if part.startswith("-") else 1.0
        core = part.lstrip("+-")
        try:
            out.append(sign * math.pi if core == "pi" else float(part))
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a comma list of numbers: {text!r}") from None
    return tuple(out)


def _problem(args: argparse.Namespace):
    from ocrl.benchmarks.mismatch import MismatchProblem, get_problem

    if args.robot:
        if args.x0 is None:
            raise ValueError("--robot needs --x0 (the start state)")
        return MismatchProblem(robot=args.robot, x0=args.x0, goal=args.goal, horizon=args.horizon or 4.0,
                               dt=args.dt or 0.02, q_weights=args.q, r_weights=args.r,
                               actuated=args.actuated, u_max=args.u_max, gamma=args.gamma or 1.0,
                               rti_horizon=args.rti_horizon)
    base = get_problem(args.problem)
    return base.with_overrides(x0=args.x0, goal=args.goal, horizon=args.horizon, dt=args.dt, q_weights=args.q,
                               r_weights=args.r, actuated=args.actuated, u_max=args.u_max, gamma=args.gamma,
                               rti_horizon=args.rti_horizon)


def _cmd_mismatch(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.mismatch import StudySettings, parse_values, run_mismatch

    problem = _problem(args)
    settings = StudySettings(nominal=args.nominal, estimate=tuple(args.estimate or ()), mhe_window=args.mhe_window,
                             rl_steps=args.rl_steps, rl_algo=args.rl_algo,
                             rl_hyperparams=json.loads(args.rl_hyperparams) if args.rl_hyperparams else {},
                             learn_samples=args.learn_samples, eval_every=args.eval_every,
                             exploration_std=args.exploration_std, residual_hidden=tuple(args.residual_hidden),
                             residual_inputs=tuple(args.residual_inputs or ()), residual_epochs=args.residual_epochs,
                             compensation=args.compensation)
    workers = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    summary = run_mismatch(problem, args.knob, parse_values(args.values), args.out, methods=args.methods,
                           seeds=args.seeds, settings=settings, workers=workers, dask=args.dask)
    for m in summary["methods"]:
        if m != "OC":
            regrets = ", ".join("-" if r is None else f"{r:.3g}" for r in summary["rows"][m]["regret"])
            print(f"{m:12s} regret: {regrets}")
    failed = summary.get("failed_cells", [])
    if failed:
        print(f"{len(failed)} cell(s) raised; see {args.out}/report.md")
    return 1 if failed else 0


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a real default after each help text; an option without one (``None``) says in its own
    help what it falls back to instead of ``(default: None)``."""

    def _get_help_string(self, action):
        if action.default is None or action.default is argparse.SUPPRESS or "(default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def _problem_defaults(problems) -> str:
    """The named problems' task settings, for the help of the options that override them."""
    parts = []
    for name, pr in problems.items():
        if pr.factory:
            parts.append(f"{name}: its own OCP")
            continue
        q = ",".join(f"{v:g}" for v in pr.q_weights) if pr.q_weights else "ones"
        r = ",".join(f"{v:g}" for v in pr.r_weights) if pr.r_weights else "0.01"
        parts.append(f"{name}: q={q}, r={r}, horizon {pr.horizon:g} s, dt {pr.dt:g} s")
    return "; ".join(parts)


def add_parsers(sub) -> None:
    """Add ``mismatch`` to the ``ocrl`` sub-commands."""
    from ocrl.benchmarks.mismatch import METHODS, PROBLEMS

    p = sub.add_parser(
        "mismatch",
        help="regret of OC, NMPC, adaptive NMPC and RL against a plant knob, for any robot",
        description="A regret study: the plant differs from the controllers' model in one knob (a model "
        "parameter such as damping:joint2 or payload, or a plant option plant.coulomb, plant.viscous, "
        "plant.delay, plant.spring:JOINT; plant.coulomb:cart,pendulum*0.1 gives the pendulum a tenth of the "
        "value); every method runs on the plant at each value, scored against OC with the plant's "
        "value. Cells are saved as they finish and a second call resumes. Writes cells/, summary.json, "
        "regret.png and report.md.",
        epilog=f"Task settings of the named problems: {_problem_defaults(PROBLEMS)}. With --robot the defaults "
        "are q = ones, r = 0.01, horizon 4 s, dt 0.02 s, goal zeros, gamma 1.",
        formatter_class=_DefaultsFormatter,
    )
    p.add_argument("--problem", default="acrobot", choices=list(PROBLEMS), help="a named problem")
    p.add_argument("--robot", help="instead of --problem: a built-in system, example-robot-data name or URDF path "
                   "(default: none, the named --problem)")
    p.add_argument("--x0", type=_floats, help="start state, comma list ('pi' understood) (default: the problem's; "
                   "required with --robot)")
    p.add_argument("--goal", type=_floats, help="goal state (default: the problem's; zeros with --robot)")
    p.add_argument("--actuated", nargs="+", metavar="JOINT", help="torque-driven joints (URDF robots) (default: the "
                   "problem's; with --robot all joints)")
    p.add_argument("--u-max", type=_floats, help="torque bounds of the actuated joints (default: the problem's; with "
                   "--robot the URDF's effort limits)")
    p.add_argument("--horizon", type=finite_float, help="OCP horizon and closed-loop length (s) (default: the "
                   "problem's; 4 with --robot)")
    p.add_argument("--dt", type=finite_float, help="sampling time (s) (default: the problem's; 0.02 with --robot)")
    p.add_argument("--rti-horizon", type=finite_float, help="prediction horizon of the RTI methods (s) (default: the "
                   "problem's, else --horizon)")
    p.add_argument("--q", type=_floats, help="diagonal state weights, comma list (default: the problem's, see below; "
                   "ones with --robot)")
    p.add_argument("--r", type=_floats, help="diagonal control weights, comma list (default: the problem's, see below; "
                   "0.01 with --robot)")
    p.add_argument("--gamma", type=finite_float, help="discount per sample (default: the problem's; 1 with --robot)")
    p.add_argument("--knob", default="damping:joint2", help="what the plant changes")
    p.add_argument("--values", default="0:0.1:0.025", metavar="START:STOP:STEP", help="the plant's knob values")
    p.add_argument("--nominal", type=finite_float, help="the models' value of a parameter knob (default: the System's)")
    p.add_argument("--methods", nargs="+", default=["OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt"],
                   choices=list(METHODS), metavar="METHOD", help=f"of {', '.join(METHODS)}")
    p.add_argument("--estimate", nargs="+", metavar="PARAM", help="parameters the adaptive methods estimate "
                   "(default: the knob)")
    p.add_argument("--mhe-window", type=positive_int, default=20, help="MHE window in samples")
    p.add_argument("--seeds", type=positive_int, default=1, help="seeds of the stochastic methods (RL and the "
                   "learning methods)")
    p.add_argument("--rl-steps", type=positive_int, default=20_000, help="RL training steps (nominal plant)")
    p.add_argument("--rl-algo", default="sac", help="SB3 algorithm")
    p.add_argument("--rl-hyperparams", metavar="JSON", help='SB3 constructor overrides, e.g. \'{"gamma": 0.98}\' '
                   '(default: none, the algorithm\'s defaults)')
    p.add_argument("--learn-samples", type=positive_int, default=1000, help="plant samples each learning method "
                   "(NMPC-learned, NMPC-learned-adapt, RL-adapt, MPML) learns from (a quick default; the study page "
                   "uses up to 5000)")
    p.add_argument("--eval-every", type=positive_int, default=500, help="RL-adapt / MPML: plant samples between "
                   "the learning curve's evaluation episodes")
    p.add_argument("--exploration-std", type=finite_float, default=0.03, help="NMPC-learned: exploration noise, a "
                   "fraction of the control range")
    p.add_argument("--residual-hidden", type=positive_int, nargs="+", default=[32, 32], metavar="WIDTH",
                   help="NMPC-learned: hidden widths of the residual MLP")
    p.add_argument("--residual-inputs", nargs="+", metavar="NAME", help="NMPC-learned: states/controls the residual "
                   "sees (default: all of x and u)")
    p.add_argument("--residual-epochs", type=positive_int, default=300, help="NMPC-learned: epochs per fit")
    p.add_argument("--compensation", type=finite_float, default=0.25, help="MPML: bound of the compensation, a "
                   "fraction of half the control range")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help="the study folder")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: min(2, CPUs))")
    p.add_argument("--dask", metavar="ADDRESS", help="run the cells on this Dask scheduler (default: none, local "
                   "processes)")
    p.set_defaults(func=_cmd_mismatch)
