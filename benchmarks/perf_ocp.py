"""Speed of the swing-up OCP solvers against a plain CasADi ``Opti`` + IPOPT transcription.

The baseline is what a CasADi user writes first: ``Opti`` variables, the RK4 steps of
``System.ode`` inlined in MX, IPOPT with default options, started from the best structured
guess (the straight line to upright in T/2), so it converges to the same optimum. Every variant
runs in this process on the same problem (the thesis's swing-up, mu = 0, RK4 with 5 substeps); the
figure of merit is ``baseline_time / variant_time`` at equal cost. Build and compile times are
reported separately (compilation is cached on disk and paid once per machine).

Usage: ``python -m ocrl.benchmarks.perf_ocp [--repeats R] [--out FILE]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import casadi as ca
import numpy as np

from ocrl import models
from ocrl.io import emit_json, provenance
from ocrl.ocp.guesses import interpolation_guess, solve_multistart
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp
from ocrl.ocp.sqp import SQPSolver


def plain_opti(mu: float, substeps: int, guess: tuple[np.ndarray, np.ndarray]):
    """The baseline transcription; returns (build_s, solve function)."""
    t0 = time.perf_counter()
    s = models.get_system("cart_pendulum")
    task = SWINGUP
    N, dt = task.n_intervals, task.dt
    h = dt / substeps
    opti = ca.Opti()
    X, U, p = opti.variable(4, N + 1), opti.variable(1, N), opti.parameter()
    W = ca.DM(task.W)
    J = 0
    for k in range(N):
        xk = X[:, k]
        for _ in range(substeps):
            k1 = s.ode(xk, U[:, k], p)
            k2 = s.ode(xk + h / 2 * k1, U[:, k], p)
            k3 = s.ode(xk + h / 2 * k2, U[:, k], p)
            k4 = s.ode(xk + h * k3, U[:, k], p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        opti.subject_to(X[:, k + 1] == xk)
        J += task.gamma**k * (ca.bilin(W, X[:, k], X[:, k]) + task.V[0, 0] * U[:, k] ** 2) * dt
    J += task.gamma**N * ca.bilin(W, X[:, N], X[:, N]) * dt
    opti.minimize(J)
    opti.subject_to(X[:, 0] == task.x0)
    opti.subject_to(opti.bounded(-task.s_max, X[0, :], task.s_max))
    opti.subject_to(opti.bounded(-task.f_max, U, task.f_max))
    opti.set_value(p, mu)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-7, "sb": "yes"})
    build = time.perf_counter() - t0

    def solve():
        opti.set_initial(X, guess[0].T)
        opti.set_initial(U, guess[1].T)
        t1 = time.perf_counter()
        sol = opti.solve()
        return time.perf_counter() - t1, float(sol.value(J)), int(sol.stats()["iter_count"])

    return build, solve


def _median_run(fn, repeats: int) -> dict:
    runs = [fn() for _ in range(repeats)]
    return {
        "time_s": statistics.median(r[0] for r in runs),
        "times_s": [r[0] for r in runs],
        "cost": runs[0][1],
        "iterations": runs[0][2],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mu", type=float, default=0.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--substeps", type=int, default=5)
    ap.add_argument("--no-sqp", action="store_true", help="skip the (slower) Gauss-Newton SQP variants")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)

    ocp = swingup_ocp(args.mu, substeps=args.substeps)
    variants: dict[str, dict] = {}

    ip_cg = IpoptSolver(ocp, codegen="auto")
    guess = interpolation_guess(ip_cg.ms, 0.5)
    build, opti_solve = plain_opti(args.mu, args.substeps, guess)
    variants["plain_opti_ipopt"] = {"build_s": build, **_median_run(opti_solve, args.repeats)}

    def run(solver, multistart: bool):
        def f():
            sol = solve_multistart(solver) if multistart else solver.solve(guess=guess)
            return sol.solve_time_s, sol.cost, sol.iterations

        return f

    ip_vm = IpoptSolver(ocp, codegen=False)
    variants["default (ipopt codegen, multistart)"] = {
        "build_s": ip_cg.build_time_s,
        "codegen": ip_cg.codegen,
        **_median_run(run(ip_cg, True), args.repeats),
    }
    variants["ipopt codegen, same guess"] = {"build_s": 0.0, **_median_run(run(ip_cg, False), args.repeats)}
    variants["ipopt vm, multistart"] = {"build_s": ip_vm.build_time_s, **_median_run(run(ip_vm, True), args.repeats)}
    variants["ipopt vm, same guess"] = {"build_s": 0.0, **_median_run(run(ip_vm, False), args.repeats)}
    if not args.no_sqp:
        for qp in ("proxsuite", "osqp"):
            sq = SQPSolver(ocp, qp=qp, codegen="auto", tol=1e-7, max_iter=400)
            variants[f"sqp-gn {qp} codegen, same guess"] = {
                "build_s": sq.build_time_s,
                **_median_run(run(sq, False), max(1, args.repeats // 2)),
            }
    cv = IpoptSolver(swingup_ocp(args.mu, integrator="cvodes"), warm_start=True, max_iter=50)
    ref = ip_cg.solve(guess=guess)
    variants["ipopt cvodes 1e-6, refine rk4 optimum"] = {
        "build_s": cv.build_time_s,
        **_median_run(lambda: (lambda s: (s.solve_time_s, s.cost, s.iterations))(cv.solve(guess=ref)), 1),
    }

    # First solve of a fresh process-level object: what a one-off user call costs. Opti builds
    # its nlpsol lazily inside the first solve(); ours loads the cached compiled NLP.
    t0 = time.perf_counter()
    _, fresh_solve = plain_opti(args.mu, args.substeps, guess)
    fresh_solve()
    first_plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_multistart(IpoptSolver(swingup_ocp(args.mu, substeps=args.substeps), codegen="auto"))
    first_ours = time.perf_counter() - t0
    first_call = {
        "plain_opti_build_and_solve_s": first_plain,
        "default_build_and_solve_s": first_ours,
        "speedup": round(first_plain / first_ours, 2),
    }

    base = variants["plain_opti_ipopt"]
    for v in variants.values():
        v["speedup_vs_plain_opti"] = round(base["time_s"] / v["time_s"], 2)
        v["cost_minus_plain"] = v["cost"] - base["cost"]
    result = {
        "benchmark": "perf_ocp",
        **provenance(vars(args) | {"problem": "thesis swing-up", "N": ocp.N, "dt": ocp.dt}),
        "variants": variants,
        "first_call": first_call,
        "target": "default solve >= 3x faster than plain Opti at equal cost (repeated solves)",
        "target_met": bool(
            variants["default (ipopt codegen, multistart)"]["speedup_vs_plain_opti"] >= 3
            and abs(variants["default (ipopt codegen, multistart)"]["cost_minus_plain"]) < 1e-6
        ),
    }
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
