"""ocrl's real-time iteration beside acados' on the same problems and plant.

Both controllers solve the same OCP built from the project's CasADi model (RK4 with the OCP's
substeps, the Gauss-Newton Hessian of the stage cost, the discount as a per-stage cost scaling,
the same bounds and path constraints; acados through :class:`~ocrl.benchmarks.acados_peer.AcadosRTI`),
start from the same IPOPT solution and run on the same plant, alternating run by run
(``--repeats`` interleaved repetitions). Each controller lives in its own worker process: acados
and CasADi ship HPIPM and BLASFEO under the same library names, so in one process the second to
load would run on the first one's builds (acados' are tuned for the CPU, CasADi's generic).
Per phase (feedback: measured state in, control out; preparation: the work for the next sample)
the JSON holds the median and p95 of the wall and the CPU time per sample for each controller,
the ratios ocrl / acados, and the closed-loop costs, which must agree.

Problems: ``swingup`` (cart-pendulum, 60 intervals of 0.05 s, |s| <= 2.4 m, |F| <= 150 N, 5 s
closed loop) and ``squat`` (Leo squatting, 30 intervals of 1/30 s, least-squares cost, centre of
mass over the foot, 15 s episode on the idealized plant). ``--load N`` starts N busy processes
beside the benchmark (and stops them): a robot computer that is doing other work.

BLAS and OpenMP run single-threaded in this process (set before NumPy loads), as the controllers'
hot paths do. acados is not a dependency: without ``--acados-dir`` (or ``$ACADOS_SOURCE_DIR``) the
benchmark prints why it skipped and exits 0.

Usage: ``python -m ocrl.benchmarks.perf_vs_acados --acados-dir DIR [--problems swingup squat]
[--repeats 5] [--load 2] [--out FILE]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from ocrl.io import emit_json, provenance  # noqa: E402

PHASES = ("feedback", "preparation")
#: relative difference of the closed-loop costs accepted as agreement (QP tolerances differ)
COST_RTOL = 1e-2


@contextmanager
def background_load(n: int):
    """``n`` busy processes for the duration of the block."""
    def normal_priority() -> None:  # the load never inherits a real-time policy of this process
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=normal_priority)
             for _ in range(max(0, int(n)))]
    try:
        time.sleep(0.5 if procs else 0.0)  # let them get going
        yield len(procs)
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def _phase_samples(stats: list[dict], phase: str) -> tuple[list[float], list[float]]:
    wall = [s[f"{phase}_ms"] for s in stats if f"{phase}_ms" in s]
    cpu = [s[f"{phase}_cpu_ms"] for s in stats if f"{phase}_cpu_ms" in s]
    return wall, cpu


def _summary(samples: list[float]) -> dict[str, float | None]:
    if not samples:
        return {"median": None, "p95": None, "n": 0}
    a = np.asarray(samples)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


# ------------------------------------------------------------------ problems (built in the workers)
def _swingup(which: str, acados, build_dir: str):
    """``(controller, run)`` of the swing-up for ``which`` in ``ocrl``, ``acados_fc``, ``acados_pc``."""
    from ocrl import models
    from ocrl.ocp import IpoptSolver, RealTimeIteration, simulate_closed_loop, solve_multistart
    from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp

    ocp = swingup_ocp(0.0, horizon=3.0)
    cart = models.get_system("cart_pendulum")
    if which == "ocrl":
        ctrl = RealTimeIteration(ocp)
    else:
        from ocrl.benchmarks.acados_peer import AcadosRTI

        ipopt = IpoptSolver(ocp)

        def init(x0):  # the plan ocrl's reset starts from: its IPOPT multistart
            sol = solve_multistart(ipopt, x0=x0, p=ocp.p)
            return sol.x, sol.u

        qp = {"acados_fc": "FULL_CONDENSING_HPIPM", "acados_pc": "PARTIAL_CONDENSING_HPIPM"}[which]
        ctrl = AcadosRTI(ocp, acados, qp, build_dir=build_dir, init=init, name="swingup")

    def run():
        res = simulate_closed_loop(cart, ctrl, SWINGUP.x0, 5.0, SWINGUP.dt, p_true=[0.0], cost=SWINGUP.cost,
                                   gamma=SWINGUP.gamma)
        return float(res.cost), res.stats, res.failures

    info = {"N": ocp.N, "dt": ocp.dt, "nx": ocp.nx, "nu": ocp.nu, "substeps": ocp.substeps, "duration_s": 5.0}
    if which == "ocrl":
        info.update(ocrl_backend=ctrl.backend, ocrl_condensing_blocks=getattr(ctrl, "condensing_blocks", None))
    return ctrl, run, info


def _squat(which: str, acados, build_dir: str):
    from ocrl.benchmarks.studies.squat.episode import run_squat
    from ocrl.ocp.problems.squat import squat_nmpc, squat_ocp

    ocp = squat_ocp()
    if which == "ocrl":
        ctrl = squat_nmpc()
    else:
        from ocrl.benchmarks.acados_peer import AcadosRTI
        from ocrl.ocp import IpoptSolver

        ipopt = IpoptSolver(ocp, tol=1e-6, codegen=False)  # squat_nmpc's initialisation

        def init(x0):
            sol = ipopt.solve(x0=x0, p=ocp.p)
            return sol.x, sol.u

        qp = {"acados_fc": "FULL_CONDENSING_HPIPM", "acados_pc": "PARTIAL_CONDENSING_HPIPM"}[which]
        ctrl = AcadosRTI(ocp, acados, qp, build_dir=build_dir, init=init, name="squat")

    def run():
        r = run_squat(ctrl, "ideal", start="lower")
        return float(np.sum(r.L)), r.stats, r.failures

    info = {"N": ocp.N, "dt": ocp.dt, "nx": ocp.nx, "nu": ocp.nu, "substeps": ocp.substeps, "duration_s": 15.0,
            "cost": "sum of the stage costs L over the episode"}
    if which == "ocrl":
        info.update(ocrl_backend=ctrl.backend, ocrl_condensing_blocks=getattr(ctrl, "condensing_blocks", None))
    return ctrl, run, info


PROBLEMS = {"swingup": _swingup, "squat": _squat}
CONTROLLERS = ("ocrl", "acados_fc", "acados_pc")


def _worker(conn, problem: str, which: str, acados_dir: str | None, build_dir: str, realtime: int) -> None:
    """One controller in its own process: build, warm up, then one closed loop per request."""
    acados = None
    if which != "ocrl":
        from ocrl.benchmarks.acados_peer import load_acados

        acados, _ = load_acados(acados_dir)
    _, run, info = PROBLEMS[problem](which, acados, build_dir)
    run()  # warm-up: first calls, caches, page faults
    if realtime:
        from ocrl.ocp.realtime import realtime_priority

        ctx = realtime_priority(realtime)
        ctx.__enter__()  # for the rest of this worker's life
    conn.send(info)
    while conn.recv() == "run":
        cost, stats, fails = run()
        samples = {p: _phase_samples(stats, p) for p in PHASES}
        conn.send((cost, fails, samples))
    conn.close()


def bench(problem: str, acados_dir: str | None, build_dir: str, repeats: int, load: int,
          realtime: int) -> dict[str, Any]:
    """Interleaved repetitions under ``load`` busy processes, one worker process per controller;
    per controller and phase the pooled samples' median and p95 (wall and CPU), its costs and
    failures; ratios against acados."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    workers = {}
    info: dict[str, Any] = {}
    for name in CONTROLLERS:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, problem, name, acados_dir, build_dir, realtime), daemon=True)
        proc.start()
        workers[name] = (proc, parent)
    for _proc, conn in workers.values():
        info.update(conn.recv())
    samples = {name: {p: {"wall": [], "cpu": []} for p in PHASES} for name in CONTROLLERS}
    costs = {name: [] for name in CONTROLLERS}
    failures = {name: 0 for name in CONTROLLERS}
    t0 = time.perf_counter()
    try:
        with background_load(load) as n_load:
            for _ in range(repeats):
                for name, (_, conn) in workers.items():
                    conn.send("run")
                    cost, fails, smp = conn.recv()
                    costs[name].append(cost)
                    failures[name] += fails
                    for p in PHASES:
                        samples[name][p]["wall"] += smp[p][0]
                        samples[name][p]["cpu"] += smp[p][1]
    finally:
        for proc, conn in workers.values():
            conn.send("stop")
            proc.join(timeout=30)
    out: dict[str, Any] = {"problem": info, "load_processes": n_load, "wall_s": time.perf_counter() - t0,
                           "controllers": {}}
    for name in CONTROLLERS:
        out["controllers"][name] = {
            **{p: {kind: _summary(samples[name][p][kind]) for kind in ("wall", "cpu")} for p in PHASES},
            "cost": float(np.median(costs[name])),
            "cost_spread": float(np.max(costs[name]) - np.min(costs[name])),
            "failures": failures[name],
        }
    ratios: dict[str, Any] = {}
    ours = out["controllers"]["ocrl"]
    for peer in ("acados_fc", "acados_pc"):
        theirs = out["controllers"][peer]
        ratios[peer] = {
            p: {f"{kind}_{stat}": (ours[p][kind][stat] / theirs[p][kind][stat]
                                   if theirs[p][kind][stat] else None)
                for kind in ("wall", "cpu") for stat in ("median", "p95")}
            for p in PHASES
        }
        ratios[peer]["cost_difference"] = ours["cost"] - theirs["cost"]
        ratios[peer]["cost_relative_difference"] = (ours["cost"] - theirs["cost"]) / abs(theirs["cost"])
    out["ratios_ocrl_over"] = ratios
    # the same optimisation problem and plant: the closed loops may differ only by QP accuracy
    out["costs_agree"] = bool(all(abs(ratios[p]["cost_relative_difference"]) <= COST_RTOL for p in ratios))
    out["cost_rtol"] = COST_RTOL
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--acados-dir", default=None, help="the acados folder (lib/, bin/t_renderer, interfaces/)")
    ap.add_argument("--problems", nargs="+", choices=list(PROBLEMS), default=list(PROBLEMS))
    ap.add_argument("--repeats", type=int, default=5, help="interleaved closed-loop runs per controller")
    ap.add_argument("--load", type=int, default=0, help="busy background processes during the timed runs")
    ap.add_argument("--realtime", type=int, default=0, metavar="PRIORITY",
                    help="run the closed loops at this SCHED_FIFO priority (1-99; needs the privilege; 0: normal)")
    ap.add_argument("--build-dir", default="build/acados", help="where acados generates its solvers")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    from ocrl.benchmarks.acados_peer import load_acados

    acados, desc = load_acados(args.acados_dir)
    result: dict[str, Any] = {"benchmark": "perf_vs_acados", **provenance(dict(vars(args)))}
    if acados is None:
        result["skipped"] = desc
        print(f"perf_vs_acados: skipped: {desc}", file=sys.stderr)
        emit_json(result, args.out)
        return 0
    result["acados"] = desc
    result["threads"] = {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    result["scheduler"] = f"SCHED_FIFO priority {args.realtime} (the controllers' workers)" if args.realtime \
        else "normal"
    result["problems"] = _run_problems(args)
    emit_json(result, args.out)
    return 0


def _run_problems(args) -> dict[str, Any]:
    out = {}
    acados_dir = args.acados_dir or os.environ.get("ACADOS_SOURCE_DIR")
    for name in args.problems:
        entry = bench(name, acados_dir, args.build_dir, args.repeats, args.load, args.realtime)
        out[name] = entry
        c, r = entry["controllers"], entry["ratios_ocrl_over"]["acados_fc"]
        oc, fc = c["ocrl"], c["acados_fc"]
        print(f"{name} (load {args.load}): ocrl feedback CPU median {oc['feedback']['cpu']['median']:.3f} ms, "
              f"acados FC {fc['feedback']['cpu']['median']:.3f} ms (ratio {r['feedback']['cpu_median']:.2f}); "
              f"preparation {oc['preparation']['cpu']['median']:.3f} vs "
              f"{fc['preparation']['cpu']['median']:.3f} ms (ratio {r['preparation']['cpu_median']:.2f}); "
              f"costs {oc['cost']:.6f} / {fc['cost']:.6f}", file=sys.stderr)
    return out


if __name__ == "__main__":
    sys.exit(main())
