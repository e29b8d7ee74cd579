"""Speed and sample efficiency of the RL baseline on the cart-pendulum swing-up (issue 6).

Measures, in this process:

* ``env_steps_per_s`` - the raw gymnasium environment (random actions, resets included);
* ``sac_train_steps_per_s`` - environment steps per second while SB3 trains the default
  configuration (collection plus gradient updates), and its ratio to the raw environment;
* ``steps_to_target`` - for ``--seeds`` seeds (``--workers`` side by side), the environment
  steps the default configuration needs until the deterministic policy's regret against OC at
  ``mu = 0`` is below ``--target`` (assessed every ``--every`` steps; ``null`` when not reached
  within ``--max-steps``), their mean, the regret at the end of the budget, the regret of the
  policy the learner keeps (its best by its own trajectory cost, what ``train`` returns), the
  share of later assessments still below the target, and the whole learning curve. Issue target:
  regret < 2 within 300 000 steps. Every run trains the full ``--max-steps`` (the budget sets the
  curriculum's length and the learning-rate decay, as in the default configuration);
* ``adapt_per_seed`` - RL-adapt (5 % more steps at ``--adapt-mu``, default 0.1) against the
  frozen kept policy there (issue: RL-adapt lower).

Usage: ``python -m ocrl.benchmarks.perf_rl [--seeds 3] [--max-steps N] [--every 1000] [--adapt-mu 0.1] [--out FILE]``
(``--quick`` only measures the speeds; ``--max-steps`` defaults to the default budget).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from ocrl.io import emit_json, provenance


def _env_speed(n: int = 3000) -> float:
    import gymnasium as gym

    import ocrl.learning  # noqa: F401

    env = gym.make("ocrl/CartPendulumSwingUp-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0)


def _train_speed(n: int = 3000, seed: int = 0) -> float:
    from ocrl.benchmarks.studies.swingup.rl import swingup_config
    from ocrl.learning.sb3 import make_algorithm

    cfg = swingup_config(steps=n, seed=seed)
    model = make_algorithm(cfg)
    warm = int(cfg.algo_kwargs().get("learning_starts", 0)) + 200
    model.learn(warm)  # past learning_starts: measure steps with gradient updates
    t0 = time.perf_counter()
    model.learn(n, reset_num_timesteps=False)
    return n / (time.perf_counter() - t0)


def _adapt_check(run_dir, seed: int, mu: float) -> dict:
    """RL-adapt at ``mu`` against the frozen policy of ``run_dir`` there (the issue's criterion)."""
    from ocrl.benchmarks.studies.swingup.rl import adapt_swingup, evaluate_swingup

    frozen = evaluate_swingup(run_dir, mu=mu)
    with tempfile.TemporaryDirectory() as tmp:
        adapted = evaluate_swingup(adapt_swingup(run_dir, f"{tmp}/adapt", mu=mu, seed=seed), mu=mu)
    return {
        "mu": mu,
        "frozen_regret": None if frozen["violated"] else frozen["regret"],
        "adapted_regret": None if adapted["violated"] else adapted["regret"],
    }


def _steps_to_target(seed: int, target: float, max_steps: int, every: int, adapt_mu: float | None = None) -> dict:
    """Train the default configuration (budget ``max_steps``, so its curriculum is the default's)
    and assess it every ``every`` steps; the first assessment below ``target`` gives ``steps``."""
    from ocrl.benchmarks.studies.swingup.rl import evaluate_swingup, swingup_config
    from ocrl.learning.callbacks import PeriodicAssessment, TqdmCallback
    from ocrl.learning.sb3 import train

    cfg = swingup_config(steps=max_steps, seed=seed)

    def assess(m):
        r = evaluate_swingup(None, mu=0.0, model=m)
        res = {"regret": None if r["violated"] else r["regret"], "violated": r["violated"]}
        print(f"seed {seed} step {m.num_timesteps}: {res}", file=sys.stderr, flush=True)  # progress of long runs
        return res

    cb = PeriodicAssessment(assess, every)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        model = train(cfg, f"{tmp}/run", callback=[cb, TqdmCallback(f"seed {seed}")])
        wall = time.perf_counter() - t0
        kept = evaluate_swingup(None, mu=0.0, model=model)  # the policy the selection kept (train's result)
        adapt = _adapt_check(f"{tmp}/run", seed, adapt_mu) if adapt_mu is not None else None
    below = [(h["steps"], h["regret"] is not None and h["regret"] < target) for h in cb.history]
    ok = [t for t, b in below if b]
    final = cb.history[-1] if cb.history else {}
    return {
        "seed": seed,
        "steps": ok[0] if ok else None,
        "final_regret": final.get("regret"),
        "kept_regret": None if kept["violated"] else kept["regret"],
        "kept_steps": (model.selection or {}).get("best_steps"),
        "share_below_target_after_first": float(np.mean([b for t, b in below if t >= ok[0]])) if ok else None,
        "adapt": adapt,
        "wall_s": wall,
        "curve": cb.history,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--target", type=float, default=2.0)
    ap.add_argument("--max-steps", type=int, default=None, help="training budget (default: DEFAULT_STEPS)")
    ap.add_argument("--every", type=int, default=1000)
    ap.add_argument(
        "--adapt-mu", type=float, default=0.1, help="also compare RL-adapt with the frozen policy at this mu (<0: skip)"
    )
    ap.add_argument("--workers", type=int, default=2, help="seeds trained side by side (processes)")
    ap.add_argument("--quick", action="store_true", help="only the speeds, no steps-to-target runs")
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    from ocrl.benchmarks.studies.swingup.rl import DEFAULT_STEPS, swingup_config

    args.max_steps = args.max_steps or DEFAULT_STEPS
    env_sps = _env_speed()
    train_sps = _train_speed()
    result = {
        "benchmark": "perf_rl",
        "env_steps_per_s": env_sps,
        "sac_train_steps_per_s": train_sps,
        "train_over_env": train_sps / env_sps,
        "default_config": swingup_config().to_dict(),
    }
    if not args.quick:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max(1, args.workers), mp_context=mp.get_context("spawn")) as pool:
            job = (args.target, args.max_steps, args.every, args.adapt_mu if args.adapt_mu >= 0 else None)
            futs = [pool.submit(_steps_to_target, s, *job) for s in range(args.seeds)]
            runs = [f.result() for f in futs]
        steps = [r["steps"] for r in runs]
        result["steps_to_target"] = {
            "target_regret": args.target,
            "max_steps": args.max_steps,
            "per_seed": steps,
            "mean": float(np.mean(steps)) if all(s is not None for s in steps) else None,
            "final_regret_per_seed": [r["final_regret"] for r in runs],
            "kept_regret_per_seed": [r["kept_regret"] for r in runs],
            "kept_regret_mean": (
                float(np.mean([r["kept_regret"] for r in runs]))
                if all(r["kept_regret"] is not None for r in runs)
                else None
            ),
            "reached": sum(s is not None for s in steps),
            "adapt_per_seed": [r["adapt"] for r in runs],
            "runs": runs,
        }
    result["provenance"] = provenance(vars(args))
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
