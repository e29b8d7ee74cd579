"""Training speed and learning of the swing-up SAC with SB3 (torch) against SBX (JAX) and cheaper variants (issue 28).

Each variant is the regret study's SAC configuration
(:func:`ocrl.benchmarks.studies.swingup.rl.swingup_config`: 64x64 networks, batch 256, rewards
scaled by 0.01, mirrored replay buffer, start-state curriculum, best assessed policy kept) run as
one of its :data:`~ocrl.benchmarks.studies.swingup.rl.TRAINING_VARIANTS`:

* ``sb3`` - SB3 on torch (one thread), one gradient step per environment step (the ratios' baseline);
* ``sb3-train-freq-2`` - one gradient step every two environment steps;
* ``sb3-4-envs`` - four environments stepped together, one gradient step per vector step (a
  quarter of the updates per environment step);
* ``sbx`` - ``backend="sbx"``: SBX's SAC on JAX (XLA on one thread), same hyper-parameters;
* ``sbx-compiled-plant`` - SBX, the environment's plant step compiled (``System.plant_step``),
  the quick profile's; ``sbx-compiled-plant-train-freq-4-utd1`` - the same, its updates four at a
  time every four steps (one compiled call instead of four, as many updates);
* ``sbx-4-envs`` - SBX, four environments, two gradient steps per vector step (half the updates);
* ``sbx-4-envs-utd1`` - SBX, four environments, four gradient steps per vector step (as many
  updates as ``sb3``); ``sbx-4-envs-utd1-compiled-plant`` with the compiled plant step.

Two measurements, both in one run:

1. **speed** (``--reps``, default 3): in this process, interleaved, each variant trains
   ``--steps`` environment steps after a warm-up past ``learning_starts`` (and JAX's
   compilation); environment steps per wall and per CPU second, and the ratio to ``sb3`` in the
   same repetition;
2. **learning** (``--seeds``, default 3; ``--speed-only`` skips it): every variant and seed trains the
   full ``--budget`` (default: the study's, 100 000 steps; the budget sets the curriculum and the
   learning-rate decay) on ``--workers`` processes side by side. From the learner's own
   assessments every 1 000 steps (the deterministic policy from the hanging start, scored by the
   task's cost (3.6)) the regret against OC at ``mu = 0``, the first step below ``--target``
   (default 2), the regret of the policy the learner keeps (re-assessed with the study's own
   ``evaluate_swingup``), wall and CPU time, steps per second under the load of the other workers.
   Each finished (variant, seed) is saved at once into ``--cells`` and reused when the run is
   repeated with the same configuration; variants train in the order given.

Usage: ``python -m ocrl.benchmarks.perf_rl_backends [--variants ...] [--seeds 3] [--speed-only] [--out FILE]``
(SBX variants need ``pip install -e '.[sbx]'``; without it they are listed as skipped).
"""

from __future__ import annotations

import os

from ocrl.learning.jax_cpu import ONE_THREAD_XLA_FLAGS

# one thread for XLA as for torch (set before JAX is imported anywhere)
os.environ.setdefault("XLA_FLAGS", ONE_THREAD_XLA_FLAGS)

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ocrl.io import emit_json, provenance, write_json  # noqa: E402


def _variants() -> dict[str, dict]:
    from ocrl.benchmarks.studies.swingup.rl import TRAINING_VARIANTS

    return TRAINING_VARIANTS


def variant_config(variant: str, steps: int, seed: int):
    """The study's SAC configuration run as ``variant``."""
    from ocrl.benchmarks.studies.swingup.rl import swingup_config

    return swingup_config(steps=steps, seed=seed, variant=variant)


def updates_per_env_step(variant: str) -> float:
    """Gradient steps per environment step of ``variant``."""
    cfg = variant_config(variant, 1000, 0)
    kw = cfg.algo_kwargs()
    return float(kw["gradient_steps"]) / (float(kw["train_freq"]) * cfg.n_envs)


