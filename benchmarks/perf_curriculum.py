"""Speed of a curriculum-learning run (Ch. 6, issue 11): fused against single-tensor Adam.

A curriculum run is one DDPG gradient step per environment step with 400-300 networks; on the CPU
the Adam updates of actor and critic are about a fifth of it. torch's fused CPU Adam computes the
same update (to one float32 ulp per step) in one kernel over all parameters. This benchmark runs
:func:`ocrl.learning.curriculum.runner.run_curriculum` (direct learning, the real loop: collection,
updates, testing episodes) for ``--steps`` steps with each implementation, alternating
``--repeats`` times in this process, and prints one JSON object: learning steps per second of
each run, the median per implementation and ``fused_over_single`` (the ratio of the medians;
> 1 means fused is faster).

The rates are wall-clock, so a loaded machine lowers both; the alternation keeps the ratio fair.
Usage: ``python -m ocrl.benchmarks.perf_curriculum [--system hopper] [--steps 5000] [--repeats 2] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ocrl.io import emit_json, provenance


def bench(system: str = "hopper", steps: int = 5000, repeats: int = 2, seed: int = 0) -> dict:
    """Steps per second of ``repeats`` alternating runs per Adam implementation (same seed)."""
    from ocrl.learning.curriculum.runner import ADAM_IMPLEMENTATIONS, CurriculumConfig, run_curriculum

    if int(steps) < 2000:
        raise ValueError(f"steps must be >= 2000 (1000 warm-up steps come before the first update), got {steps}")
    cfg = CurriculumConfig(system=system, curriculum="direct", total_steps=int(steps), seed=int(seed))
    rates: dict[str, list[float]] = {k: [] for k in ADAM_IMPLEMENTATIONS}
    for _ in range(int(repeats)):
        for impl in ADAM_IMPLEMENTATIONS:
            t0 = time.perf_counter()
            res = run_curriculum(cfg, adam=impl)
            rates[impl].append(res["steps"] / (time.perf_counter() - t0))
            if res["adam"] != impl:
                raise RuntimeError(f"asked for {impl} Adam, the run used {res['adam']}")
    med = {k: float(np.median(v)) for k, v in rates.items()}
    return {
        "system": system,
        "steps": int(steps),
        "repeats": int(repeats),
        "steps_per_s": rates,
        "median_steps_per_s": med,
        "fused_over_single": med["fused"] / med["single"],
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--system", default="hopper", choices=("leo", "hopper", "halfcheetah", "walker2d"))
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    res = bench(a.system, a.steps, a.repeats)
    emit_json({"benchmark": "perf_curriculum", "config": vars(a), **res, "provenance": provenance()}, a.out)


if __name__ == "__main__":
    main()
