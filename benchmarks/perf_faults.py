"""Fault injection: closed loops of RTI NMPC + real-time MHE on the data a robot really produces.

Two scenarios, each run clean once and then with one fault per run (:class:`ocrl.ocp.Fault`,
injected by :func:`ocrl.ocp.simulate_closed_loop`):

* ``cart_swingup``: the cart-pendulum swing-up from hanging (the thesis's task, 8 s at 0.05 s),
  RTI predicting 3 s on a model without pendulum friction, the MHE (20 samples, ``mode="rti"``)
  estimating the plant's friction ``mu = 0.1`` and handing it to the RTI every sample;
* ``pendubot_balance``: example-robot-data's double pendulum driven at joint 1 (+-3 N m), balanced
  upright from ``q = (0.3, -0.6)`` for 6 s at 0.02 s; the plant's joint-1 damping is twice the
  model's and the MHE (25 samples) estimates it.

Measurement noise of the MHE's ``meas_std`` (1e-3) on every run, one seed per run. The fault
classes, at times during the swing-up and the balance: NaN for 1-5 samples (all entries), inf
for 1-5 samples, partial NaN (the velocities) for 1-5 samples, stale samples (the previous
measurement repeated) for 1-10 samples, single-sample outliers, velocity impulses on the plant,
starts outside the controller's state bounds (cart) and parameter jumps of the plant.

Per class: runs, runs that raised out of the loop (must be 0), upright at the end (every angle
within ``UPRIGHT_TOL`` of upright, wrapped), settled (:attr:`ClosedLoopResult.outcome`), the
estimate back within 10 % of the plant's value at the end, failed steps, cost ratio to the clean
run (median, max), the median feedback (the median over the runs of each run's median) and the
slowest feedback and preparation (wall and CPU ms). The JSON record
(configuration, versions, every run) goes to ``--out``; ``--figures`` writes the reliability
page's figures.

Usage: ``python -m ocrl.benchmarks.perf_faults [--quick] [--workers N] [--out DIR] [--figures DIR]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
import warnings
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.io import emit_json, jsonable, provenance, write_json

__all__ = ["main", "SCENARIOS", "cases", "run_case", "summarise"]

#: "Upright at the end": every joint angle within this many radians of upright (wrapped).
UPRIGHT_TOL = 0.2
#: "The estimate is back": within this fraction of the plant's value at the end.
ESTIMATE_TOL = 0.10


@dataclass(frozen=True)
class Scenario:
    """One closed loop to fault: how to build it, how long it runs, what upright means."""

    name: str
    duration: float
    dt: float
    p_true: tuple[float, ...]
    estimate_index: int
    angles: tuple[int, ...]
    fault_times: tuple[float, ...]
    noise_std: float = 1e-3
    x0: tuple[float, ...] = ()
    settle_tol: tuple[float, ...] | float = 0.1


SCENARIOS: dict[str, Scenario] = {
    "cart_swingup": Scenario("cart_swingup", duration=8.0, dt=0.05, p_true=(0.1,), estimate_index=0, angles=(1,),
                             fault_times=(0.3, 0.5, 0.8, 1.1, 1.4, 2.0, 3.0, 5.0), x0=(0.0, math.pi, 0.0, 0.0)),
    # settled: the angles within 0.05 rad; the velocities within 0.5 rad/s (the measurement noise
    # drives a jitter of about 0.1 rad/s through this stiff loop, so 0.1 would fail the clean run)
    "pendubot_balance": Scenario("pendubot_balance", duration=6.0, dt=0.02, p_true=(0.1, 0.05), estimate_index=0,
                                 angles=(0, 1), fault_times=(0.2, 0.5, 1.5, 3.0), x0=(0.3, -0.6, 0.0, 0.0),
                                 settle_tol=(0.05, 0.05, 0.5, 0.5)),
}


def _build(name: str):
    """``(system, controller)`` of a scenario (built once per worker process and reused)."""
    from ocrl import models
    from ocrl.estimation import AdaptiveController, MovingHorizonEstimator
    from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration
    from ocrl.ocp.problems.swingup import swingup_ocp

    if name == "cart_swingup":
        system = models.get_system("cart_pendulum")
        ocp = swingup_ocp(0.0, horizon=3.0)
        mhe = MovingHorizonEstimator(system, ocp.dt, horizon=20, estimate=("mu",), meas_std=1e-3,
                                     prior_param_std=1.0, substeps=ocp.substeps, mode="rti")
    elif name == "pendubot_balance":
        system = models.from_urdf("double_pendulum", actuated=["joint1"], u_max=[3.0],
                                  params=["damping:joint1", "damping:joint2"])
        ocp = OCP.from_system(system, horizon=1.0, dt=0.02, x0=SCENARIOS[name].x0, substeps=4,
                              cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
        mhe = MovingHorizonEstimator(system, ocp.dt, horizon=25, estimate=["damping:joint1"], meas_std=1e-3,
                                     prior_param_std=0.1, substeps=ocp.substeps, mode="rti")
    else:
        raise ValueError(f"unknown scenario {name!r}; scenarios are {list(SCENARIOS)}")
    return system, AdaptiveController(RealTimeIteration(ocp), mhe), ocp


def cases(quick: bool = False) -> Iterator[dict[str, Any]]:
    """Every run of the benchmark: ``{"scenario", "fault_class", "label", "faults", "x0", "seed"}``
    (the clean runs have class ``"clean"``); ``quick`` keeps one time and one length per class."""
    seed = 0
    for name, sc in SCENARIOS.items():
        times = sc.fault_times[::3] if quick else sc.fault_times
        pick = (lambda xs: xs[:1]) if quick else (lambda xs: xs)  # noqa: E731
        nv = len(sc.x0) // 2
        vel = list(range(nv, 2 * nv))
        yield {"scenario": name, "fault_class": "clean", "label": "clean", "faults": [], "x0": list(sc.x0), "seed": 0}
        runs = []
        for t in times:
            for n in pick((1, 2, 3, 4, 5)):
                runs.append(("nan", f"NaN x{n} at {t:g} s", [{"kind": "missing", "t": t, "samples": n}]))
            for n in pick((1, 3, 5)):
                runs.append(("inf", f"inf x{n} at {t:g} s", [{"kind": "inf", "t": t, "samples": n}]))
            for n in pick((1, 5)):
                runs.append(("partial_nan", f"velocities NaN x{n} at {t:g} s",
                             [{"kind": "missing", "t": t, "samples": n, "entries": vel}]))
            runs.append(("stale_1", f"stale x1 at {t:g} s", [{"kind": "stale", "t": t, "samples": 1}]))
            for n in pick((2, 5, 10)):
                runs.append(("stale_2_10", f"stale x{n} at {t:g} s", [{"kind": "stale", "t": t, "samples": n}]))
            for i, size in pick(list(enumerate((0.5, 3.0)))):
                off = np.zeros(len(sc.x0))
                off[sc.angles[0] if i == 0 else vel[-1]] = size
                runs.append(("outlier", f"outlier {size:g} at {t:g} s",
                             [{"kind": "outlier", "t": t, "value": off.tolist()}]))
            for kick in pick((2.0, -2.0)):
                dx = np.zeros(len(sc.x0))
                dx[vel[-1]] = kick
                runs.append(("impulse", f"impulse {kick:+g} rad/s at {t:g} s",
                             [{"kind": "impulse", "t": t, "value": dx.tolist()}]))
            p = list(sc.p_true)
            p[sc.estimate_index] *= 2.0
            runs.append(("parameter_jump", f"parameter x2 at {t:g} s", [{"kind": "parameter", "t": t, "value": p}]))
        if name == "cart_swingup":  # the track is the controller's state bound |s| <= 2.4 m
            for s0 in pick((2.5, -2.6, 2.8, 3.0, -3.5, 5.0)):
                runs.append(("start_outside_bounds", f"start at s = {s0:g} m", [], [s0, math.pi, 0.0, 0.0]))
        for run in runs:
            seed += 1
            cls, label, faults, *x0 = run
            yield {"scenario": name, "fault_class": cls, "label": label, "faults": faults,
                   "x0": x0[0] if x0 else list(sc.x0), "seed": seed}


_BUILT: dict[str, Any] = {}


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """One closed loop; an exception out of it is recorded (``raised``), never lost."""
    from ocrl.ocp import Fault, simulate_closed_loop

    sc = SCENARIOS[case["scenario"]]
    if sc.name not in _BUILT:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _BUILT[sc.name] = _build(sc.name)
    system, ctrl, ocp = _BUILT[sc.name]
    out: dict[str, Any] = {k: case[k] for k in ("scenario", "fault_class", "label", "seed")}
    faults = [Fault(**f) for f in case["faults"]]
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res = simulate_closed_loop(system, ctrl, case["x0"], sc.duration, sc.dt, p_true=list(sc.p_true),
                                   noise_std=sc.noise_std, seed=case["seed"], cost=ocp.cost, gamma=ocp.gamma,
                                   faults=faults, settle_tol=sc.settle_tol)
    except Exception as exc:  # noqa: BLE001 - the benchmark counts what escapes the loop
        out.update(raised=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(limit=4))
        return out
    p_end = np.array(sc.p_true, float)
    for f in faults:
        if f.kind == "parameter":
            p_end = np.asarray(f.value, float)
    x_end = res.x[-1]
    wrapped = np.pi - np.mod(np.pi - x_end[list(sc.angles)], 2 * np.pi)
    p_hat = [st.get("p_hat") for st in res.stats if st.get("p_hat") is not None]
    est = float(p_hat[-1][0]) if p_hat else float("nan")
    true = float(p_end[sc.estimate_index])
    fb = [st.get("feedback_ms", 0.0) for st in res.stats]
    fbc = [st.get("feedback_cpu_ms", 0.0) for st in res.stats]
    prep = [st.get("preparation_ms", 0.0) for st in res.stats]
    prepc = [st.get("preparation_cpu_ms", 0.0) for st in res.stats]
    out.update(
        raised=None,
        cost=res.cost,
        upright=bool(np.all(np.abs(wrapped) < UPRIGHT_TOL)),
        settled=res.settled,
        final_error=res.outcome["final_error"],
        estimate=est,
        estimate_true=true,
        estimate_back=bool(abs(est - true) <= ESTIMATE_TOL * abs(true)),
        failures=res.failures,
        restorations=res.restorations,
        violations_ocp=None if res.violations["ocp"] is None else res.violations["ocp"]["any_samples"],
        measurements=res.measurements,
        nis_max=max((st["nis"] for st in res.stats if st.get("nis") is not None), default=None),
        feedback_ms_median=float(np.median(fb)),
        feedback_ms_max=float(np.max(fb)),
        feedback_cpu_ms_max=float(np.max(fbc)),
        preparation_ms_max=float(np.max(prep)),
        preparation_cpu_ms_max=float(np.max(prepc)),
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
    )
    return out


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per scenario and fault class: counts and rates (see the module docstring)."""
    clean = {r["scenario"]: r for r in runs if r["fault_class"] == "clean"}
    out: dict[str, Any] = {}
    for r in runs:
        sc = out.setdefault(r["scenario"], {})
        c = sc.setdefault(r["fault_class"], {"runs": 0, "raised": 0, "upright": 0, "settled": 0, "estimate_back": 0,
                                             "failed_steps": 0, "cost_ratio": [], "feedback_ms_median": [],
                                             "feedback_ms_max": 0.0,
                                             "feedback_cpu_ms_max": 0.0, "preparation_ms_max": 0.0,
                                             "preparation_cpu_ms_max": 0.0, "not_upright": []})
        c["runs"] += 1
        if r["raised"]:
            c["raised"] += 1
            continue
        c["upright"] += int(r["upright"])
        c["settled"] += int(bool(r["settled"]))
        c["estimate_back"] += int(r["estimate_back"])
        c["failed_steps"] += int(r["failures"])
        base = clean.get(r["scenario"], {}).get("cost")
        if base and r["cost"] is not None:
            c["cost_ratio"].append(r["cost"] / base)
        for k in ("feedback_ms_max", "feedback_cpu_ms_max", "preparation_ms_max", "preparation_cpu_ms_max"):
            c[k] = max(c[k], r[k])
        c["feedback_ms_median"].append(r["feedback_ms_median"])
        if not r["upright"]:
            c["not_upright"].append(r["label"])
    for sc in out.values():
        for c in sc.values():
            ratios = c.pop("cost_ratio")
            medians = c.pop("feedback_ms_median")
            c["feedback_ms_median"] = float(np.median(medians)) if medians else None
            c["cost_ratio_median"] = float(np.median(ratios)) if ratios else None
            c["cost_ratio_max"] = float(np.max(ratios)) if ratios else None
            ok = c["runs"] - c["raised"]
            c["upright_rate"] = c["upright"] / ok if ok else None
            c["estimate_back_rate"] = c["estimate_back"] / ok if ok else None
    return out