def _sbx_available() -> bool:
    try:
        import sbx  # noqa: F401
    except ImportError:
        return False
    return True


def _speed(variant: str, steps: int, seed: int) -> dict[str, float]:
    from ocrl.learning.sb3 import make_algorithm

    cfg = variant_config(variant, steps + 3000, seed)
    model = make_algorithm(cfg)
    warm = int(model.learning_starts) + 500 * cfg.n_envs
    model.learn(warm)  # past learning_starts and JAX's compilation: the steps measured all update
    w0, c0 = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=False)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"steps_per_s": steps / wall, "steps_per_cpu_s": steps / cpu, "wall_s": wall, "cpu_s": cpu}


def speed(variants: list[str], steps: int, reps: int) -> dict:
    """Steps per wall / CPU second of each variant, interleaved over ``reps`` repetitions."""
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for rep in range(reps):
        for v in variants:  # interleaved: every repetition runs each variant once, in turn
            runs[v].append(_speed(v, steps, seed=rep))
            print(f"speed rep {rep} {v}: {runs[v][-1]['steps_per_s']:.0f} steps/s", file=sys.stderr, flush=True)
    base = runs.get("sb3")
    result = {}
    for v, rs in runs.items():
        rate = [r["steps_per_s"] for r in rs]
        cpu = [r["steps_per_cpu_s"] for r in rs]
        entry = {"steps_per_s": {"median": float(np.median(rate)), "all": rate},
                 "steps_per_cpu_s": {"median": float(np.median(cpu)), "all": cpu}}
        if base is not None:
            entry["ratio_to_sb3"] = {
                "wall": float(np.median([r["steps_per_s"] / b["steps_per_s"] for r, b in zip(rs, base, strict=True)])),
                "cpu": float(np.median([r["steps_per_cpu_s"] / b["steps_per_cpu_s"]
                                        for r, b in zip(rs, base, strict=True)])),
            }
        result[v] = entry
    return result


def learn_cell(variant: str, seed: int, budget: int, target: float) -> dict:
    """Train ``variant`` with ``seed`` for ``budget`` steps; its learning curve in regret at mu = 0."""
    import tempfile

    from ocrl.benchmarks.studies.swingup.rl import evaluate_swingup
    from ocrl.learning.sb3 import train

    cfg = variant_config(variant, budget, seed)
    w0, c0 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        model = train(cfg, f"{tmp}/run")
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        kept = evaluate_swingup(None, mu=0.0, model=model)
    oc_cost = float(kept["oc_cost"])
    curve = [[int(t), (None if not np.isfinite(s) else float(-s - oc_cost))] for t, s in model.selection["history"]]
    first = next((t for t, r in curve if r is not None and r < target), None)
    return {
        "variant": variant,
        "seed": seed,
        "steps_to_target": first,
        "kept_regret": None if kept["violated"] else float(kept["regret"]),
        "kept_steps": model.selection["best_steps"],
        "final_regret": curve[-1][1] if curve else None,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps_per_s": budget / wall,
        "steps_per_cpu_s": budget / cpu,
        "oc_cost": oc_cost,
        "curve": curve,
    }


