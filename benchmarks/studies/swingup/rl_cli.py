"""``ocrl rl train | adapt | eval``: the RL baselines from the command line."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ocrl.benchmarks.cli_args import nonnegative_float, positive_int

__all__ = ["add_parser"]

_ENVS = ("cart_pendulum", "inverted_pendulum")


def _pendulum_kwargs(args) -> dict:
    """Environment keyword arguments of the inverted pendulum from the command line."""
    if args.mu is not None:
        raise ValueError("--mu applies to the cart_pendulum only; the inverted_pendulum takes --added-mass")
    return {"added_mass": args.added_mass} if args.added_mass else {}


def _cmd_train(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.swingup.rl import DEFAULT_STEPS, swingup_config
    from ocrl.learning.sb3 import RLConfig, train

    try:
        hyper = json.loads(args.hyper) if args.hyper else {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"--hyper is not valid JSON: {exc}") from None
    if not isinstance(hyper, dict):
        raise ValueError(f"--hyper must be a JSON object of hyper-parameters, got {args.hyper!r}")
    steps = args.steps or DEFAULT_STEPS
    if args.env == "cart_pendulum":
        # the swing-up baseline's configuration (exploring starts while training), as the regret study uses it
        cfg = swingup_config(args.mu or 0.0, steps, args.seed, args.algo, **hyper)
    else:
        cfg = RLConfig(
            env=args.env,
            env_kwargs=_pendulum_kwargs(args),
            algo=args.algo,
            steps=steps,
            seed=args.seed,
            hyperparams=hyper,
        )
    if args.backend is not None:
        cfg.backend = args.backend
    if args.n_envs is not None:
        cfg.n_envs = args.n_envs
    train(cfg, args.out, progress=not args.no_progress, overwrite=args.overwrite)
    print(json.dumps({"out": str(args.out), "config": cfg.to_dict()}, indent=2))
    return 0


def _cmd_adapt(args: argparse.Namespace) -> int:
    from ocrl.learning.sb3 import continue_training, load_config

    base = load_config(args.from_dir)
    if base.env.endswith("CartPendulumSwingUp-v0"):
        from ocrl.benchmarks.studies.swingup.rl import adapt_swingup

        # the swing-up baseline's RL-adapt (its learning-rate restart included), as the regret study runs it
        kw = {"mu": args.mu if args.mu is not None else float(base.env_kwargs.get("mu", 0.0))}
        out = adapt_swingup(
            args.from_dir, args.out, mu=kw["mu"], fraction=args.fraction, seed=args.seed, progress=not args.no_progress
        )
    else:
        kw = {"added_mass": args.added_mass} if args.added_mass else {}
        out = continue_training(
            args.from_dir,
            args.out,
            env_kwargs=kw,
            fraction=args.fraction,
            seed=args.seed,
            progress=not args.no_progress,
        )
    print(json.dumps({"out": str(out), "from": str(args.from_dir), "env_kwargs": kw, "fraction": args.fraction}))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from ocrl.learning.sb3 import evaluate, load, load_config

    cfg = load_config(args.from_dir)
    if cfg.env.endswith("CartPendulumSwingUp-v0"):
        from ocrl.benchmarks.studies.swingup.rl import evaluate_swingup

        mu = args.mu if args.mu is not None else float(cfg.env_kwargs.get("mu", 0.0))
        res = evaluate_swingup(args.from_dir, mu=mu, seed=args.seed)
        if args.plot:
            import numpy as np

            from ocrl.ocp.plotting import plot_trajectory
            from ocrl.ocp.problems.swingup import solve_swingup

            oc = solve_swingup(mu)
            t = 0.05 * np.arange(len(res["x"]))
            plot_trajectory(
                t,
                res["x"],
                res["u"],
                args.plot,
                title=f"RL swing-up, mu = {mu} (regret {res['regret']:.3g})",
                state_names=["s", "phi", "sd", "phid"],
                control_names=["F"],
                reference=(0.05 * np.arange(len(oc.x)), oc.x, oc.u),
                labels=("RL", "OC"),
            )
    else:
        mean, std = evaluate(load(args.from_dir), cfg, n_episodes=args.episodes)
        res = {"return_mean": float(mean), "return_std": float(std), "episodes": args.episodes}
    if args.json:
        print(json.dumps(res))
    else:
        print(json.dumps({k: v for k, v in res.items() if k not in ("x", "u")}, indent=2))
    return 0


def add_parser(sub) -> None:
    """Register ``ocrl rl`` on the ``ocrl`` command's sub-parsers."""
    from ocrl.learning.sb3 import ALGORITHMS, BACKENDS

    p_rl = sub.add_parser("rl", help="train, adapt and assess the RL baselines (Stable-Baselines3)")
    rsub = p_rl.add_subparsers(dest="rl_command", required=True)

    p_t = rsub.add_parser("train", help="train a policy from scratch")
    p_t.add_argument("--env", choices=_ENVS, default="cart_pendulum")
    p_t.add_argument("--mu", type=nonnegative_float, default=None,
                     help="pendulum friction of the plant (cart_pendulum)")
    p_t.add_argument("--added-mass", type=nonnegative_float, default=0.0,
                     help="mass added to the pendulum (inverted_pendulum)")
    p_t.add_argument("--algo", choices=ALGORITHMS, default="sac")
    p_t.add_argument(
        "--steps", type=positive_int, default=None, help="environment steps (default: the swing-up budget)"
    )
    p_t.add_argument("--seed", type=int, default=0)
    p_t.add_argument(
        "--hyper", default=None, help="JSON of SB3 hyper-parameter overrides, e.g. '{\"batch_size\": 128}'"
    )
    p_t.add_argument("--backend", choices=BACKENDS, default=None,
                     help="sb3 (torch, default) or sbx (JAX; pip install 'ocrl[sbx]')")
    p_t.add_argument("--n-envs", type=positive_int, default=None,
                     help="environments stepped together (gradient_steps then count per vector step)")
    p_t.add_argument("--out", type=Path, required=True, help="run directory (model, replay buffer, run.json)")
    p_t.add_argument("--overwrite", action="store_true", help="replace a different run in --out")
    p_t.add_argument("--no-progress", action="store_true")
    p_t.set_defaults(func=_cmd_train)

    p_a = rsub.add_parser("adapt", help="continue a saved policy on a perturbed plant (RL-adapt)")
    p_a.add_argument("--from", dest="from_dir", type=Path, required=True)
    p_a.add_argument("--mu", type=nonnegative_float, default=None)
    p_a.add_argument("--added-mass", type=nonnegative_float, default=0.0)
    p_a.add_argument("--fraction", type=float, default=0.05, help="fraction of the original steps (thesis: 5 %%)")
    p_a.add_argument("--seed", type=int, default=0)
    p_a.add_argument("--out", type=Path, required=True)
    p_a.add_argument("--no-progress", action="store_true")
    p_a.set_defaults(func=_cmd_adapt)

    p_e = rsub.add_parser("eval", help="assess a saved policy (swing-up: cost, regret, trajectory)")
    p_e.add_argument("--from", dest="from_dir", type=Path, required=True)
    p_e.add_argument("--mu", type=nonnegative_float, default=None, help="plant friction (default: the one trained on)")
    p_e.add_argument("--seed", type=int, default=0)
    p_e.add_argument("--episodes", type=positive_int, default=5, help="episodes (non-swing-up environments)")
    p_e.add_argument("--json", action="store_true", help="one JSON line with the trajectory")
    p_e.add_argument("--plot", default=None, help="write the trajectory figure here")
    p_e.set_defaults(func=_cmd_eval)
