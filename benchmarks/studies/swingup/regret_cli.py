"""The ``ocrl regret`` sub-command: the break-even regret study (thesis Ch. 3.6)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from ocrl.benchmarks.cli_args import positive_int
from ocrl.benchmarks.studies.swingup.methods import METHODS, RL_METHODS
from ocrl.benchmarks.studies.swingup.profiles import PROFILES
from ocrl.benchmarks.studies.swingup.variants import TRAINING_VARIANTS

__all__ = ["add_parser", "cmd_regret", "profile_from_args", "check_rl_backend"]

DEFAULT_OUT = "results/regret"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``regret`` on the ``ocrl`` sub-parsers; returns its parser."""
    p = subparsers.add_parser(
        "regret",
        help="the break-even regret study: every method x friction mu x seed against OC",
        description=(
            "Run the thesis's regret study (Ch. 3.6, Fig. 3.4, Tables 3.2-3.3). Cells = method x mu x seed; "
            "OC and the NMPC methods are deterministic and run with seed 0 only, RL and RL-adapt with "
            "--seeds training seeds. Finished cells are saved at once; running the same command again "
            "resumes. Outputs in --out: cells.csv, summary.json, regret.png, trajectories.png, report.md."
        ),
    )
    p.add_argument("--profile", default="quick", choices=list(PROFILES),
                   help="smoke (CI, < 3 min), quick (the main job, ~5 min on 2 cores, RL with SBX), "
                        "paper (21 mu, 50 seeds)")
    p.add_argument("--methods", nargs="+", metavar="METHOD",
                   help=f"subset of the methods (default: the profile's; smoke and quick: the thesis's seven, "
                        f"paper: all): {' '.join(METHODS)}")
    p.add_argument("--mu", metavar="START:STOP:STEP", help="friction values (STOP included), e.g. 0:0.2:0.01, "
                   "or a comma list; default: the profile's")
    p.add_argument("--seeds", type=int, default=None, help="seeds of RL and RL-adapt (default: the profile's)")
    p.add_argument("--rl-steps", type=int, default=None,
                   help="RL training budget in steps (default: the profile's); the learner's schedules then "
                        "follow it unless --rl-schedule-steps is given")
    p.add_argument("--rl-schedule-steps", type=int, default=None, metavar="N",
                   help="lay the learner's learning-rate decay and curriculum out for a run of N steps and stop "
                        "it after --rl-steps (default: the profile's; quick: 100000, stopped at 70000)")
    p.add_argument("--rl-variant", default=None, metavar="NAME",
                   help=f"{', '.join(TRAINING_VARIANTS)}: how RL trains (implementation, sb3 = torch, sbx = JAX; "
                        "environments stepped together; updates per step); default: the profile's. "
                        "benchmarks/perf_rl_backends.py compares them")
    p.add_argument("--learned-samples", type=int, default=None, metavar="N",
                   help="plant samples NMPC-learned and NMPC-learned-adapt learn their residual from "
                        "(default: the profile's, 1000 = 10 episodes of 5 s)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: CPU count; not used with --dask)")
    p.add_argument("--dask", metavar="ADDRESS", help="run the cells on this Dask scheduler (e.g. tcp://host:8786)")
    p.add_argument("--dask-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the Dask scheduler and a worker (default 10)")
    p.add_argument("--max-cells", type=positive_int, default=None,
                   help="stop after this many newly finished cells (the rest stays to do)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_regret)
    return p


def profile_from_args(args: argparse.Namespace):
    """The profile named by ``--profile`` with the command-line overrides applied (validated)."""
    from ocrl.benchmarks.studies.swingup.methods import check_methods
    from ocrl.benchmarks.studies.swingup.profiles import get_profile, parse_mu_range

    prof = get_profile(args.profile)
    methods = None
    if args.methods:
        names = [n for item in args.methods for n in item.split(",") if n]
        methods = check_methods(names)
    mu = parse_mu_range(args.mu) if args.mu is not None else None
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.rl_steps is not None and args.rl_steps < 1:
        raise ValueError(f"--rl-steps must be >= 1, got {args.rl_steps}")
    schedule = getattr(args, "rl_schedule_steps", None)
    if schedule is not None and schedule < 1:
        raise ValueError(f"--rl-schedule-steps must be >= 1, got {schedule}")
    learned = getattr(args, "learned_samples", None)
    if learned is not None and learned < 1:
        raise ValueError(f"--learned-samples must be >= 1, got {learned}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if not args.dask_timeout > 0:
        raise ValueError(f"--dask-timeout must be > 0, got {args.dask_timeout}")
    over = {"methods": methods, "mu": mu, "seeds": args.seeds, "rl_steps": args.rl_steps,
            "rl_variant": getattr(args, "rl_variant", None), "learned_samples": learned}
    new = prof.with_overrides(**over)
    if args.rl_steps is not None or schedule is not None:
        # a budget of one's own: the schedules follow it unless laid out explicitly
        new = replace(new, rl_schedule_steps=schedule)
    return new.validate()


def check_rl_backend(profile) -> None:
    """``ValueError`` saying what to install (or which variant to choose) when ``profile`` trains RL
    with SBX and SBX is not installed: found before any cell runs, not in the first RL cell."""
    import importlib.util

    if not set(RL_METHODS) & set(profile.methods):
        return
    if TRAINING_VARIANTS[profile.rl_variant].get("backend") == "sbx" and importlib.util.find_spec("sbx") is None:
        raise ValueError(
            f"profile {profile.name!r} trains RL with SBX (--rl-variant {profile.rl_variant}), which is not "
            "installed: pip install -e '.[sbx]' (make run does), or pass --rl-variant sb3 (torch, slower)"
        )


def cmd_regret(args: argparse.Namespace) -> int:
    """Run the study; exit code 0 when every cell finished, 1 with failed or missing cells, 130 on Ctrl-C."""
    from ocrl.benchmarks.studies.swingup.study import open_backend, prepare_study, run_study

    profile = profile_from_args(args)
    check_rl_backend(profile)
    study = prepare_study(profile, args.out)
    # connects to Dask here: an unreachable address fails before any work
    backend = open_backend(args.workers, args.dask, timeout=args.dask_timeout)
    rl = ""
    if set(RL_METHODS) & set(profile.methods):
        plan = f" of a {profile.rl_schedule_steps}-step schedule" if profile.rl_schedule_steps else ""
        rl = f"; {profile.seeds} RL seed(s), {profile.rl_steps} steps{plan} ({profile.rl_variant})"
    print(
        f"regret: profile {profile.name}, {len(study.cells)} cells ({', '.join(profile.methods)}; "
        f"{len(profile.mu)} mu values{rl}) on {backend.describe()}; output {study.out_dir}",
        file=sys.stderr,
    )
    try:
        rep, summary = run_study(study, backend, max_cells=args.max_cells, progress=not args.no_progress)
    except KeyboardInterrupt:
        summary = None
    if summary is None:
        print("regret: interrupted; the finished cells are saved, run the same command again to resume",
              file=sys.stderr)
        return 130
    be = summary["break_even"]
    print(
        f"regret: {summary['cells']['finished']}/{summary['cells']['planned']} cells finished "
        f"({rep.skipped} reused, {rep.done} computed, {summary['cells']['failed']} failed) in {rep.wall_s:.1f} s; "
        f"break-even RL-adapt vs iNMPC: {be['mu'] if be['mu'] is not None else 'not found'} (thesis 0.04)",
        file=sys.stderr,
    )
    print(f"regret: wrote {study.out_dir}/cells.csv, summary.json, regret.png, trajectories.png, report.md",
          file=sys.stderr)
    return 0 if summary["complete"] else 1
