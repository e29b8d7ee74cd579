"""Speed of the walking simulator and of the SARSA walking learner (issue 9).

Prints one JSON object with, all measured in this process:

* ``simulator`` - CPU seconds of a 20 s episode (30 ms control, PD-held stand from a perturbed
  pose, so the contacts are active) with the default integrator (semi-implicit Euler, dissipative
  forces linearly implicit, 0.5 ms) and the real-time factor; the baseline is classical RK4 at
  the largest step of ``--rk4-steps`` that does not diverge (explicit RK4 is unstable at 0.5 ms
  on the stiff heel/toe contacts), and ``speedup_vs_rk4``;
* ``env`` - ``ocrl/LeoWalk-v0`` steps per second (symmetric interface, random actions, falls and
  resets included);
* ``sarsa`` - learning steps per second of :func:`ocrl.benchmarks.studies.walking.study.run_cell` (SARSA(lambda),
  tile coding, epsilon-greedy, fatigue monitor) and ``learner_over_env`` (its rate over the bare env's).

CPU time (``time.process_time``) is used for the simulator so a shared machine's load matters
less; the rates are wall-clock. Usage: ``python -m ocrl.benchmarks.perf_walk [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ocrl.io import emit_json, provenance


def _episode_cpu(sim, seconds: float = 20.0, kp: float = 60.0, seed: int = 0) -> float | None:
    """CPU seconds of a PD-held ``seconds`` episode, or None if the integration diverges."""
    x = sim.standing_state()
    q_ref = x[3:10].copy()
    rng = np.random.default_rng(seed)
    x[3:10] += rng.normal(0, 0.03, 7)
    x[1] += 0.005
    sim.step(x, np.zeros(7))  # compile / load outside the timing
    t0 = time.process_time()
    try:
        for _ in range(int(round(seconds / sim.dt))):
            x, _ = sim.step(x, kp * (q_ref - x[3:10]))
    except FloatingPointError:
        return None
    return time.process_time() - t0


def bench_simulator(rk4_steps=(0.0005, 0.00025, 0.0001)) -> dict:
    from ocrl.models.leo_walk import LeoWalkSimulator

    default = LeoWalkSimulator(dt=0.03)
    cpu = min(_episode_cpu(default) for _ in range(3))
    out = {"episode_s": 20.0, "dt": 0.03, "default": {"method": default.method, "substep": default.h, "cpu_s": cpu}}
    out["default"]["real_time_factor"] = 20.0 / cpu
    out["target_real_time_factor"] = 20.0
    for h in rk4_steps:
        rk4 = LeoWalkSimulator(dt=0.03, substep=h, method="rk4")
        c = _episode_cpu(rk4)
        out.setdefault("rk4_tried", []).append({"substep": h, "cpu_s": c, "diverged": c is None})
        if c is not None:
            out["rk4_baseline"] = {"substep": rk4.h, "cpu_s": c, "real_time_factor": 20.0 / c}
            out["speedup_vs_rk4"] = c / cpu
            break
    return out


def bench_env(steps: int) -> float:
    from ocrl.learning.envs.leo_walk import LeoWalkEnv

    env = LeoWalkEnv(state="symmetric", seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    env.step(np.zeros(3))
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer learning steps")
    ap.add_argument("--steps", type=int, default=None, help="learning steps of the SARSA measurement")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from ocrl.benchmarks.studies.walking.study import ExploreConfig, run_cell

    steps = args.steps or (3000 if args.quick else 20_000)
    result = {"benchmark": "perf_walk", "simulator": bench_simulator()}
    env_rate = bench_env(steps)
    res = run_cell("egreedy", 0, ExploreConfig(steps=steps, test_every=10**9))
    result["env"] = {"steps_per_s": env_rate, "steps": steps}
    result["sarsa"] = {"steps_per_s": res["steps_per_s"], "steps": steps, "strategy": "egreedy"}
    result["learner_over_env"] = res["steps_per_s"] / env_rate
    result["provenance"] = provenance({"steps": steps, "quick": args.quick})
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
