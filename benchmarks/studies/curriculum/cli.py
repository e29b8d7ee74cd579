"""The curriculum study's commands: ``ocrl curriculum``, ``curriculum-status``, ``curriculum-rnn``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ocrl.benchmarks.cli_args import finite_float

__all__ = ["add_parsers"]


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
    from ocrl.benchmarks.studies.curriculum.study import curriculum_study
    from ocrl.learning.curriculum.runner import CurriculumConfig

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
    from ocrl.benchmarks.studies.curriculum.study import study_status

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
        from ocrl.benchmarks.studies.curriculum.study import finished_summary

        res = finished_summary(args.out, target=args.target)
        print(f"summary of the {res['runs']} finished runs (not written to a file):")
        _print_curriculum_summary(res)
    return 0

def _print_testing_windows(out: str, every: int) -> None:
    from ocrl.benchmarks.studies.curriculum.study import finished_runs, testing_windows

    for name, run in finished_runs(out):
        print(f"{name}: per {every} learning steps (testing episodes: mean return, seconds, % fallen, distance m)")
        print(f"  {'steps':>15s} {'task':8s} {'falls':>6s} {'tests':>5s} {'return':>8s} {'s':>6s} {'fell %':>6s} "
              f"{'dist m':>7s}")  # fmt: skip
        for w in testing_windows(run, every):
            print(f"  {w['start']:>7d}-{w['end']:<7d} {w['task']:8s} {w['falls']:>6d} {w['tests']:>5d} "
                  f"{w['return']:>8.0f} {w['seconds']:>6.1f} {w['fell_pct']:>6.0f} {w['distance']:>7.2f}")  # fmt: skip

def _cmd_curriculum_rnn(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.curriculum.dataset import switch_dataset, train_switch_model
    from ocrl.learning.curriculum.cem import CEConfig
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


def add_parsers(sub) -> None:
    """Register the study's commands on the ``ocrl`` sub-parsers."""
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
    p_cu.add_argument("--torso-mass-scale", type=finite_float, default=None,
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
    p_cs.add_argument("--target", type=finite_float, default=None, metavar="RETURN",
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
    p_cr.add_argument("--target", type=finite_float, required=True,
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
