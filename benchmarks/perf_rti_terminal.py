"""Real-time iteration with a terminal equality: failures, swing-up and feedback time against a deadline.

Two swing-ups with ``terminal_equality = x - x_goal`` (the upright) on top of a quadratic cost:

* ``pendubot``: example-robot-data's double pendulum, the shoulder driven (+-3 N m), the elbow
  passive, from hanging; 4 s horizon of 0.02 s intervals (200), W = diag(10, 10, 0.1, 0.1),
  V = 0.01; the nominal plant;
* ``cart``: the thesis's cart-pendulum swing-up (``swingup_ocp``, frozen model mu = 0) with 3 s of
  horizon (60 intervals of 0.05 s) and the upright at the track's centre as terminal equality; the
  plant with friction mu = 0 and mu = 0.1.

Each runs on the compiled kernel without a deadline and with ``deadline_ms`` (the feedback's QPs
share what is left of it), and, unless ``--no-python``, on the NumPy path (``backend="python"``,
where such problems ran before the kernel had terminal rows). Per run: failed steps, restorations,
deadline misses, IPOPT calls (the initial solver is wrapped and counted: ``reset`` calls it, a
controller call must not), the final wrapped angle errors, and wall and CPU time of
the feedback and preparation phases (median, p95, max), with the largest feedback against the
deadline. Prints one JSON object (``--out`` also writes it).

Usage: ``python -m ocrl.benchmarks.perf_rti_terminal [--duration S] [--no-python] [--out FILE]``
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import casadi as ca
import numpy as np

from ocrl import models
from ocrl.io import emit_json, provenance
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop
from ocrl.ocp.ipopt import IpoptSolver
from ocrl.ocp.problems.swingup import swingup_ocp

#: feedback deadlines (ms) per problem: a tenth of the pendubot's 20 ms sample, a fiftieth of the cart's 50 ms
DEADLINES_MS = {"pendubot": 2.0, "cart": 1.0}


class CountingSolver:
    """An initial solver that counts its ``solve`` calls, apart those made inside a controller call
    (``in_call`` set by :class:`MarkedRTI`) from the others (``reset``); everything else is the
    wrapped solver's."""

    def __init__(self, solver) -> None:
        self._solver = solver
        self.calls = {"reset": 0, "call": 0}
        self.in_call = False

    def solve(self, *args, **kwargs):
        self.calls["call" if self.in_call else "reset"] += 1
        return self._solver.solve(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._solver, name)


class MarkedRTI(RealTimeIteration):
    """A real-time iteration that tells its counting initial solver when a call is running."""

    def __call__(self, x, t):
        self._init_solver.in_call = True
        try:
            return super().__call__(x, t)
        finally:
            self._init_solver.in_call = False


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)


def pendubot_problem() -> tuple[Any, OCP, dict]:
    s = models.from_urdf("double_pendulum", actuated=["joint1"], u_max=[3.0])
    ocp = OCP.from_system(s, horizon=4.0, dt=0.02, x0=[np.pi, 0.0, 0.0, 0.0],
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)),
                          terminal_equality=lambda x: x - ca.DM.zeros(4))
    return s, ocp, {"angles": [0, 1], "p_true": None}


def cart_problem() -> tuple[Any, OCP, dict]:
    ocp = swingup_ocp(0.0, horizon=3.0).replace(terminal_equality=lambda x: x - ca.DM.zeros(4))
    return models.get_system("cart_pendulum"), ocp, {"angles": [1], "p_true": [0.0]}


def _phase(stats: list[dict], key: str) -> dict[str, float]:
    v = np.array([st[key] for st in stats if key in st])
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(np.max(v))}


def run(system, ocp: OCP, angles: list[int], p_true, duration: float, backend: str,
        deadline_ms: float | None) -> dict[str, Any]:
    init = CountingSolver(IpoptSolver(ocp))
    ctrl = MarkedRTI(ocp, backend=backend, deadline_ms=deadline_ms, init_solver=init)
    t0 = time.perf_counter()
    ctrl.reset(ocp.x0)  # once to time it (and to compile); the closed loop resets again
    reset_s = time.perf_counter() - t0
    kw = {} if p_true is None else {"p_true": p_true}
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_closed_loop(system, ctrl, ocp.x0, duration, ocp.dt, cost=ocp.cost, **kw)
    loop_wall, loop_cpu = time.perf_counter() - t0, time.process_time() - c0
    x = np.asarray(res.x)
    fb = _phase(res.stats, "feedback_ms")
    out = {
        "backend": ctrl.backend,
        "deadline_ms": deadline_ms,
        "steps": len(res.u),
        "failures": res.failures,
        "failure_share": res.failures / len(res.u),
        "restorations": res.restorations,
        "reinits": ctrl.reinits,
        "deadline_misses": res.deadline_misses,
        "ipopt_calls_in_resets": init.calls["reset"],
        "ipopt_calls_in_controller_calls": init.calls["call"],
        "uncondensed_fallbacks": int(sum(bool(st.get("fallback_qp")) for st in res.stats)),
        "final_wrapped_angle_error": np.abs(_wrap(x[-1, angles])).tolist(),
        "final_state": x[-1].tolist(),
        "cost": float(res.cost),
        "statuses": sorted({st["status"] for st in res.stats}),
        "qp_iterations_max": int(max(st["iterations"] for st in res.stats)),
        "feedback_ms": fb,
        "feedback_cpu_ms": _phase(res.stats, "feedback_cpu_ms"),
        "preparation_ms": _phase(res.stats, "preparation_ms"),
        "preparation_cpu_ms": _phase(res.stats, "preparation_cpu_ms"),
        "reset_s": reset_s,
        "closed_loop_wall_s": loop_wall,
        "closed_loop_cpu_s": loop_cpu,
    }
    if deadline_ms is not None:
        out["max_feedback_over_deadline"] = fb["max"] / deadline_ms
        out["iteration_cap_min"] = int(min(st["iteration_cap"] for st in res.stats))
        out["qp_iteration_ms"] = ctrl.qp_iteration_ms.tolist()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="closed-loop length (s)")
    ap.add_argument("--python-duration", type=float, default=3.0,
                    help="closed-loop length of the NumPy path's runs (s; its failed QPs take long)")
    ap.add_argument("--no-python", action="store_true", help="skip the NumPy path's runs")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    t_start, c_start = time.perf_counter(), time.process_time()
    result: dict[str, Any] = {"benchmark": "perf_rti_terminal", **provenance(dict(vars(args)))}
    result["deadlines_ms"] = DEADLINES_MS
    problems = {"pendubot": pendubot_problem, "cart": cart_problem}
    result["problems"] = {}
    for name, make in problems.items():
        system, ocp, meta = make()
        plants = [meta["p_true"]] if name == "pendubot" else [[0.0], [0.1]]
        for p_true in plants:
            key = name if name == "pendubot" else f"{name}_mu{p_true[0]:g}"
            runs = {
                "kernel": run(system, ocp, meta["angles"], p_true, args.duration, "kernel", None),
                "kernel_deadline": run(system, ocp, meta["angles"], p_true, args.duration, "kernel",
                                       DEADLINES_MS[name]),
            }
            if not args.no_python:
                runs["python"] = run(system, ocp, meta["angles"], p_true, args.python_duration, "python", None)
            result["problems"][key] = {"N": ocp.N, "dt": ocp.dt, "horizon_s": ocp.horizon, "p_true": p_true,
                                       "runs": runs}
    result["total_wall_s"] = time.perf_counter() - t_start
    result["total_cpu_s"] = time.process_time() - c_start
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
