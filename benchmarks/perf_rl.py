"""Speed and sample efficiency of the RL baseline on the cart-pendulum swing-up (issue 6).

Measures, in this process:

* ``env_steps_per_s`` - the raw gymnasium environment (random actions, resets included);
* ``sac_train_steps_per_s`` - environment steps per second while SB3 trains the default
  configuration (collection plus gradient updates), and its ratio to the raw environment;
* ``steps_to_target`` - for ``--seeds`` seeds, the environment steps the default configuration
  needs until the deterministic policy's regret against OC at ``mu = 0`` is below ``--target``
  (assessed every ``--every`` steps; ``null`` when not reached within ``--max-steps``), and their
  mean. Issue target: regret < 2 within 300 000 steps.

Usage: ``python -m benchmarks.perf_rl [--seeds 3] [--max-steps 300000] [--every 5000] [--out FILE]``
(``--quick`` only measures the speeds).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks.provenance import emit_json, provenance


def _env_speed(n: int = 3000) -> float:
    import gymnasium as gym

    import learning  # noqa: F401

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
    from learning.sb3 import make_algorithm
    from learning.swingup_rl import swingup_config

    cfg = swingup_config(steps=n, seed=seed)
    model = make_algorithm(cfg)
    warm = int(cfg.algo_kwargs().get("learning_starts", 0)) + 200
    model.learn(warm)  # past learning_starts: measure steps with gradient updates
    t0 = time.perf_counter()
    model.learn(n, reset_num_timesteps=False)
    return n / (time.perf_counter() - t0)


def _steps_to_target(seed: int, target: float, max_steps: int, every: int) -> dict:
    from learning.callbacks import PeriodicAssessment, TqdmCallback
    from learning.sb3 import make_algorithm
    from learning.swingup_rl import evaluate_swingup, swingup_config

    cfg = swingup_config(steps=max_steps, seed=seed)
    model = make_algorithm(cfg)

    def assess(m):
        r = evaluate_swingup(None, mu=0.0, model=m)
        res = {"regret": None if r["violated"] else r["regret"], "violated": r["violated"]}
        print(f"seed {seed} step {m.num_timesteps}: {res}", file=sys.stderr, flush=True)  # progress of long runs
        return res

    cb = PeriodicAssessment(assess, every, stop_when=lambda r: r["regret"] is not None and r["regret"] < target)
    t0 = time.perf_counter()
    model.learn(max_steps, callback=[cb, TqdmCallback(f"seed {seed}")])
    reached = [h["steps"] for h in cb.history if h["regret"] is not None and h["regret"] < target]
    return {
        "seed": seed,
        "steps": reached[0] if reached else None,
        "wall_s": time.perf_counter() - t0,
        "curve": cb.history,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--target", type=float, default=2.0)
    ap.add_argument("--max-steps", type=int, default=300_000)
    ap.add_argument("--every", type=int, default=5000)
    ap.add_argument("--quick", action="store_true", help="only the speeds, no steps-to-target runs")
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    from learning.swingup_rl import swingup_config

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
        runs = [_steps_to_target(s, args.target, args.max_steps, args.every) for s in range(args.seeds)]
        steps = [r["steps"] for r in runs]
        result["steps_to_target"] = {
            "target_regret": args.target,
            "max_steps": args.max_steps,
            "per_seed": steps,
            "mean": float(np.mean(steps)) if all(s is not None for s in steps) else None,
            "reached": sum(s is not None for s in steps),
            "runs": runs,
        }
    result["provenance"] = provenance(vars(args))
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
