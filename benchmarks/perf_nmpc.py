"""Speed and closed-loop quality of our real-time-iteration NMPC per QP backend, against do-mpc.

Everything runs in this process on the thesis's swing-up (x0 = [0, pi, 0, 0], W = diag(2, 1, 0.2, 0.5),
V = 0.0005, dt = 0.05 s, |s| <= 2.4 m, |F| <= 150 N), 5 s closed loops on the cart-pendulum plant:

* ``rti`` - :func:`ocrl.ocp.problems.swingup.run_nmpc_swingup` (horizon 3 s = 60 intervals, RK4, Gauss-Newton,
  one QP per sample) for each QP backend. Per backend one warm-up run (compiles or loads the C
  code) and ``--repeats`` timed runs at mu = 0: the median over the runs of the per-run median and
  p95 of ``feedback_ms`` (state known -> control out: the latency) and ``preparation_ms`` (shift,
  linearise, condense for the next sample), the closed-loop cost (3.6), regret against OC with the
  true mu, failures and R^2 of F against the OC trajectory. One more run per backend with plant
  friction mu = 0.15 and model friction 0 (mismatch) gives the robustness figure.
* ``dompc`` - do-mpc (``MPC`` with its defaults: orthogonal collocation, Radau, degree 2, one
  finite element, IPOPT with MUMPS, no NLP compilation) on the same OCP: continuous model with the
  ode of ``models.get_system("cart_pendulum")`` (mu = 0), 60 intervals of 0.05 s, the same bounds,
  stage cost dt (x'Wx + V F^2) (``lterm`` may contain the inputs), terminal cost dt x'Wx, no
  input-change penalty (``rterm`` = 0), no discount (do-mpc has none; ours uses gamma = 0.99 per
  sample, gamma^60 = 0.55 at the horizon end). Its per-step time is the wall time of
  ``mpc.make_step(x)`` (IPOPT warm started from the previous solution by do-mpc), one run each of
  two variants: ``default_guess`` (do-mpc's ``set_initial_guess()``: x0 everywhere, u = 0; from
  the hanging state IPOPT then finds the hanging local optimum and never swings up) and
  ``seeded_guess`` (the first NLP started from our IPOPT multistart solution, as the RTI's
  ``reset`` is), which is the like-for-like cost comparison.

Ratios refer to the default backend ``"auto"``: do-mpc per-step median / RTI per-step median
(sum of the feedback and preparation medians: ``run_nmpc_swingup`` returns no per-step stats),
and the closed-loop cost difference (both are the trajectory cost (3.6) of the plant's
trajectory). The RTI's initialisation (IPOPT multistart at ``reset``, ``init_time_s``) and
do-mpc's ``setup`` are reported apart from the per-step times. Targets: RTI feedback median
<= 0.5 ms, preparation median <= 2 ms, >= 5x faster per closed-loop step than do-mpc at no
worse closed-loop cost (``targets_met``).

Usage: ``python -m ocrl.benchmarks.perf_nmpc [--repeats R] [--no-dompc] [--out FILE]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from importlib import metadata
from typing import Any

import casadi as ca
import numpy as np

from ocrl import models
from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup
from ocrl.io import emit_json, provenance
from ocrl.ocp.closed_loop import r_squared, simulate_closed_loop
from ocrl.ocp.cost import trajectory_cost
from ocrl.ocp.problems.swingup import SWINGUP, solve_swingup, swingup_ocp
from ocrl.ocp.rti import RTI_QP_BACKENDS

TARGETS = {
    "rti_feedback_median_ms_max": 0.5,
    "rti_preparation_median_ms_max": 2.0,
    "speedup_vs_dompc_min": 5.0,
    "rti_cost_no_worse_than_dompc": True,
}

MISMATCH_MU = 0.15
#: a run counts as swung up when the final |phi| (wrapped to (-pi, pi]) is below this (rad)
SWUNG_UP_PHI = 0.1


def _wrap(phi: float) -> float:
    return float(np.pi - np.mod(np.pi - phi, 2 * np.pi))


def _phase(run: dict, key: str) -> dict[str, float | None]:
    t = run["timing"].get(key)
    return {"median": t["median"], "p95": t["p95"], "max": t["max"]} if t else {"median": None, "p95": None}


def _median(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.median(vals) if vals else None


def bench_kernel_vs_python(repeats: int, duration: float, mu: float = 0.0) -> dict[str, Any]:
    """The same RTI (``qp="auto"``) on the compiled kernel (after) and on the NumPy path (before:
    ProxSuite on the condensed QP, HPIPM on the sparse QP as fallback), closed loops alternating
    run by run in this process. Per phase and backend the pooled samples' median and p95 of the
    wall and CPU time per sample, and the ratios after / before."""
    from ocrl.ocp.rti import RealTimeIteration

    task = SWINGUP
    cart = models.get_system("cart_pendulum")
    ocp = swingup_ocp(0.0, horizon=3.0)
    ctrls = {"before_python": RealTimeIteration(ocp, backend="python"), "after_kernel": RealTimeIteration(ocp)}
    for c in ctrls.values():  # warm-up
        simulate_closed_loop(cart, c, task.x0, duration, task.dt, p_true=[mu])
    pooled = {n: {k: [] for k in ("feedback_ms", "feedback_cpu_ms", "preparation_ms", "preparation_cpu_ms")}
              for n in ctrls}
    costs = {n: [] for n in ctrls}
    fails = {n: 0 for n in ctrls}
    for _ in range(repeats):
        for n, c in ctrls.items():
            res = simulate_closed_loop(cart, c, task.x0, duration, task.dt, p_true=[mu], cost=task.cost,
                                       gamma=task.gamma)
            costs[n].append(res.cost)
            fails[n] += res.failures
            for k in pooled[n]:
                pooled[n][k] += [st[k] for st in res.stats if k in st]
    out: dict[str, Any] = {"mu": mu, "repeats": repeats}
    for n in ctrls:
        out[n] = {k: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))} for k, v in pooled[n].items()}
        out[n]["cost"] = float(np.median(costs[n]))
        out[n]["failures"] = fails[n]
    out["ratio_after_over_before"] = {
        k: {stat: out["after_kernel"][k][stat] / out["before_python"][k][stat] for stat in ("median", "p95")}
        for k in pooled["after_kernel"]
    }
    return out


def bench_rti(qp: str, repeats: int, duration: float) -> dict[str, Any]:
    """Warm-up, ``repeats`` nominal runs and one mismatch run of the RTI with backend ``qp``."""
    t0 = time.perf_counter()
    warm = run_nmpc_swingup("rti", mu=0.0, qp=qp, duration=duration)
    warm_s = time.perf_counter() - t0
    runs = [run_nmpc_swingup("rti", mu=0.0, qp=qp, duration=duration) for _ in range(repeats)]
    fb = [_phase(r, "feedback_ms") for r in runs]
    pr = [_phase(r, "preparation_ms") for r in runs]
    costs = [r["cost"] for r in runs]
    nominal = {
        "feedback_ms": {"median": _median([f["median"] for f in fb]), "p95": _median([f["p95"] for f in fb])},
        "preparation_ms": {"median": _median([p["median"] for p in pr]), "p95": _median([p["p95"] for p in pr])},
        "feedback_ms_max": max((f.get("max") or 0.0) for f in fb),
        "cost": _median(costs),
        "cost_spread": max(costs) - min(costs),
        "oc_cost": runs[0]["oc_cost"],
        "regret": _median([r["regret"] for r in runs]),
        "failures": max(r["failures"] for r in runs),
        "violations": max(r["violations"]["total"] for r in runs),
        "r2_F": _median([r["r2"]["F"] for r in runs]),
        "final_phi_wrapped": _wrap(runs[0]["x"][-1][1]),
        "init_time_s": _median([r["init_time_s"] for r in runs]),
    }
    nominal["step_ms_median"] = (nominal["feedback_ms"]["median"] or 0.0) + (nominal["preparation_ms"]["median"] or 0.0)
    mm = run_nmpc_swingup("rti", mu=MISMATCH_MU, model_mu=0.0, qp=qp, duration=duration)
    mfb = _phase(mm, "feedback_ms")
    mismatch = {
        "mu": MISMATCH_MU,
        "model_mu": 0.0,
        "cost": mm["cost"],
        "oc_cost": mm["oc_cost"],
        "regret": mm["regret"],
        "failures": mm["failures"],
        "violations": mm["violations"]["total"],
        "feedback_ms": {"median": mfb["median"], "p95": mfb["p95"]},
        "final_phi_wrapped": _wrap(mm["x"][-1][1]),
    }
    return {
        "warmup_run_s": warm_s,
        "warmup_failures": warm["failures"],
        "runs": repeats,
        "nominal": nominal,
        "mismatch": mismatch,
    }


class DoMPCController:
    """do-mpc's ``MPC`` on the swing-up behind the ``ocp.controller.Controller`` protocol.

    With ``seed_guess``, :meth:`reset` replaces do-mpc's constant initial guess by the solution of
    our IPOPT structured multistart on the same 3 s OCP (what the RTI's ``reset`` starts from),
    interpolated onto the collocation points; its time is ``init_time_s``.
    """

    def __init__(self, n_horizon: int = 60, seed_guess: bool = False) -> None:
        import do_mpc

        task = SWINGUP
        system = models.get_system("cart_pendulum")
        names = ["s", "phi", "sd", "phid"]
        model = do_mpc.model.Model("continuous", "SX")
        xs = [model.set_variable("_x", n) for n in names]
        f = model.set_variable("_u", "F")
        rhs = system.ode(ca.vertcat(*xs), f, ca.DM([0.0]))  # the controller's model: mu = 0
        for i, n in enumerate(names):
            model.set_rhs(n, rhs[i])
        model.setup()
        x, u = ca.vertcat(*[model.x[n] for n in names]), model.u["F"]
        t0 = time.perf_counter()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = n_horizon
        mpc.settings.t_step = task.dt
        mpc.settings.store_full_solution = False
        # record_time only makes CasADi report IPOPT's own wall time (t_wall_total) in the stats
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0, "record_time": True}
        W, V = ca.DM(task.W), float(task.V[0, 0])
        mpc.set_objective(lterm=task.dt * (ca.bilin(W, x, x) + V * u**2), mterm=task.dt * ca.bilin(W, x, x))
        mpc.set_rterm(F=0.0)  # do-mpc's rterm penalises input changes; our OCP has none
        mpc.bounds["lower", "_x", "s"] = -task.s_max
        mpc.bounds["upper", "_x", "s"] = task.s_max
        mpc.bounds["lower", "_u", "F"] = -task.f_max
        mpc.bounds["upper", "_u", "F"] = task.f_max
        mpc.setup()
        self.setup_s = time.perf_counter() - t0
        self.mpc = mpc
        self.settings = {
            "n_horizon": n_horizon,
            "t_step": task.dt,
            "state_discretization": mpc.settings.state_discretization,
            "collocation_type": mpc.settings.collocation_type,
            "collocation_deg": mpc.settings.collocation_deg,
            "collocation_ni": mpc.settings.collocation_ni,
            "nlp_variables": int(mpc.opt_x.shape[0]),
        }
        self._stats: dict[str, Any] = {"status": "not_called", "success": False, "iterations": 0}
        self.init_time_s = 0.0
        self._seed = None
        if seed_guess:
            from ocrl.ocp.ipopt import IpoptSolver
            from ocrl.ocp.problems.swingup import swingup_ocp

            self._seed = IpoptSolver(swingup_ocp(0.0, horizon=n_horizon * task.dt))
            self._tau = np.array(ca.collocation_points(mpc.settings.collocation_deg, mpc.settings.collocation_type))

    @property
    def stats(self) -> dict[str, Any]:
        return dict(self._stats)

    def reset(self, x0: np.ndarray) -> None:
        self.mpc.reset_history()
        self.mpc.x0 = np.asarray(x0, float).reshape(-1, 1)
        self.mpc.set_initial_guess()
        if self._seed is not None:
            from ocrl.ocp.guesses import solve_multistart

            t0 = time.perf_counter()
            sol = solve_multistart(self._seed, x0=np.asarray(x0, float), p=[0.0])
            self._set_guess(sol.x, sol.u)
            self.init_time_s = time.perf_counter() - t0

    def _set_guess(self, xs: np.ndarray, us: np.ndarray) -> None:
        """States on every collocation point (linear in time within an interval) and controls."""
        opt = self.mpc.opt_x_num  # do-mpc's scaling is 1 here (none set)
        n = len(us)
        deg = len(self._tau)
        opt["_x", 0, 0, -1] = xs[0]
        for k in range(1, n + 1):
            for c in range(deg):
                opt["_x", k, 0, c] = xs[k - 1] + self._tau[c] * (xs[k] - xs[k - 1])
        for k in range(n):
            opt["_u", k, 0] = us[k]

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        t0 = time.perf_counter()
        u = self.mpc.make_step(np.asarray(x, float).reshape(-1, 1))
        ms = 1e3 * (time.perf_counter() - t0)
        st = self.mpc.solver_stats
        self._stats = {
            "status": str(st.get("return_status")),
            "success": bool(st.get("success")),
            "iterations": int(st.get("iter_count", 0)),
            "feedback_ms": ms,
            "ipopt_ms": 1e3 * float(st.get("t_wall_total", np.nan)),
        }
        return np.asarray(u, float).reshape(1)


def bench_dompc(duration: float, budget_s: float, seed_guess: bool = False) -> dict[str, Any]:
    """One closed loop of do-mpc at mu = 0 (cut to fit ``budget_s`` if the steps are slow)."""
    task = SWINGUP
    out: dict[str, Any] = {}
    try:
        out["version"] = metadata.version("do-mpc")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # do-mpc warns about its optional ONNX / OPC UA features
            import do_mpc  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - reported in the JSON
        return {"available": False, "error": f"{type(exc).__name__}: {exc}"}
    try:
        with warnings.catch_warnings():
            # do-mpc 5.1.2 calls numpy on CasADi DM values; CasADi 3.8 warns once (legacy result, harmless)
            warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
            ctrl = DoMPCController(n_horizon=int(round(3.0 / task.dt)), seed_guess=seed_guess)
            # probe: a few steps from x0 (pays do-mpc's first-call overheads, estimates the run time)
            ctrl.reset(task.x0)
            t0 = time.perf_counter()
            n_probe = 3
            for _ in range(n_probe):
                ctrl(task.x0, 0.0)
            per_step = (time.perf_counter() - t0) / n_probe
            steps = int(round(duration / task.dt))
            cut = per_step * steps * 1.5 > budget_s
            if cut:
                steps = max(1, int(budget_s / (1.5 * per_step)))
            run_duration = steps * task.dt
            system = models.get_system("cart_pendulum")
            t0 = time.perf_counter()
            res = simulate_closed_loop(
                system, ctrl, task.x0, run_duration, task.dt, p_true=[0.0], cost=task.cost, gamma=task.gamma
            )
            wall = time.perf_counter() - t0
            fb = np.array([s["feedback_ms"] for s in res.stats])
            ip = np.array([s["ipopt_ms"] for s in res.stats])
            oc = solve_swingup(0.0, horizon=run_duration)
            k = min(len(oc.u), len(res.u))
            cost = trajectory_cost(res.x, res.u, task.cost, task.gamma, task.dt)
            out.update(
                {
                    "available": True,
                    "settings": ctrl.settings,
                    "setup_s": ctrl.setup_s,
                    "initial_guess": "our IPOPT multistart (as the RTI)"
                    if seed_guess
                    else "do-mpc default (x0, u = 0)",
                    "init_time_s": ctrl.init_time_s,
                    "duration_s": run_duration,
                    "duration_cut": cut,
                    "probe_step_ms": 1e3 * per_step,
                    "run_wall_s": wall,
                    "step_ms": {
                        "median": float(np.median(fb)),
                        "p95": float(np.percentile(fb, 95)),
                        "max": float(fb.max()),
                        "first": float(fb[0]),
                    },
                    "ipopt_ms_median": float(np.nanmedian(ip)),
                    "overhead_ms_median": float(np.nanmedian(fb - ip)),
                    "ipopt_iterations_median": float(np.median([s["iterations"] for s in res.stats])),
                    "cost": cost,
                    "oc_cost": oc.cost,
                    "regret": cost - oc.cost,
                    "failures": res.failures,
                    "violations": res.violations["total"],
                    "r2_F": float(r_squared(res.u[:k, 0], oc.u[:k, 0])),
                    "final_phi_wrapped": _wrap(res.x[-1, 1]),
                    "swung_up": bool(abs(_wrap(res.x[-1, 1])) < SWUNG_UP_PHI),
                    "notes": [
                        "same OCP as the RTI except: orthogonal collocation instead of RK4 with 5 substeps "
                        "per interval, no discount (ours: gamma = 0.99 per sample)",
                        "works with CasADi 3.8; CasADi's one-off FutureWarning about numpy on DM values "
                        "(raised inside do-mpc's setup) is silenced",
                        "step_ms is the wall time of mpc.make_step; ipopt_ms is IPOPT's t_wall_total inside it",
                        "do-mpc defaults otherwise: IPOPT + MUMPS, NLP not compiled, warm start from the last solution",
                    ],
                }
            )
    except Exception as exc:  # noqa: BLE001 - reported in the JSON
        out.update({"available": False, "error": f"{type(exc).__name__}: {exc}"})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed nominal closed loops per QP backend")
    ap.add_argument("--qp", nargs="*", default=list(RTI_QP_BACKENDS), choices=RTI_QP_BACKENDS)
    ap.add_argument("--duration", type=float, default=5.0, help="closed-loop length (s)")
    ap.add_argument("--no-dompc", action="store_true", help="skip the do-mpc comparison")
    ap.add_argument("--dompc-budget", type=float, default=600.0, help="cut the do-mpc run to about this (s)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")

    t_start = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "perf_nmpc", **provenance(dict(vars(args)))}
    task = SWINGUP
    result["problem"] = {
        "x0": task.x0.tolist(),
        "W_diag": np.diag(task.W).tolist(),
        "V": float(task.V[0, 0]),
        "gamma": task.gamma,
        "dt": task.dt,
        "s_max": task.s_max,
        "f_max": task.f_max,
        "rti_horizon_intervals": int(round(3.0 / task.dt)),
        "closed_loop_s": args.duration,
    }
    result["kernel_vs_python"] = {
        "nominal": bench_kernel_vs_python(args.repeats, args.duration),
        "mismatch": bench_kernel_vs_python(args.repeats, args.duration, mu=MISMATCH_MU),
    }
    result["rti"] = {qp: bench_rti(qp, args.repeats, args.duration) for qp in args.qp}
    if args.no_dompc:
        result["dompc"] = {"skipped": True}
    else:
        result["dompc"] = {
            "default_guess": bench_dompc(args.duration, args.dompc_budget),
            "seeded_guess": bench_dompc(args.duration, args.dompc_budget, seed_guess=True),
        }

    ref_qp = "auto" if "auto" in result["rti"] else next(iter(result["rti"]))
    nom = result["rti"][ref_qp]["nominal"]
    comparison: dict[str, Any] = {"rti_backend": ref_qp, "rti_step_ms_median": nom["step_ms_median"]}
    met: dict[str, bool | None] = {
        "rti_feedback_median_ms": nom["feedback_ms"]["median"] <= TARGETS["rti_feedback_median_ms_max"],
        "rti_preparation_median_ms": (nom["preparation_ms"]["median"] or 0.0)
        <= TARGETS["rti_preparation_median_ms_max"],
    }
    for variant, dm in ({} if args.no_dompc else result["dompc"]).items():
        key = f"dompc_{variant}"
        if not dm.get("available"):
            comparison[key] = None
            met[f"speedup_vs_{key}"] = met[f"rti_cost_no_worse_than_{key}"] = None
            continue
        speedup = dm["step_ms"]["median"] / nom["step_ms_median"]
        comparison[key] = {
            "dompc_step_ms_median": dm["step_ms"]["median"],
            "speedup_step_median": speedup,
            "speedup_vs_dompc_ipopt_only": dm["ipopt_ms_median"] / nom["step_ms_median"],
            "dompc_step_over_rti_feedback": dm["step_ms"]["median"] / nom["feedback_ms"]["median"],
            "cost_rti": nom["cost"],
            "cost_dompc": dm["cost"],
            "cost_rti_minus_dompc": nom["cost"] - dm["cost"],
            "cost_rel_diff": (nom["cost"] - dm["cost"]) / dm["cost"],
            "dompc_swung_up": dm["swung_up"],
        }
        met[f"speedup_vs_{key}"] = speedup >= TARGETS["speedup_vs_dompc_min"]
        met[f"rti_cost_no_worse_than_{key}"] = nom["cost"] <= dm["cost"]
    result["comparison"] = comparison
    result["targets"] = TARGETS
    result["targets_met"] = met
    result["runtime_s"] = time.perf_counter() - t_start

    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