def _cell_key(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def learning(variants: list[str], seeds: int, budget: int, target: float, workers: int, cells: Path) -> dict:
    """Every (variant, seed) trained on ``workers`` processes; finished cells saved to ``cells``."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    cells.mkdir(parents=True, exist_ok=True)
    done: dict[tuple[str, int], dict] = {}
    todo = []
    for v in variants:  # in the order given: a partial run has the first variants' seeds
        for seed in range(seeds):
            config = {"variant": v, "seed": seed, "budget": budget, "target": target,
                      "config": variant_config(v, budget, seed).to_dict()}
            path = cells / f"{v}-seed{seed}-{_cell_key(config)}.json"
            if path.exists():
                done[(v, seed)] = json.loads(path.read_text())["result"]
            else:
                todo.append((v, seed, config, path))
    print(f"learning: {len(done)} cells reused from {cells}, {len(todo)} to train", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(max(1, workers), mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(learn_cell, v, seed, budget, target): (v, seed, config, path)
                for v, seed, config, path in todo}
        for fut in as_completed(futs):
            v, seed, config, path = futs[fut]
            res = fut.result()
            write_json(path, {"config": provenance(config), "result": res})
            done[(v, seed)] = res
            print(f"learning {v} seed {seed}: first regret < {target} at {res['steps_to_target']} steps, "
                  f"kept {res['kept_regret']}, {res['steps_per_s']:.0f} steps/s", file=sys.stderr, flush=True)
    out = {}
    for v in variants:
        runs = [done[(v, s)] for s in range(seeds)]
        steps = [r["steps_to_target"] for r in runs]
        kept = [r["kept_regret"] for r in runs]
        out[v] = {
            "updates_per_env_step": updates_per_env_step(v),
            "steps_to_target_per_seed": steps,
            "reached": sum(s is not None for s in steps),
            "steps_to_target_mean": float(np.mean(steps)) if all(s is not None for s in steps) else None,
            "kept_regret_per_seed": kept,
            "kept_regret_max": max(kept) if all(k is not None for k in kept) else None,
            "wall_s_per_seed": [r["wall_s"] for r in runs],
            "wall_s_to_target_per_seed": [None if s is None else r["wall_s"] * s / budget
                                          for s, r in zip(steps, runs, strict=True)],
            "steps_per_s_loaded": float(np.median([r["steps_per_s"] for r in runs])),
            "steps_per_cpu_s_loaded": float(np.median([r["steps_per_cpu_s"] for r in runs])),
            "runs": runs,
        }
    return out


def main(argv=None) -> dict:
    from ocrl.benchmarks.studies.swingup.rl import DEFAULT_STEPS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    variants_known = _variants()
    ap.add_argument("--variants", nargs="+", default=list(variants_known), choices=list(variants_known))
    ap.add_argument("--steps", type=int, default=3000, help="environment steps measured per variant and repetition")
    ap.add_argument("--reps", type=int, default=3, help="interleaved repetitions of the speed measurement")
    ap.add_argument("--speed-only", action="store_true", help="no learning runs")
    ap.add_argument("--learn-variants", nargs="+", default=None, choices=list(variants_known),
                    help="the variants of the learning runs, in this order (default: --variants)")
    ap.add_argument("--seeds", type=int, default=3, help="learning runs per variant")
    ap.add_argument("--budget", type=int, default=DEFAULT_STEPS, help="training budget of a learning run")
    ap.add_argument("--target", type=float, default=2.0, help="regret the learning runs must get below")
    ap.add_argument("--workers", type=int, default=2, help="learning runs side by side (processes)")
    ap.add_argument("--cells", default="results/perf_rl_backends", help="folder of the finished learning runs")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)

    def runnable(names: list[str]) -> list[str]:  # SBX variants only with SBX installed
        return [v for v in names if variants_known[v].get("backend") != "sbx" or _sbx_available()]

    variants = runnable(args.variants)
    skipped = [v for v in args.variants if v not in variants]
    result = {"benchmark": "perf_rl_backends", "skipped": skipped,
              "updates_per_env_step": {v: updates_per_env_step(v) for v in variants},
              "speed": speed(variants, args.steps, args.reps)}
    if not args.speed_only:
        learn = runnable(args.learn_variants or variants)
        result["learning"] = learning(learn, args.seeds, args.budget, args.target, args.workers, Path(args.cells))
    from importlib import metadata

    extra = {}
    for name in ("sbx-rl", "jax", "jaxlib", "flax", "optax"):
        try:
            extra[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            extra[name] = None
    result["jax_versions"] = extra
    result["provenance"] = provenance({**vars(args), "variants": variants, "xla_flags": os.environ.get("XLA_FLAGS"),
                                       "changes": {v: variants_known[v] for v in variants}})
    emit_json(result, args.out)
    return result


if __name__ == "__main__":
    main()
