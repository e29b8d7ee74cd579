"""The squat study's commands: ``ocrl squat`` and ``ocrl squat-safety``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ocrl.benchmarks.cli_args import finite_float

__all__ = ["add_parsers"]


#: ``ocrl squat --controller`` choices: the NMPC alone ("nmpc" = "rti"), the compensators, plain RL.
SQUAT_CONTROLLERS = ("nmpc", "rti", "inmpc", "cal", "mpml", "rl")

def _squat_learned(args: argparse.Namespace, system):
    """Train (or load the cached run of) a compensator / plain-RL policy; its test episode."""
    from ocrl.benchmarks.studies.squat.rl import MODE_DEFAULTS, TRAIN_STEPS, evaluate_compensator, train_compensator

    mode = args.controller
    steps = TRAIN_STEPS[mode] if args.train_steps is None else args.train_steps
    sigma = MODE_DEFAULTS[mode]["sigma"] if args.sigma is None else args.sigma
    if steps < 1:
        raise ValueError(f"--train-steps must be >= 1, got {steps}")
    hyper = {} if args.gamma is None else {"gamma": args.gamma}
    run_dir = Path(args.run_dir) if args.run_dir else Path("results") / "squat" / (
        f"{mode}_{args.plant}_steps{steps}_sigma{sigma:g}_seed{args.seed}"
        + ("" if args.gamma is None else f"_gamma{args.gamma:g}")
    )
    if not args.json:
        print(f"{mode}: training {steps} steps on the {args.plant} plant into {run_dir} (cached if done before)")
    trained = train_compensator(
        run_dir, progress=not args.json, mode=mode, plant=args.plant, steps=steps, seed=args.seed,
        sigma=sigma, **hyper,
    )
    start = args.start or ("lower" if np.random.default_rng(args.seed).random() < 0.5 else "upper")
    ev = evaluate_compensator(run_dir, plant=args.plant, start=start, duration=args.duration,
                              temperature=args.temperature)
    safety = trained["safety"] or {}
    extra = {
        "train_steps": steps,
        "train_falls": safety.get("falls"),
        "train_violations": safety.get("violations"),
        "train_episodes": safety.get("episodes"),
        "sigma": sigma,
        "gamma": trained["config"].hyperparams["gamma"],
        "n_steps": trained["config"].hyperparams.get("n_steps", 1),
        "run_dir": str(run_dir),
    }
    return ev["result"], ev["rmse"], extra

def _cmd_squat(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.squat.episode import THESIS_TABLE_4_1, run_squat, squat_rmse
    from ocrl.ocp.problems.squat import squat_nmpc, squat_system

    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if args.sigma is not None and not (np.isfinite(args.sigma) and args.sigma >= 0):
        raise ValueError(f"--sigma must be >= 0, got {args.sigma}")
    learned = args.controller in ("cal", "mpml", "rl")
    if args.plant is None:
        args.plant = "coulomb" if learned else "ideal"
    from ocrl.learning.envs.leo_squat import squat_heating

    heating = squat_heating(args.plant)  # a named error for a bad plant name before any work
    if args.temperature is not None and heating is None:
        raise ValueError(f"--temperature needs a plant with motor heating (+thermal), not {args.plant!r}")
    if not learned and (args.train_steps or args.gamma is not None or args.run_dir):
        raise ValueError(f"--train-steps, --gamma and --run-dir are for cal, mpml and rl, not {args.controller!r}")
    system = squat_system()
    ideal = None
    if learned:
        run, rmse, extra = _squat_learned(args, system)
        key = {"cal": f"cal_g{extra['gamma']:g}_{args.plant}", "mpml": f"mpml_{args.plant}"}.get(args.controller)
    else:
        method = "rti" if args.controller == "nmpc" else args.controller
        controller = squat_nmpc(method, system=system)
        run = run_squat(controller, args.plant, system=system, start=args.start, seed=args.seed,
                        duration=args.duration, progress=not args.json, temperature=args.temperature)
        ideal = run if args.plant == "ideal" else run_squat(
            controller, "ideal", system=system, start=run.meta["start"], seed=args.seed, duration=args.duration
        )
        rmse, extra = squat_rmse(run, ideal), {"train_steps": 0}
        key = f"nmpc_{args.plant}"
    out = {
        **run.summary(),
        "controller": args.controller,
        "rmse": rmse,
        "rmse_reference": "NMPC on the ideal plant from the same start (leg joint angles, rad)",
        **extra,
        "thesis_table_4_1": THESIS_TABLE_4_1.get(key),
        "feedback_ms_median": float(np.median([s.get("feedback_ms", np.nan) for s in run.stats])),
    }
    if args.plot:
        from ocrl.benchmarks.studies.squat.figures import plot_squat

        plot_squat(run, args.plot, system, title=f"{args.controller} on the {args.plant} plant",
                   reference=None if ideal is run else ideal)
        out["plot"] = args.plot
    if args.animate:
        from ocrl.benchmarks.studies.squat.figures import animate_squat

        animate_squat(run, args.animate, system, title=f"{args.controller}, {args.plant} plant")
        out["animation"] = args.animate
    if args.json:
        from ocrl.io import jsonable

        print(json.dumps(jsonable(out)))
    else:
        print(
            f"{args.controller} on the {args.plant} plant: {out['squats']:g} squats in {run.t[-1]:.1f} s, "
            f"L_up {out['L_up']:.3g}, L_low {out['L_low']:.3g}, falls {out['falls']}, rmse {out['rmse']:.3g} rad, "
            f"violations {run.violations['support'] + run.violations['joint_limits']}, failures {run.failures}"
        )
        if learned:
            print(
                f"training: {extra['train_steps']} steps, falls {extra['train_falls']}, "
                f"violating steps {extra['train_violations']} (run in {extra['run_dir']})"
            )
    return 0

def _cmd_squat_safety(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.squat.safety import safety_sweep

    try:
        u_rl_max = None if args.u_rl_max == "default" else finite_float(args.u_rl_max)
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"--u-rl-max must be a number of volts or 'default': {exc}") from None
    res = safety_sweep(
        args.out, modes=args.modes, sigmas=args.sigmas, steps=args.steps, seeds=range(args.seeds),
        plant=args.plant, u_rl_max=u_rl_max, workers=args.workers, progress=True, dask=args.dask,
    )
    print(f"wrote {Path(args.out) / 'safety_sweep.json'} and {Path(args.out) / 'safety_sweep.png'}")
    print(f"{'mode':6s} {'sigma':>7s} {'falls':>6s} {'violating steps':>16s}")
    for c in res["cells"]:
        print(f"{c['mode']:6s} {c['sigma']:7g} {c.get('falls'):6d} {c.get('violations'):16d}")
    for f in res["failures"]:
        print(f"cell {f['cell']} FAILED: {f['error']} (it is retried by the next run)", file=sys.stderr)
    return 1 if res["failures"] else 0


def add_parsers(sub) -> None:
    """Register the study's commands on the ``ocrl`` sub-parsers."""
    p_sq = sub.add_parser(
        "squat", help="Leo squatting (Ch. 4.5): NMPC, NMPC + RL compensator (CAL, MPML) or plain RL"
    )
    p_sq.add_argument(
        "--controller", choices=SQUAT_CONTROLLERS, default="nmpc",
        help="nmpc (= rti, the thesis's real-time iteration), inmpc (IPOPT to convergence every sample), "
        "cal / mpml (NMPC + a compensator trained first on --plant), rl (plain RL, no NMPC)",
    )
    p_sq.add_argument("--train-steps", type=int, default=None,
                      help="training steps of cal/mpml/rl (default 90000 for cal, 50000 otherwise)")
    p_sq.add_argument("--sigma", type=finite_float, default=None,
                      help="exploration innovation du' = 0.5 du + N(0, sigma), in action units "
                      "(default 0.2 for cal, 0.05 otherwise)")
    p_sq.add_argument("--gamma", type=finite_float, default=None, help="discount of cal/mpml/rl (default 0.97)")
    p_sq.add_argument("--run-dir", default=None,
                      help="where the trained policy is saved / loaded (default results/squat/<config>)")
    p_sq.add_argument("--plant", default=None,
                      help="the simulated plant: ideal or coulomb, optionally +springs (App. B.2 hip springs), "
                      "+delay (13 ms) and +thermal (motor heating, temperature-dependent friction), e.g. "
                      "coulomb+thermal; learned controllers train on it too. Default: ideal for the NMPC, "
                      "coulomb for cal/mpml/rl")
    p_sq.add_argument("--temperature", type=finite_float, default=None,
                      help="motor temperature at the start of the test episode (degC, +thermal plants)")
    p_sq.add_argument("--start", choices=["lower", "upper"], default=None, help="default: random with --seed")
    p_sq.add_argument("--seed", type=int, default=0)
    p_sq.add_argument("--duration", type=finite_float, default=None, help="episode length (s, default 15)")
    p_sq.add_argument("--json", action="store_true")
    p_sq.add_argument("--plot", metavar="FILE", help="root height, setpoints and voltages")
    p_sq.add_argument("--animate", metavar="FILE.gif", help="stick-figure animation of Leo")
    p_sq.set_defaults(func=_cmd_squat)

    p_ss = sub.add_parser(
        "squat-safety", help="falls and constraint violations while learning the squat at several sigma (Fig. 4.4)"
    )
    p_ss.add_argument("--modes", nargs="+", choices=["cal", "mpml", "rl"], default=["cal", "mpml", "rl"])
    p_ss.add_argument("--sigmas", nargs="+", type=finite_float, default=[0.02, 0.1, 0.3],
                      help="exploration innovations in action units (x --u-rl-max volts)")
    p_ss.add_argument("--steps", type=int, default=10_000, help="training steps per cell (thesis: 10^6)")
    p_ss.add_argument("--seeds", type=int, default=1, help="seeds 0..K-1 per cell")
    p_ss.add_argument("--plant", default="coulomb", help="as for ocrl squat (e.g. coulomb, coulomb+thermal)")
    p_ss.add_argument("--u-rl-max", default="10",
                      help="volts of a full action for every mode, or 'default' for each mode's own "
                      "(2 V for the compensators, 10 V for plain RL); default 10")
    p_ss.add_argument("--workers", type=int, default=1, help="cells trained side by side (local process pool)")
    p_ss.add_argument("--dask", default=None, metavar="ADDRESS", help="train the cells on this Dask scheduler")
    p_ss.add_argument("--out", default="results/squat_safety", help="result folder (finished cells are kept)")
    p_ss.set_defaults(func=_cmd_squat_safety)
