"""Leo squat benchmark (issue 8): NMPC speed, compensator training speed and sample efficiency.

Prints one JSON object (and writes it with ``--out``):

* ``nmpc`` - RTI feedback / preparation milliseconds per sample and the real-time factor of a 15 s
  episode on the ideal and the Coulomb plant, with squats and costs (the baseline rows);
* ``env_steps_per_s`` - the compensation environment (plant + NMPC) with random actions, and the
  SB3 training steps per second on it (their ratio is SB3's share);
* ``training`` (unless ``--quick``) - for each ``--modes`` (MPML, CAL) learned on the Coulomb
  plant for ``--steps`` steps: the assessments every ``--every`` steps (one deterministic 15 s
  episode from each setpoint: squats, L_up, L_low), the steps until the compensated NMPC first
  does >= 3 squats with L_up and L_low within 20 % of ideal NMPC's (the issue's criterion), and
  the falls and constraint violations met during training.

``python -m ocrl.benchmarks.perf_squat [--quick] [--modes mpml cal] [--steps 50000] [--every 5000]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ocrl.io import provenance


def _nmpc_rows() -> dict:
    from ocrl.benchmarks.studies.squat.episode import run_squat
    from ocrl.ocp.problems.squat import squat_nmpc, squat_system

    system = squat_system()
    nmpc = squat_nmpc(system=system)
    out = {}
    for plant in ("ideal", "coulomb"):
        r = run_squat(nmpc, plant, system=system, start="lower")
        fb = [s["feedback_ms"] for s in r.stats]
        pr = [s.get("preparation_ms", 0.0) for s in r.stats]
        out[plant] = {
            **{k: v for k, v in r.summary().items() if k in ("squats", "L_up", "L_low", "falls", "failures")},
            "feedback_ms_median": float(np.median(fb)),
            "preparation_ms_median": float(np.median(pr)),
            "real_time_factor": float(r.t[-1] / r.meta["wall_s"]),
        }
    return out


def _env_speed(n: int = 300) -> float:
    from ocrl.learning.envs.leo_squat import LeoSquatCompensationEnv

    env = LeoSquatCompensationEnv(mode="mpml", seed=0, u_rl_max=2.0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0)


def _assess(model, mode: str, ideal: dict, u_rl_max: float) -> dict:
    from ocrl.benchmarks.studies.squat.rl import evaluate_compensator

    rows = [
        evaluate_compensator(model=model, mode=mode, start=start, rmse=False, u_rl_max=u_rl_max)
        for start in ("lower", "upper")
    ]
    squats = float(np.mean([r["squats"] for r in rows]))
    L_up = float(np.nanmean([r["L_up"] for r in rows]))
    L_low = float(np.nanmean([r["L_low"] for r in rows]))
    ok = squats >= 3 and L_up <= 1.2 * ideal["L_up"] and L_low <= 1.2 * ideal["L_low"]
    return {"squats": squats, "L_up": L_up, "L_low": L_low, "falls": sum(r["falls"] for r in rows), "ok": ok}


def _train(
    mode: str, steps: int, every: int, seed: int, sigma: float, ideal: dict, hyper: dict, save: str | None
) -> dict:
    from ocrl.benchmarks.studies.squat.rl import compensator_config, train_compensator
    from ocrl.learning.callbacks import PeriodicAssessment, SafetyMonitor

    kwargs = {"mode": mode, "steps": steps, "seed": seed, "sigma": sigma, **hyper}
    cfg = compensator_config(**kwargs)
    u_rl_max = cfg.env_kwargs["u_rl_max"]
    curve = []
    monitor = SafetyMonitor()
    t0 = time.perf_counter()

    def assess(model):
        row = {"steps": int(model.num_timesteps), **_assess(model, mode, ideal, u_rl_max), **monitor.summary()}
        row["wall_s"] = time.perf_counter() - t0
        curve.append(row)
        print(f"{mode} step {row['steps']}: {row}", flush=True)
        return row

    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(save) / f"{mode}_gamma{cfg.hyperparams['gamma']:g}_seed{seed}" if save else Path(tmp) / "run"
        model = train_compensator(
            run_dir, callback=PeriodicAssessment(assess, every), monitor=monitor, overwrite=True, **kwargs
        )["model"]
    wall = time.perf_counter() - t0
    first = next((r["steps"] for r in curve if r["ok"]), None)
    del model
    return {
        "mode": mode,
        "config": cfg.to_dict(),
        "run_dir": str(run_dir) if save else None,
        "steps_to_criterion": first,
        "criterion": ">= 3 squats, L_up and L_low within 20 % of ideal NMPC's (mean of both starts)",
        "train_steps_per_s": steps / wall,
        "safety": monitor.summary(),
        "curve": curve,
    }


def _continue(run_dir: str, steps: int, every: int, ideal: dict, save: str) -> dict:
    """Continue a saved run (weights, optimiser, replay buffer: :func:`ocrl.learning.sb3.continue_training`)
    in chunks of ``every`` steps, assessing after each; chunk ``k`` is saved in ``save/chunk<k>``.
    The falls of the continued steps are not monitored (``continue_training`` takes no callback)."""
    from ocrl.learning.sb3 import continue_training, load, load_config

    cfg = load_config(run_dir)
    mode, u_rl_max = cfg.env_kwargs["mode"], cfg.env_kwargs["u_rl_max"]
    done, prev, curve = 0, Path(run_dir), []
    t0 = time.perf_counter()
    while done < steps:
        n = min(every, steps - done)
        out = Path(save) / f"chunk{len(curve) + 1}"
        continue_training(prev, out, steps=n, seed=cfg.seed + len(curve) + 1)
        done += n
        model = load(out)
        row = {"steps": cfg.steps + done, **_assess(model, mode, ideal, u_rl_max), "wall_s": time.perf_counter() - t0}
        curve.append(row)
        print(f"{mode} step {row['steps']} (continued): {row}", flush=True)
        prev = out
    first = next((r["steps"] for r in curve if r["ok"]), None)
    return {"mode": mode, "continued_from": str(run_dir), "config": cfg.to_dict(), "steps_to_criterion": first,
            "criterion": ">= 3 squats, L_up and L_low within 20 % of ideal NMPC's (mean of both starts)",
            "train_steps_per_s": steps / (time.perf_counter() - t0), "curve": curve}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="NMPC and environment speeds only")
    ap.add_argument("--modes", nargs="+", default=["mpml", "cal"], choices=["mpml", "cal", "rl"])
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--every", type=int, default=5_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sigma", type=float, default=None, help="default: the mode's (MODE_DEFAULTS)")
    ap.add_argument("--hyper", default="{}", help='JSON overrides of compensator_config, e.g. \'{"gamma": 0.99}\'')
    ap.add_argument("--save", help="keep the trained runs in this folder (for ocrl.benchmarks.studies.squat.table)")
    ap.add_argument("--continue-from", metavar="RUN_DIR",
                    help="continue this saved run for --steps more (chunks of --every, assessed; needs --save)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.continue_from and not args.save:
        ap.error("--continue-from needs --save (where the continued chunks go)")
    nmpc = _nmpc_rows()
    report = {"benchmark": "perf_squat", "nmpc": nmpc, "env_steps_per_s": _env_speed()}
    if not args.quick:
        ideal = {"L_up": nmpc["ideal"]["L_up"], "L_low": nmpc["ideal"]["L_low"]}
        hyper = json.loads(args.hyper)
        if args.continue_from:
            report["training"] = [_continue(args.continue_from, args.steps, args.every, ideal, args.save)]
        else:
            report["training"] = [
                _train(m, args.steps, args.every, args.seed, args.sigma, ideal, hyper, args.save) for m in args.modes
            ]
        report["train_over_env"] = [t["train_steps_per_s"] / report["env_steps_per_s"] for t in report["training"]]
    report["provenance"] = provenance(vars(args))
    from ocrl.io import jsonable

    text = json.dumps(jsonable(report), indent=2, default=float)  # strict JSON: an unreached L is null
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