def plot(summary: dict[str, Any], runs: list[dict[str, Any]], folder: Path) -> list[Path]:
    """``faults_upright.png`` (upright and estimate-back rates per class and scenario) and
    ``faults_cost.png`` (cost ratio to the clean run, every run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ocrl.ocp.plotting import save_figure

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(1, len(summary), figsize=(6.0 * len(summary), 4.2), squeeze=False)
    for ax, (name, classes) in zip(axes[0], summary.items(), strict=True):
        names = [c for c in classes if c != "clean"]
        y = np.arange(len(names))
        up = [100 * (classes[c]["upright_rate"] or 0) for c in names]
        back = [100 * (classes[c]["estimate_back_rate"] or 0) for c in names]
        ax.barh(y + 0.2, up, height=0.38, color="tab:green", label="upright at the end")
        ax.barh(y - 0.2, back, height=0.38, color="tab:blue", label=f"estimate within {ESTIMATE_TOL:.0%}")
        ax.set_yticks(y, [f"{c} ({classes[c]['runs']})" for c in names], fontsize=8)
        ax.axvline(95, color="k", lw=0.8, ls=":")
        ax.set_xlim(0, 100)
        ax.set_xlabel("% of the runs (raised: " + str(sum(classes[c]["raised"] for c in names)) + ")")
        ax.set_title(name, fontsize=10)
        ax.invert_yaxis()
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="upper center", ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    paths.append(save_figure(fig, folder / "faults_upright.png", metadata={"Software": "ocrl perf_faults"}))
    plt.close(fig)
    fig, axes = plt.subplots(1, len(summary), figsize=(6.0 * len(summary), 4.2), squeeze=False)
    clean = {r["scenario"]: r["cost"] for r in runs if r["fault_class"] == "clean"}
    for ax, (name, classes) in zip(axes[0], summary.items(), strict=True):
        names = [c for c in classes if c != "clean"]
        for i, c in enumerate(names):
            vals = [r["cost"] / clean[name] for r in runs
                    if r["scenario"] == name and r["fault_class"] == c and not r["raised"] and r["cost"] is not None]
            colors = ["tab:green" if r["upright"] else "tab:red" for r in runs
                      if r["scenario"] == name and r["fault_class"] == c and not r["raised"] and r["cost"] is not None]
            ax.scatter(vals, np.full(len(vals), i) + np.linspace(-0.25, 0.25, len(vals)), s=10, c=colors)
        ax.set_xscale("log")
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.invert_yaxis()
        ax.axvline(1.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("cost / clean run's cost (red: not upright at the end)")
        ax.set_title(name, fontsize=10)
    fig.tight_layout()
    paths.append(save_figure(fig, folder / "faults_cost.png", metadata={"Software": "ocrl perf_faults"}))
    plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one fault time and length per class (a smoke run)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="worker processes")
    ap.add_argument("--out", help="folder for perf_faults.json (default: print only)")
    ap.add_argument("--figures", help="folder for the figures")
    ap.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--plot-only", metavar="RECORD", help="redraw the figures of a record (perf_faults.json)")
    args = ap.parse_args(argv)
    if args.plot_only:
        import json

        rec = json.loads(Path(args.plot_only).read_text())
        plot(rec["summary"], rec["runs"], Path(args.figures or "."))
        return 0
    todo = [c for c in cases(args.quick) if c["scenario"] in args.scenarios]
    t0 = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            runs = list(pool.map(run_case, todo, chunksize=4))
    else:
        runs = [run_case(c) for c in todo]
    summary = summarise(runs)
    config = {"quick": args.quick, "workers": args.workers, "scenarios": {n: SCENARIOS[n].__dict__
                                                                          for n in args.scenarios},
              "upright_tol": UPRIGHT_TOL, "estimate_tol": ESTIMATE_TOL}
    record = jsonable({"benchmark": "perf_faults", "provenance": provenance(config), "wall_s": time.perf_counter() - t0,
              "runs_total": len(runs), "raised_total": sum(1 for r in runs if r["raised"]), "summary": summary,
              "runs": runs})
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.out) / "perf_faults.json", record)
    if args.figures:
        plot(summary, runs, Path(args.figures))
    emit_json({k: v for k, v in record.items() if k != "runs"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
