"""The ``ocrl`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

__all__ = ["main", "build_parser"]


def _cmd_models_list(args: argparse.Namespace) -> int:
    from ocrl import models

    for name in models.list_systems():
        print(models.get_system(name))
    return 0


def _models_check(args: argparse.Namespace) -> int:
    from ocrl import models
    from ocrl.models.check import model_twin_errors, twin_errors
    from ocrl.models.robots import load_example_robot

    names = args.systems or models.list_systems()
    report = {"tolerance": args.tol, "samples": args.samples, "seed": args.seed, "systems": {}}
    ok = True
    for name in names:
        errs = twin_errors(models.get_system(name), args.samples, args.seed)
        report["systems"][name] = errs
        ok &= max(errs.values()) <= args.tol
    for robot in args.robots:
        errs = model_twin_errors(load_example_robot(robot), args.samples, args.seed)
        report["systems"][f"example-robot-data:{robot}"] = errs
        ok &= max(errs.values()) <= args.tol
    report["ok"] = bool(ok)
    print(json.dumps(report, indent=2))
    return 0 if ok else 1


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _cmd_ocp_swingup(args: argparse.Namespace) -> int:
    from ocrl.ocp.plotting import plot_trajectory
    from ocrl.ocp.swingup import solve_swingup

    if args.horizon is not None and args.horizon <= 0:
        raise ValueError(f"--horizon must be positive, got {args.horizon}")
    if args.dt is not None and args.dt <= 0:
        raise ValueError(f"--dt must be positive, got {args.dt}")
    if args.mu < 0:
        raise ValueError(f"--mu must be >= 0, got {args.mu}")
    sol = solve_swingup(
        args.mu,
        args.horizon,
        args.dt,
        solver=args.solver,
        qp=args.qp,
        integrator=args.integrator,
        multistart=not args.no_multistart,
    )
    out = {
        "status": sol.status,
        "success": sol.success,
        "cost": sol.cost,
        "solve_time_s": sol.solve_time_s,
        "build_time_s": sol.info["build_time_s"],
        "iterations": sol.iterations,
        "solver": sol.solver,
        "integrator": args.integrator,
        "mu": args.mu,
        "regret_hanging": sol.info["regret_hanging"],
        "hanging_cost": sol.info["hanging_cost"],
        "guess": sol.info.get("guess"),
        "multistart": sol.info.get("multistart"),
        "t": sol.t.tolist(),
        "x": sol.x.tolist(),
        "u": sol.u.tolist(),
    }
    if args.plot:
        plot_trajectory(
            sol.t,
            sol.x,
            sol.u,
            args.plot,
            title=f"swing-up OC, mu = {args.mu:g}, cost {sol.cost:.3f}",
            state_names=("s [m]", "phi [rad]", "sd [m/s]", "phid [rad/s]"),
            control_names=("F [N]",),
        )
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{sol.solver}: {sol.status} in {sol.iterations} iterations, {sol.solve_time_s:.3f} s "
            f"(winning guess: {out['guess']})"
        )
        print(f"cost {sol.cost:.6f}, regret of hanging still {out['regret_hanging']:.4f} (thesis: 11.73)")
        print(f"final state {[round(float(v), 4) for v in sol.x[-1]]}")
        if args.plot:
            print(f"figure written to {args.plot}")
    return 0 if sol.success else 1


def _cmd_nmpc_swingup(args: argparse.Namespace) -> int:
    from ocrl.ocp.swingup import run_nmpc_swingup

    if args.mu < 0 or args.model_mu < 0:
        raise ValueError("--mu and --model-mu must be >= 0")
    if args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if args.noise < 0:
        raise ValueError(f"--noise must be >= 0, got {args.noise}")
    out = run_nmpc_swingup(
        args.controller,
        args.mu,
        args.model_mu,
        args.qp,
        args.duration,
        args.noise,
        args.seed,
        estimator=args.estimator,
        mhe_mode=args.mhe_mode,
    )
    if args.plot:
        import numpy as np

        from ocrl.ocp.plotting import plot_trajectory
        from ocrl.ocp.swingup import solve_swingup

        oc = solve_swingup(args.mu)
        plot_trajectory(
            np.asarray(out["t"]),
            np.asarray(out["x"]),
            np.asarray(out["u"]),
            args.plot,
            title=f"{args.controller} closed loop, mu = {args.mu:g} (model {args.model_mu:g}), "
            f"regret {out['regret']:.3f}",
            state_names=("s [m]", "phi [rad]", "sd [m/s]", "phid [rad/s]"),
            control_names=("F [N]",),
            reference=(oc.t, oc.x, oc.u),
            labels=(args.controller, "OC"),
        )
    if args.json:
        print(json.dumps(out))
    else:
        t = out["timing"]
        print(
            f"{args.controller}: cost {out['cost']:.4f}, OC {out['oc_cost']:.4f}, regret {out['regret']:.4f}; "
            f"failures {out['failures']}, violations {out['violations']['total']}"
        )
        print("R2 vs OC: " + ", ".join(f"{k} {100 * v:.2f}%" for k, v in out["r2"].items()))
        if "mu_hat" in out:
            print(
                f"mu_hat: after 1.5 s {out['mu_hat'][min(30, len(out['mu_hat']) - 1)]:.4f}, "
                f"final {out['mu_hat'][-1]:.4f} (true {args.mu:g})"
            )
        for phase, st in t.items():
            print(f"{phase}: median {st['median']:.3f}, p95 {st['p95']:.3f}, max {st['max']:.3f}")
    return 0


#: ``ocrl squat --controller`` choices: the NMPC alone ("nmpc" = "rti"), the compensators, plain RL.
SQUAT_CONTROLLERS = ("nmpc", "rti", "inmpc", "cal", "mpml", "rl")


def _squat_learned(args: argparse.Namespace, system):
    """Train (or load the cached run of) a compensator / plain-RL policy; its test episode."""
    from ocrl.learning.squat_rl import MODE_DEFAULTS, TRAIN_STEPS, evaluate_compensator, train_compensator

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
    from ocrl.ocp.squat import THESIS_TABLE_4_1, run_squat, squat_nmpc, squat_rmse, squat_system

    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if args.sigma is not None and not (np.isfinite(args.sigma) and args.sigma >= 0):
        raise ValueError(f"--sigma must be >= 0, got {args.sigma}")
    learned = args.controller in ("cal", "mpml", "rl")
    if args.plant is None:
        args.plant = "coulomb" if learned else "ideal"
    from ocrl.ocp.squat import squat_heating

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
        from ocrl.ocp.leo_figures import plot_squat

        plot_squat(run, args.plot, system, title=f"{args.controller} on the {args.plant} plant",
                   reference=None if ideal is run else ideal)
        out["plot"] = args.plot
    if args.animate:
        from ocrl.ocp.leo_figures import animate_squat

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
    from ocrl.learning.squat_safety import safety_sweep

    try:
        u_rl_max = None if args.u_rl_max == "default" else _finite_float(args.u_rl_max)
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"--u-rl-max must be a number of volts or 'default': {exc}") from None
    res = safety_sweep(
        args.out, modes=args.modes, sigmas=args.sigmas, steps=args.steps, seeds=range(args.seeds),
        plant=args.plant, u_rl_max=u_rl_max, workers=args.workers, progress=True,
    )
    print(f"wrote {Path(args.out) / 'safety_sweep.json'} and {Path(args.out) / 'safety_sweep.png'}")
    print(f"{'mode':6s} {'sigma':>7s} {'falls':>6s} {'violating steps':>16s}")
    for c in res["cells"]:
        print(f"{c['mode']:6s} {c['sigma']:7g} {c.get('falls'):6d} {c.get('violations'):16d}")
    return 0


def _print_curriculum_summary(res: dict) -> None:
    """Table 6.4 at both targets, success against direct learning, and falls per phase."""

    def fmt(c):
        if c["mean"] is None:
            return "-"
        return f"{c['mean']:.3g}" + ("" if c["ci95"] is None else f" +-{c['ci95']:.2g}")

    rule = res["target_rule"]
    what = "given" if rule == "given" else f"{rule}; 63 % of direct learning's best 10 % window"
    tables = [(res["target_return"], what, res["table"])]
    if res.get("at_thesis_target"):
        tables.append((res["thesis_target_return"], "the thesis's Table 6.4 threshold", res["at_thesis_target"]))
    for tgt, what, table in tables:
        print(f"target return: {'-' if tgt is None else f'{tgt:.1f}'} ({what})")
        print(f"{'group':24s} {'runs':>4s} {'success %':>9s} {'time h':>12s} {'falls to target':>16s} "
              f"{'p (Welch)':>9s} {'change %':>8s}")  # fmt: skip
        for g, e in table.items():
            v = e.get("vs_direct", {})
            p, d = v.get("welch_p"), v.get("falls_reduction_pct")
            print(f"{g:24s} {e['runs']:4d} {e['success_pct'] or 0:9.1f} {fmt(e['time_h']):>12s} "
                  f"{fmt(e['falls_to_target']):>16s} {'-' if p is None else f'{p:.3g}':>9s} "
                  f"{'-' if d is None else f'{-d:+.1f}':>8s}")  # fmt: skip
        for g, e in table.items():
            sv = e.get("success_vs_direct")
            if sv:
                print(f"  {g}: reached by {sv['reached'][0]}/{sv['of'][0]} runs against direct's "
                      f"{sv['reached'][1]}/{sv['of'][1]} (Fisher p {sv['fisher_p']:.3g})")  # fmt: skip
    for g, fb in (res.get("falls_budget") or {}).items():
        print(f"falls per phase, {g} against direct learning between the same steps:")
        for ph in [*fb["phases"], {"label": "whole budget", **fb["total"]}]:
            label = ph.get("label") or f"steps {ph['steps'][0]}-{ph['steps'][1]}"
            p, d = ph.get("welch_p"), ph.get("change_pct")
            print(f"  {label}: {fmt(ph['curriculum'])} vs {fmt(ph['direct'])} "
                  f"({'-' if d is None else f'{d:+.1f} %'}, Welch p {'-' if p is None else f'{p:.3g}'})")


def _cmd_curriculum(args: argparse.Namespace) -> int:
    from ocrl.learning.curriculum.runner import CurriculumConfig
    from ocrl.learning.curriculum.study import curriculum_study

    if args.seeds < 1:
        raise ValueError("--seeds must be >= 1")
    env_kwargs = {}
    if args.torso_mass_scale is not None:
        if args.system != "leo":
            raise ValueError("--torso-mass-scale applies to --system leo only")
        env_kwargs["torso_mass_scale"] = args.torso_mass_scale
    curricula = [c for c in args.curriculum if c != "direct"]
    base = CurriculumConfig(
        system=args.system, curriculum=curricula[0] if curricula else "direct", options=args.options,
        switch=args.switch, total_steps=args.steps, algo=args.algo, rnn_model=args.rnn_model,
        tim_steps=tuple(args.tim_steps) if args.tim_steps else None, env_kwargs=env_kwargs,
    )  # fmt: skip
    variants = [(c, "" if c == "direct" else args.options, "tim" if c == "direct" else args.switch)
                for c in args.curriculum]  # fmt: skip
    res = curriculum_study(args.out, base, variants, args.seeds, workers=args.workers, dask=args.dask,
                           first_seed=args.first_seed, checkpoint_every=args.checkpoint_every,
                           adam=args.adam)  # fmt: skip
    out = Path(args.out)
    print(f"wrote {out / 'curriculum.json'}, {out / 'curriculum.csv'} and {out / 'curriculum.png'}")
    _print_curriculum_summary(res)
    return 1 if res["failures"] else 0


def _cmd_curriculum_status(args: argparse.Namespace) -> int:
    from ocrl.learning.curriculum.study import study_status

    rows = study_status(args.out)
    print(f"{'cell':28s} {'state':10s} {'step':>15s} {'falls':>6s} {'peak':>7s} {'final':>7s} {'wall min':>8s}")
    for r in rows:
        if r["state"] == "failed":
            print(f"{r['cell']:28s} failed     {r['error']}")
            continue
        pk, fi = r.get("peak_return"), r.get("final_return")
        step = "?" if r["step"] is None else f"{r['step']}/{r['budget']}"
        falls = "?" if r["falls"] is None else str(r["falls"])
        wall = "?" if r["wall_s"] is None else f"{r['wall_s'] / 60:.1f}"
        print(f"{r['cell']:28s} {r['state']:10s} {step:>15s} {falls:>6s} {'-' if pk is None else f'{pk:.0f}':>7s} "
              f"{'-' if fi is None else f'{fi:.0f}':>7s} {wall:>8s}")  # fmt: skip
    if args.windows is not None:
        _print_testing_windows(args.out, args.windows)
    if args.summary:
        from ocrl.learning.curriculum.study import finished_summary

        res = finished_summary(args.out, target=args.target)
        print(f"summary of the {res['runs']} finished runs (not written to a file):")
        _print_curriculum_summary(res)
    return 0


def _print_testing_windows(out: str, every: int) -> None:
    from ocrl.learning.curriculum.study import finished_runs, testing_windows

    for name, run in finished_runs(out):
        print(f"{name}: per {every} learning steps (testing episodes: mean return, seconds, % fallen, distance m)")
        print(f"  {'steps':>15s} {'task':8s} {'falls':>6s} {'tests':>5s} {'return':>8s} {'s':>6s} {'fell %':>6s} "
              f"{'dist m':>7s}")  # fmt: skip
        for w in testing_windows(run, every):
            print(f"  {w['start']:>7d}-{w['end']:<7d} {w['task']:8s} {w['falls']:>6d} {w['tests']:>5d} "
                  f"{w['return']:>8.0f} {w['seconds']:>6.1f} {w['fell_pct']:>6.0f} {w['distance']:>7.2f}")  # fmt: skip


def _cmd_curriculum_rnn(args: argparse.Namespace) -> int:
    from ocrl.learning.curriculum.cem import CEConfig
    from ocrl.learning.curriculum.dataset import switch_dataset, train_switch_model
    from ocrl.learning.curriculum.runner import CurriculumConfig

    base = CurriculumConfig(system=args.system, curriculum=args.curriculum, options=args.options,
                            total_steps=args.steps, seed=args.seed)  # fmt: skip
    ce = CEConfig(iterations=args.iterations, n_runs=args.runs, quantum=args.quantum, seed=args.seed)
    res = switch_dataset(base, args.target, args.max_steps, args.out, ce=ce)
    out = Path(args.out)
    print(f"wrote {out / 'dataset.json'} ({len(res['dataset'])} runs reached the target and were kept)")
    if not res["dataset"]:
        print("ocrl: no run reached the target; no switching network trained", file=sys.stderr)
        return 1
    info = train_switch_model(res, out / "switch_gru.pt", seed=args.seed)
    print(f"wrote {out / 'switch_gru.pt'} (validation accuracy {info.get('final_val_accuracy')}); use it with "
          f"ocrl curriculum --switch rnn --rnn-model {out / 'switch_gru.pt'}")  # fmt: skip
    return 0


def _cmd_explore(args: argparse.Namespace) -> int:
    from ocrl.learning.exploration_study import EXTRA_COLUMNS, TABLE_COLUMNS, ExploreConfig, exploration_study

    if args.steps < 1 or args.seeds < 1:
        raise ValueError("--steps and --seeds must be >= 1")
    cfg = ExploreConfig(steps=args.steps, episode_seconds=args.episode_seconds)
    res = exploration_study(
        args.out, strategies=args.strategy, seeds=args.seeds, cfg=cfg, workers=args.workers, dask=args.dask
    )
    out = Path(args.out)
    print(f"wrote {out / 'explore.csv'}, {out / 'explore.json'} and {out / 'explore.png'}")

    def fmt(v):
        mean, ci = v
        if mean is None:
            return "-"
        return f"{mean:.3g}" + ("" if ci is None else f" +-{ci:.2g}")

    cols = (*TABLE_COLUMNS, *EXTRA_COLUMNS)
    print(f"{'strategy':9s} " + " ".join(f"{c:>16s}" for c in cols) + "   (thesis Table 2.2 below each)")
    for name, e in res["table"].items():
        print(f"{name:9s} " + " ".join(f"{fmt(e[c]):>16s}" for c in cols))
        if e["thesis"]:
            print(f"{'  thesis':9s} " + " ".join(f"{fmt(e['thesis'][c]):>16s}" for c in TABLE_COLUMNS))
    if res["orderings"]:
        print("thesis orderings reproduced:", res["orderings"])
    return 1 if res["failures"] else 0


def _cmd_diffmodel(args: argparse.Namespace) -> int:
    from ocrl.learning.diffmodel import DiffModelConfig, diffmodel_study

    kw = {"system": args.system, "budget": args.budget}
    if args.preset == "thesis-ddpg":
        from ocrl.learning.diffmodel import THESIS_DDPG

        kw.update(THESIS_DDPG)
    for name in ("pretrain_steps", "iterations", "retrain_steps", "eval_every", "algo", "pretrain_target",
                 "pretrain_attempts"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    res = diffmodel_study(args.out, DiffModelConfig(**kw), seeds=args.seeds, workers=args.workers, dask=args.dask)
    out = Path(args.out)
    print(f"wrote {out / 'diffmodel.json'}, {out / 'diffmodel.csv'} and {out / 'diffmodel.png'}")
    print(f"true-system samples to reach return {res['target_return']:g} (mean +- 95 % CI over the seeds that did):")
    for m, e in res["methods"].items():
        s = e["samples_to_target"]
        half = "" if s["ci95"] is None else f" +-{s['ci95']:.0f}"
        txt = "not reached" if not s["n"] else f"{s['mean']:.0f}" + half
        thesis = f"   (thesis {e['thesis_samples']})" if e["thesis_samples"] else ""
        print(f"  {m:10s} {txt:>16s} in {s['n']}/{s['of']} seeds{thesis}")
    red = res["mse_reduction"]
    if red.get("n"):
        print(f"difference model: MSE reduced by {100 * red['mean']:.1f} % (thesis 99.8 % on the pendulum)")
    return 1 if res["failures"] else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ocrl`` (one sub-command per job)."""
    parser = argparse.ArgumentParser(
        prog="ocrl", description="ocrl: optimal control, NMPC, estimation and RL compensators for robots."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p_models = sub.add_parser("models", help="list the robot models and check their CasADi twins")
    msub = p_models.add_subparsers(dest="action", metavar="ACTION")
    msub.required = True
    p_list = msub.add_parser("list", help="list the systems with their states, controls and parameters")
    p_list.set_defaults(func=_cmd_models_list)
    p_check = msub.add_parser("check", help="compare every system's CasADi twin with Pinocchio (JSON report)")
    p_check.add_argument("--systems", nargs="*", help="systems to check (default: all)")
    p_check.add_argument("--robots", nargs="*", default=["double_pendulum"], help="example-robot-data robots")
    p_check.add_argument("--samples", type=int, default=20, help="random states per system")
    p_check.add_argument("--seed", type=int, default=0)
    p_check.add_argument("--tol", type=float, default=1e-9, help="largest accepted relative error")
    p_check.set_defaults(func=_models_check)

    p_ocp = sub.add_parser("ocp", help="solve optimal control problems")
    osub = p_ocp.add_subparsers(dest="action", metavar="PROBLEM")
    osub.required = True
    p_sw = osub.add_parser("swingup", help="the cart-pendulum swing-up OCP of the thesis (SPEC numbers)")
    p_sw.add_argument("--mu", type=_finite_float, default=0.0, help="pendulum friction (N s m^-2), default 0")
    p_sw.add_argument("--horizon", type=_finite_float, default=None, help="horizon T in s (default 5)")
    p_sw.add_argument("--dt", type=_finite_float, default=None, help="sampling time in s (default 0.05)")
    p_sw.add_argument("--solver", choices=["ipopt", "sqp"], default="ipopt")
    p_sw.add_argument("--qp", choices=["osqp", "proxsuite"], default="proxsuite", help="QP backend of the SQP")
    p_sw.add_argument("--integrator", choices=["rk4", "cvodes"], default="rk4")
    p_sw.add_argument("--no-multistart", action="store_true", help="one solve from the resting guess")
    p_sw.add_argument("--json", action="store_true", help="print one JSON object")
    p_sw.add_argument("--plot", metavar="FILE", help="write a figure of states and force")
    p_sw.set_defaults(func=_cmd_ocp_swingup)

    p_nmpc = sub.add_parser("nmpc", help="run NMPC closed loops on the plant")
    nsub = p_nmpc.add_subparsers(dest="action", metavar="PROBLEM")
    nsub.required = True
    p_ns = nsub.add_parser("swingup", help="cart-pendulum swing-up closed loop (iNMPC or RTI)")
    p_ns.add_argument("--controller", choices=["inmpc", "rti"], default="rti")
    p_ns.add_argument("--mu", type=_finite_float, default=0.0, help="the plant's (true) friction")
    p_ns.add_argument("--model-mu", type=_finite_float, default=0.0, help="the controller's model friction")
    p_ns.add_argument(
        "--qp",
        choices=["auto", "proxsuite", "osqp", "hpipm", "proxsuite-sparse", "osqp-sparse"],
        default="auto",
        help="QP backend of the RTI",
    )
    p_ns.add_argument("--duration", type=_finite_float, default=5.0)
    p_ns.add_argument("--noise", type=_finite_float, default=0.0, help="measurement noise std (all states)")
    p_ns.add_argument("--seed", type=int, default=0)
    p_ns.add_argument(
        "--estimator",
        choices=["mhe", "ekf", "ukf"],
        default=None,
        help="adaptive control: estimate mu on-line and feed it to the controller",
    )
    p_ns.add_argument(
        "--mhe-mode",
        choices=["ideal", "rti"],
        default="ideal",
        help="MHE solved to convergence (ideal) or one Gauss-Newton step per sample (rti)",
    )
    p_ns.add_argument("--json", action="store_true")
    p_ns.add_argument("--plot", metavar="FILE")
    p_ns.set_defaults(func=_cmd_nmpc_swingup)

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
    p_sq.add_argument("--sigma", type=_finite_float, default=None,
                      help="exploration innovation du' = 0.5 du + N(0, sigma), in action units "
                      "(default 0.2 for cal, 0.05 otherwise)")
    p_sq.add_argument("--gamma", type=_finite_float, default=None, help="discount of cal/mpml/rl (default 0.97)")
    p_sq.add_argument("--run-dir", default=None,
                      help="where the trained policy is saved / loaded (default results/squat/<config>)")
    p_sq.add_argument("--plant", default=None,
                      help="the simulated plant: ideal or coulomb, optionally +springs (App. B.2 hip springs), "
                      "+delay (13 ms) and +thermal (motor heating, temperature-dependent friction), e.g. "
                      "coulomb+thermal; learned controllers train on it too. Default: ideal for the NMPC, "
                      "coulomb for cal/mpml/rl")
    p_sq.add_argument("--temperature", type=_finite_float, default=None,
                      help="motor temperature at the start of the test episode (degC, +thermal plants)")
    p_sq.add_argument("--start", choices=["lower", "upper"], default=None, help="default: random with --seed")
    p_sq.add_argument("--seed", type=int, default=0)
    p_sq.add_argument("--duration", type=_finite_float, default=None, help="episode length (s, default 15)")
    p_sq.add_argument("--json", action="store_true")
    p_sq.add_argument("--plot", metavar="FILE", help="root height, setpoints and voltages")
    p_sq.add_argument("--animate", metavar="FILE.gif", help="stick-figure animation of Leo")
    p_sq.set_defaults(func=_cmd_squat)

    p_ss = sub.add_parser(
        "squat-safety", help="falls and constraint violations while learning the squat at several sigma (Fig. 4.4)"
    )
    p_ss.add_argument("--modes", nargs="+", choices=["cal", "mpml", "rl"], default=["cal", "mpml", "rl"])
    p_ss.add_argument("--sigmas", nargs="+", type=_finite_float, default=[0.02, 0.1, 0.3],
                      help="exploration innovations in action units (x --u-rl-max volts)")
    p_ss.add_argument("--steps", type=int, default=10_000, help="training steps per cell (thesis: 10^6)")
    p_ss.add_argument("--seeds", type=int, default=1, help="seeds 0..K-1 per cell")
    p_ss.add_argument("--plant", default="coulomb", help="as for ocrl squat (e.g. coulomb, coulomb+thermal)")
    p_ss.add_argument("--u-rl-max", default="10",
                      help="volts of a full action for every mode, or 'default' for each mode's own "
                      "(2 V for the compensators, 10 V for plain RL); default 10")
    p_ss.add_argument("--workers", type=int, default=1, help="cells trained side by side")
    p_ss.add_argument("--out", default="results/squat_safety", help="result folder (finished cells are kept)")
    p_ss.set_defaults(func=_cmd_squat_safety)

    p_ex = sub.add_parser(
        "explore", help="exploration strategies' hardware damage while SARSA learns Leo walking (Ch. 2, Table 2.2)"
    )
    p_ex.add_argument("--strategy", nargs="+", default=None,
                      help="greedy egreedy pada pada2 ou epada eou oupada acou (default: all)")
    p_ex.add_argument("--steps", type=int, default=100_000,
                      help="learning steps per cell (0.033 s each; authors: 10^6)")
    p_ex.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 per strategy (thesis: 50)")
    p_ex.add_argument("--episode-seconds", type=_finite_float, default=25.0, help="episode length (Ch. 2: 25 s)")
    p_ex.add_argument("--workers", type=int, default=1, help="cells run side by side (local process pool)")
    p_ex.add_argument("--dask", default=None, metavar="ADDRESS", help="run the cells on this Dask scheduler")
    p_ex.add_argument("--out", default="results/explore", help="result folder (finished cells are kept)")
    p_ex.set_defaults(func=_cmd_explore)

    p_dm = sub.add_parser(
        "diffmodel", help="difference-model RL against warm and cold start on the true system (Ch. 5, Table 5.2)"
    )
    p_dm.add_argument("--system", choices=["inverted_pendulum", "leo_walk"], default="inverted_pendulum")
    p_dm.add_argument("--budget", type=int, default=90_000, help="true-system samples of the warm and cold baselines")
    p_dm.add_argument("--seeds", type=int, default=3)
    p_dm.add_argument("--algo", choices=["td3", "ddpg", "sac"], default=None, help="default sac")
    p_dm.add_argument("--preset", choices=["thesis-ddpg"], default=None,
                      help="the thesis's DDPG and OU noise (Ch. 5.5.3) for all methods; other flags still apply")
    p_dm.add_argument("--pretrain-steps", type=int, default=None, help="steps on the idealised model (default 40k)")
    p_dm.add_argument("--pretrain-target", type=_finite_float, default=None,
                      help="pre-train again (new seed) until the return on the idealised model reaches this")
    p_dm.add_argument("--pretrain-attempts", type=int, default=None, help="at most this many pre-trainings (default 1)")
    p_dm.add_argument("--iterations", type=int, default=None, help="difference-model iterations (default 3)")
    p_dm.add_argument("--retrain-steps", type=int, default=None,
                      help="policy steps on the augmented model per iteration")
    p_dm.add_argument("--eval-every", type=int, default=None, help="true samples between assessments (default 3750)")
    p_dm.add_argument("--workers", type=int, default=1, help="seeds run side by side")
    p_dm.add_argument("--dask", default=None, metavar="ADDRESS")
    p_dm.add_argument("--out", default="results/diffmodel")
    p_dm.set_defaults(func=_cmd_diffmodel)

    p_cu = sub.add_parser(
        "curriculum", help="curriculum learning against direct learning: falls to 63 %% of the direct return (Ch. 6)"
    )
    p_cu.add_argument("--system", choices=["leo", "hopper", "halfcheetah", "walker2d"], default="leo")
    p_cu.add_argument("--curriculum", nargs="+", choices=["direct", "2task", "3task"], default=["direct", "2task"],
                      help="curricula to run (default: direct 2task)")
    p_cu.add_argument("--options", default="pv,rb",
                      help="transfer options at task changes: pv, rb, rr, comma-joined; per change with '+' "
                      "(e.g. pv,rb+pv,rb for 3task); default pv,rb")
    p_cu.add_argument("--switch", default="tim", help="tim, bal1, bal2, bal5, bal10 or rnn (default tim)")
    p_cu.add_argument("--rnn-model", default=None, help="trained task-switch GRU for --switch rnn")
    p_cu.add_argument("--steps", type=int, default=None,
                      help="learning steps per run (default Ch. 6: leo 3e5, hopper/halfcheetah 6e5, walker2d 7e5)")
    p_cu.add_argument("--tim-steps", type=int, nargs="+", default=None,
                      help="TIM: steps of each task but the last (default 17 %% of the budget; 3task 7 %% and 10 %%)")
    p_cu.add_argument("--algo", choices=["ddpg", "td3"], default="ddpg")
    p_cu.add_argument("--torso-mass-scale", type=_finite_float, default=None,
                      help="Leo: perturbed model, torso mass x this (e.g. 1.6)")
    p_cu.add_argument("--seeds", type=int, default=8, help="seeds 0..K-1 per curriculum (thesis: 16)")
    p_cu.add_argument("--first-seed", type=int, default=0,
                      help="start at this seed (a second process can take other seeds of the same --out)")
    p_cu.add_argument("--workers", type=int, default=1, help="runs side by side (local process pool)")
    p_cu.add_argument("--dask", default=None, metavar="ADDRESS", help="run the cells on this Dask scheduler")
    p_cu.add_argument("--checkpoint-every", type=int, default=50_000, metavar="STEPS",
                      help="a running run saves its whole state this often; a killed study resumes it from there")
    p_cu.add_argument("--adam", choices=["fused", "single"], default="fused",
                      help="Adam implementation (same update; fused is ~10 %% faster per step; runs before "
                           "it existed used single)")
    p_cu.add_argument("--out", default="results/curriculum", help="result folder (finished runs are kept)")
    p_cu.set_defaults(func=_cmd_curriculum)

    p_cs = sub.add_parser("curriculum-status", help="finished and checkpointed cells of a curriculum study folder")
    p_cs.add_argument("out", help="the study's --out folder")
    p_cs.add_argument("--summary", action="store_true",
                      help="also print Table 6.4 and the falls per phase over the finished runs so far")  # fmt: skip
    p_cs.add_argument("--target", type=_finite_float, default=None, metavar="RETURN",
                      help="with --summary: this target return instead of 63 %% of the folder's direct learning "
                           "(e.g. an earlier study's target_return)")  # fmt: skip
    p_cs.add_argument("--windows", type=int, default=None, metavar="STEPS",
                      help="also print each finished run's course per STEPS learning steps: falls and the testing "
                           "episodes' return, duration, falls and distance (e.g. 25000)")  # fmt: skip
    p_cs.set_defaults(func=_cmd_curriculum_status)

    p_cr = sub.add_parser(
        "curriculum-rnn",
        help="train the RNN switching strategy: cross-entropy search over TIM curricula, then the GRU (Ch. 6.3.2)",
    )
    p_cr.add_argument("--system", choices=["leo", "hopper", "halfcheetah", "walker2d"], default="leo")
    p_cr.add_argument("--curriculum", choices=["2task", "3task"], default="3task")
    p_cr.add_argument("--options", default="pv,rb", help="transfer options at the task changes (as for curriculum)")
    p_cr.add_argument("--target", type=_finite_float, required=True,
                      help="return to reach: 63 %% of direct learning's (target_return of ocrl curriculum's JSON)")
    p_cr.add_argument("--max-steps", type=int, nargs="+", required=True,
                      help="largest duration of each task but the last (e.g. 30000 90000 for 3task)")
    p_cr.add_argument("--steps", type=int, default=None, help="learning steps per run (default: the system's)")
    p_cr.add_argument("--runs", type=int, default=96, help="runs per cross-entropy iteration (thesis 96)")
    p_cr.add_argument("--iterations", type=int, default=6, help="cross-entropy iterations (thesis 6)")
    p_cr.add_argument("--quantum", type=int, default=1000, help="steps per duration unit")
    p_cr.add_argument("--seed", type=int, default=0)
    p_cr.add_argument("--out", default="results/curriculum_rnn", help="result folder (finished runs are kept)")
    p_cr.set_defaults(func=_cmd_curriculum_rnn)

    from ocrl.learning.cli import add_parser as add_rl_parser

    add_rl_parser(sub)

    from ocrl.benchmarks.regret.cli import add_parser as add_regret_parser

    add_regret_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ocrl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"ocrl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
