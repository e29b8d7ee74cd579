"""What one JAX compute thread per process changes for the swing-up SAC on SBX (issue 28).

JAX's CPU backend sizes its compute pool by the CPUs the process may use when it starts; XLA's
flags do not shrink it. :func:`ocrl.learning.jax_cpu.configure_jax_cpu` (what ``backend="sbx"``
runs) starts it with one CPU allowed, then allows all again. This benchmark trains the quick
profile's SAC (``profiles.QUICK_RL_VARIANT``) for ``--steps`` environment steps in fresh
processes, each in two modes:

* ``pool-per-core`` - JAX's own pool (the backend started as JAX starts it, XLA's one-thread
  flags set): what ocrl did before;
* ``one-thread`` - :func:`configure_jax_cpu`.

and in two conditions: ``alone`` (one training, the other cores idle) and ``side-by-side`` (as
many trainings as cores at once, seeds 0, 1, ...: the regret study's condition). The modes are
interleaved within every repetition; reported are wall and CPU seconds per training, their
ratio ``pool-per-core / one-thread`` in the same repetition, the process's thread count, and
a digest of the trained weights (equal digests: the modes compute the same run).

Usage: ``python -m ocrl.benchmarks.perf_jax_threads [--steps 12000] [--reps 2] [--out FILE]``
(needs ``pip install -e '.[sbx]'``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time

import numpy as np

from ocrl.io import emit_json, provenance

MODES = ("pool-per-core", "one-thread")


def _worker(mode: str, seed: int, steps: int) -> dict:
    """One training in this (fresh) process; returns its times, thread count and weight digest."""
    from ocrl.learning.jax_cpu import ONE_THREAD_XLA_FLAGS, configure_jax_cpu

    if mode == "one-thread":
        started = configure_jax_cpu(1)
    else:
        os.environ.setdefault("XLA_FLAGS", ONE_THREAD_XLA_FLAGS)
        import jax

        jax.devices("cpu")  # JAX's own pool; configure_jax_cpu (in make_algorithm) then leaves it
        started = False
    import tempfile

    import jax

    from ocrl.benchmarks.studies.swingup.profiles import QUICK_RL_VARIANT
    from ocrl.benchmarks.studies.swingup.rl import swingup_config
    from ocrl.learning.sb3 import train

    cfg = swingup_config(0.0, steps, seed, variant=QUICK_RL_VARIANT)
    with tempfile.TemporaryDirectory() as tmp:
        w0, c0 = time.perf_counter(), time.process_time()
        model = train(cfg, f"{tmp}/run")
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    leaves = jax.tree_util.tree_leaves((model.policy.actor_state.params, model.policy.qf_state.params))
    digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in leaves)).hexdigest()[:16]
    return {"mode": mode, "seed": seed, "steps": steps, "wall_s": wall, "cpu_s": cpu,
            "threads": len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else None,
            "one_thread_started": started, "weights_sha": digest}


def _launch(mode: str, seed: int, steps: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ocrl.benchmarks.perf_jax_threads", "--worker", mode, str(seed), str(steps)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)


def _collect(procs: list[subprocess.Popen]) -> list[dict]:
    out = []
    for p in procs:
        text, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"benchmark worker {p.args} failed with exit code {p.returncode}")
        out.append(json.loads(text.strip().splitlines()[-1]))
    return out


def run(steps: int, reps: int, side_by_side: int) -> dict:
    """Interleaved repetitions of both modes, alone and ``side_by_side`` at once."""
    runs: list[dict] = []
    for rep in range(reps):
        order = MODES if rep % 2 == 0 else MODES[::-1]
        for condition, n in (("alone", 1), ("side-by-side", side_by_side)):
            for mode in order:
                for r in _collect([_launch(mode, seed, steps) for seed in range(n)]):
                    runs.append({"rep": rep, "condition": condition, **r})
                    print(f"rep {rep} {condition} {mode} seed {r['seed']}: wall {r['wall_s']:.1f} s, "
                          f"CPU {r['cpu_s']:.1f} s, {r['threads']} threads", file=sys.stderr, flush=True)
    summary = {}
    for condition in ("alone", "side-by-side"):
        per_rep = []
        for rep in range(reps):
            sel = {m: [r for r in runs if r["rep"] == rep and r["condition"] == condition and r["mode"] == m]
                   for m in MODES}
            mean = {m: {k: float(np.mean([r[k] for r in rs])) for k in ("wall_s", "cpu_s")} for m, rs in sel.items()}
            per_rep.append({k: mean["pool-per-core"][k] / mean["one-thread"][k] for k in ("wall_s", "cpu_s")})
        same = all(
            len({r["weights_sha"] for r in runs if r["condition"] == condition and r["seed"] == s}) == 1
            for s in {r["seed"] for r in runs if r["condition"] == condition}
        )
        summary[condition] = {
            "ratio_pool_per_core_to_one_thread": {
                k: {"median": float(np.median([p[f"{k}_s"] for p in per_rep])),
                    "per_rep": [p[f"{k}_s"] for p in per_rep]}
                for k in ("wall", "cpu")
            },
            "threads": {m: sorted({r["threads"] for r in runs if r["condition"] == condition and r["mode"] == m})
                        for m in MODES},
            "same_weights_in_both_modes": same,
        }
    return {"summary": summary, "runs": runs}


def main(argv: list[str] | None = None) -> dict | None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=12_000, help="environment steps per training")
    ap.add_argument("--reps", type=int, default=2, help="interleaved repetitions")
    ap.add_argument("--side-by-side", type=int, default=None, help="trainings at once (default: the CPU count)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--worker", nargs=3, metavar=("MODE", "SEED", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        mode, seed, steps = args.worker
        if mode not in MODES:
            raise SystemExit(f"unknown mode {mode!r}; choose one of {MODES}")
        print(json.dumps(_worker(mode, int(seed), int(steps))))
        return None
    if args.steps < 2_000 or args.reps < 1:
        raise SystemExit("--steps must be >= 2000 (past learning_starts) and --reps >= 1")
    n = args.side_by_side or os.cpu_count() or 2
    result = {"benchmark": "perf_jax_threads", **run(args.steps, args.reps, n)}
    result["provenance"] = provenance({"steps": args.steps, "reps": args.reps, "side_by_side": n,
                                       "xla_flags_env": os.environ.get("XLA_FLAGS")})
    emit_json(result, args.out)
    return result


if __name__ == "__main__":
    main()
