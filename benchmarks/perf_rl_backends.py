"""Training speed of the swing-up SAC with SB3 (torch) against SBX (JAX) and cheaper torch variants (issue 28).

Measures, in this process, interleaved over ``--reps`` repetitions, each variant training the
regret study's SAC configuration (:func:`ocrl.benchmarks.studies.swingup.rl.swingup_config`:
64x64 networks, batch 256, rewards scaled by 0.01) on the swing-up environment for ``--steps``
environment steps after a warm-up past ``learning_starts``: environment steps per wall second
and per CPU second, and the ratio of each to SB3's default in the same repetition.

Variants: ``sb3`` (the study's configuration, one gradient step per environment step, without its
mirrored replay buffer for a like-for-like comparison); ``sb3-train-freq-2`` (one gradient step
every two environment steps); ``sb3-4-envs`` (four environments stepped together, one gradient
step per vector step: a quarter of the updates per environment step); ``sbx`` (SBX's SAC, the
same hyper-parameters, when ``sbx`` is installed: ``pip install -e '.[sbx]'``; its JAX runs on one
thread, as torch does here).

What this does not measure (yet) is what each variant costs in learning: steps to regret < 2
over three seeds needs full trainings (hours on these machines; ``perf_rl`` does it for SB3).

Usage: ``python -m ocrl.benchmarks.perf_rl_backends [--steps 3000] [--reps 3] [--out FILE]``
"""

from __future__ import annotations

import os

# one thread for XLA as for torch (set before JAX is imported anywhere)
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from ocrl.io import emit_json, provenance  # noqa: E402

VARIANTS = ("sb3", "sb3-train-freq-2", "sb3-4-envs", "sbx")


def _config(steps: int, seed: int):
    from ocrl.benchmarks.studies.swingup.rl import swingup_config

    return swingup_config(steps=steps, seed=seed)


def _sbx_available() -> bool:
    try:
        import sbx  # noqa: F401
    except ImportError:
        return False
    return True


def _make(variant: str, steps: int, seed: int):
    """A fresh model of ``variant`` (and the number of environments it steps together)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ocrl.learning.sb3 import make_algorithm, make_env
    from ocrl.learning.torch_cpu import configure_torch_cpu

    configure_torch_cpu(1)
    cfg = _config(steps, seed)
    kw = cfg.algo_kwargs()
    kw.pop("mirror_buffer", None)
    if variant == "sb3":
        cfg.hyperparams = {**cfg.hyperparams, "mirror_buffer": False}
        return make_algorithm(cfg), 1
    if variant == "sb3-train-freq-2":
        cfg.hyperparams = {**cfg.hyperparams, "mirror_buffer": False, "train_freq": 2}
        return make_algorithm(cfg), 1
    if variant == "sb3-4-envs":
        from stable_baselines3 import SAC

        from ocrl.learning.sb3 import learning_rate_schedule

        env = DummyVecEnv([lambda i=i: make_env(cfg) for i in range(4)])
        env.seed(seed)
        kw["learning_rate"] = learning_rate_schedule(kw["learning_rate"])
        return SAC("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw), 4
    if variant == "sbx":
        from sbx import SAC

        from ocrl.learning.sb3 import learning_rate_schedule

        env = make_env(cfg)
        kw["learning_rate"] = learning_rate_schedule(kw["learning_rate"])
        env.reset(seed=seed)
        return SAC("MlpPolicy", env, seed=seed, verbose=0, **kw), 1
    raise ValueError(f"unknown variant {variant!r}; variants are {VARIANTS}")


def _speed(variant: str, steps: int, seed: int) -> dict[str, float]:
    model, n_envs = _make(variant, steps + 2000, seed)
    warm = int(model.learning_starts) + 500 * n_envs
    model.learn(warm)  # past learning_starts and JAX's compilation: the steps measured all update
    w0, c0 = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=False)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"steps_per_s": steps / wall, "steps_per_cpu_s": steps / cpu, "wall_s": wall, "cpu_s": cpu}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="environment steps measured per variant and repetition")
    ap.add_argument("--reps", type=int, default=3, help="interleaved repetitions")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants if v != "sbx" or _sbx_available()]
    skipped = [v for v in args.variants if v not in variants]
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for rep in range(args.reps):
        for v in variants:  # interleaved: every repetition runs each variant once, in turn
            runs[v].append(_speed(v, args.steps, seed=rep))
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
    from importlib import metadata

    extra = {}
    for name in ("sbx-rl", "jax", "jaxlib", "flax", "optax"):
        try:
            extra[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            extra[name] = None
    out = {"benchmark": "perf_rl_backends", "variants": result, "skipped": skipped, "jax_versions": extra,
           "note": "steps per second only; what each variant costs in steps to regret < 2 is not measured here",
           "provenance": provenance({"steps": args.steps, "reps": args.reps, "variants": variants,
                                     "xla_flags": os.environ.get("XLA_FLAGS")})}
    emit_json(out, args.out)
    return out


if __name__ == "__main__":
    main()
