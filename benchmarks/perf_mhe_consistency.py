"""Consistency of the real-time MHE in closed loop (NIS, NEES) and its gate against faults.

**Consistency** (Bar-Shalom, Li & Kirubarajan 2001, *Estimation with Applications to Tracking
and Navigation*, Sec. 5.4): ``--runs`` Monte-Carlo closed loops of the nominal cart-pendulum
swing-up (RTI NMPC on the frictionless model, made adaptive by the real-time MHE of ``mu``:
``AdaptiveController``; plant friction ``--mu``, measurement noise at the MHE's ``meas_std``,
seed ``r`` for run ``r``). After every update the normalised innovation squared (``nis``, 4
degrees of freedom) and, with the truth, the normalised estimation error squared
``NEES = e' P^-1 e`` (``e = [x_hat - x; mu_hat - mu]``, ``P`` the MHE's ``covariance``, 5
degrees of freedom). Reported against two-sided 95 % chi-square bands:

* the time- and run-averaged NIS, band ``chi2(d n) / n`` over its ``n`` samples (innovations of
  a consistent filter are white, so all samples count), and the per-run time averages;
* the run-averaged NEES at every time step, band ``chi2(5 M) / M`` for ``M`` runs (the
  averaged-NEES test), as the share of time steps below, inside and above it, per phase.

Variants: ``mhe_default`` (the library's defaults, predicting with the plant's own RK4
resolution: the model is exact but for the parameter's random walk ``param_walk_std = 1e-3`` per
sample, which the constant plant friction does not have), ``mhe_constant_parameter`` (the same
with ``param_walk_std = 1e-6``: the estimator's model is the truth's, the case a consistency test
asks for), ``mhe_smoothed_arrival`` (``arrival_update="smoothed"``, the thesis's and Kuehl et
al.'s: the arrival cost's mean is the window's smoothed estimate of its second node),
``mhe_study`` (as the swing-up study configures it: 2 RK4 substeps, no gate, the smoothed arrival)
and ``ekf`` (the filterpy EKF on the same loop).

**Faults** (the same noise; each case at t = 0.5 s and 1 s, for ``--fault-seeds`` seeds): a stale
sample (the previous measurement handed over again), a sensor frozen for 3 and 6 samples, a
dropout (NaN for 3 samples) and a real friction jump 0 -> 0.2 of the plant, each for the
thesis's plain MHE (no gate, smoothed arrival), the library default (gate), Huber's loss alone, a
step limit alone and no estimator (the frozen RTI); and the gate's re-opening ``K`` = 1, 2, 3, 5,
8 on the jump and the frozen sensor. Per case: the closed-loop cost (median, max), failed
controller steps, rejections, re-openings and the friction estimate's error after the fault
(medians). The faults are :class:`ocrl.ocp.Fault` s injected by ``simulate_closed_loop``.

Usage: ``python -m ocrl.benchmarks.perf_mhe_consistency [--runs 50] [--out FILE]``; writes
``benchmarks/records/perf_mhe_consistency/perf_mhe_consistency.json`` by default.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ocrl import models
from ocrl.estimation import AdaptiveController, ExtendedKalmanEstimator, MovingHorizonEstimator
from ocrl.io import emit_json, jsonable, provenance
from ocrl.ocp import Fault, RealTimeIteration, simulate_closed_loop
from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp

RECORD = Path(__file__).parent / "records" / "perf_mhe_consistency" / "perf_mhe_consistency.json"
DT = SWINGUP.dt
K_FAULT = 10  # t = 0.5 s: mid swing-up, the pendulum fast (and 2 K_FAULT: 1 s, nearly up)
#: the MHE of the brief: real-time mode, 1 s window, the friction from a wide prior
MHE = dict(horizon=20, estimate=("mu",), meas_std=1e-3, prior_param_std=1.0, mode="rti", p_init=[0.0])
ESTIMATORS = {
    "plain": dict(gate=False, arrival_update="smoothed"),  # the thesis's least squares
    "gate": {},  # the library's defaults
    "huber": dict(gate=False, loss="huber"),
    "rate_limit": dict(gate=False, param_rate_max=0.01),
}


class Recording:
    """An estimator that records every result and the covariance after it (for NIS / NEES)."""

    def __init__(self, estimator) -> None:
        self.estimator = estimator
        self.results: list = []
        self.covariances: list = []

    def __getattr__(self, name):
        return getattr(self.estimator, name)

    def reset(self, *args, **kwargs) -> None:
        self.results, self.covariances = [], []
        self.estimator.reset(*args, **kwargs)

    def update(self, y, u_prev=None, mask=None):
        r = self.estimator.update(y, u_prev, mask=mask)
        self.results.append(r)
        cov = self.estimator.covariance
        self.covariances.append(None if cov is None else cov.copy())
        return r


def _controller(estimator, use_state_estimate: bool = False):
    ctrl = RealTimeIteration(swingup_ocp(0.0, horizon=3.0))
    if estimator is None:
        return ctrl
    with warnings.catch_warnings():  # the exact-model MHE predicts with the plant's step, not the controller's
        warnings.filterwarnings("ignore", message="the estimator integrates with RK4 steps")
        return AdaptiveController(ctrl, estimator, use_state_estimate=use_state_estimate)


def _closed_loop(cart, controller, mu: float, noise: float, seed: int, faults=()):
    return simulate_closed_loop(cart, controller, SWINGUP.x0, SWINGUP.horizon, DT, p_true=[mu],
                                cost=SWINGUP.cost, gamma=SWINGUP.gamma, noise_std=noise, seed=seed, faults=faults)


# ------------------------------------------------------------------ consistency
def _band(dof_total: float, n: float) -> list[float]:
    return [float(chi2.ppf(0.025, dof_total) / n), float(chi2.ppf(0.975, dof_total) / n)]


def _consistency(cart, make, runs: int, mu: float, noise: float) -> dict:
    K = int(round(SWINGUP.horizon / DT))
    nees = np.full((runs, K), np.nan)
    nees_x, nees_p = np.full((runs, K), np.nan), np.full((runs, K), np.nan)
    nis, dof = np.full((runs, K), np.nan), np.zeros((runs, K), int)
    costs, rejected, failures, mu_err = [], 0, 0, []
    t0 = time.perf_counter()
    for r in range(runs):
        est = Recording(make())
        res = _closed_loop(cart, _controller(est), mu, noise, seed=r)
        costs.append(float(res.cost))
        failures += int(res.failures)
        for k, (out, P) in enumerate(zip(est.results, est.covariances, strict=True)):
            nis[r, k], dof[r, k] = out.nis, out.nis_dof
            rejected += out.measurement == "rejected"
            e = np.r_[out.x_hat - res.x[k], out.p_hat - mu]
            nees[r, k] = e @ np.linalg.solve(P, e)
            nees_x[r, k] = e[:4] @ np.linalg.solve(P[:4, :4], e[:4])
            nees_p[r, k] = e[4] ** 2 / P[4, 4]
        mu_err.append(abs(est.results[-1].p_hat[0] - mu))
    wall = time.perf_counter() - t0
    used = dof > 0
    n_nis = int(used.sum())
    anis = float(np.nansum(nis[used]) / n_nis)
    d = int(np.median(dof[used]))
    per_run = np.array([np.nanmean(nis[r][used[r]]) for r in range(runs)])
    run_band = _band(d * used[0].sum(), used[0].sum())
    mean_nees = np.nanmean(nees[:, 1:], axis=0)  # k = 0: the prior is the measurement itself
    band = _band(5 * runs, runs)
    phases = {"swing_up_0_2s": slice(1, 40), "balance_2_5s": slice(40, K)}
    by_phase = {}
    for name, sl in phases.items():
        m = np.nanmean(nees[:, sl], axis=0)
        by_phase[name] = {
            "nees_mean": float(np.mean(m)),
            "nees_state_mean_4dof": float(np.nanmean(nees_x[:, sl])),
            "nees_param_mean_1dof": float(np.nanmean(nees_p[:, sl])),
            "share_below_band": float(np.mean(m < band[0])),
            "share_in_band": float(np.mean((m >= band[0]) & (m <= band[1]))),
            "share_above_band": float(np.mean(m > band[1])),
            "nis_mean": float(np.nanmean(np.where(used[:, sl], nis[:, sl], np.nan))),
        }
    return {
        "runs": runs,
        "nis": {
            "dof": d,
            "samples": n_nis,
            "time_and_run_average": anis,
            "band_95": _band(d * n_nis, n_nis),
            "per_run_average": {"median": float(np.median(per_run)), "min": float(per_run.min()),
                                "max": float(per_run.max()), "band_95": run_band,
                                "share_in_band": float(np.mean((per_run >= run_band[0]) & (per_run <= run_band[1])))},
        },
        "nees": {
            "dof": 5,
            "run_averaged_band_95": band,
            "time_average_of_run_average": float(np.mean(mean_nees)),
            "share_of_steps_below_band": float(np.mean(mean_nees < band[0])),
            "share_of_steps_in_band": float(np.mean((mean_nees >= band[0]) & (mean_nees <= band[1]))),
            "share_of_steps_above_band": float(np.mean(mean_nees > band[1])),
            "by_phase": by_phase,
            "run_average_per_step": mean_nees,
        },
        "rejected_samples": int(rejected),
        "controller_failures": int(failures),
        "cost": {"median": float(np.median(costs)), "max": float(np.max(costs))},
        "mu_error_final": {"median": float(np.median(mu_err)), "max": float(np.max(mu_err))},
        "wall_s": wall,
    }


# ------------------------------------------------------------------ faults
FAULT_CASES = {  # name: (kind of ocrl.ocp.Fault, samples)
    "stale": ("stale", 1),
    "frozen_3": ("stale", 3),
    "frozen_6": ("stale", 6),
    "dropout_3": ("missing", 3),
    "mu_jump": ("parameter", 1),
}


def _fault_run(cart, kind: str, options: dict | None, mu: float, noise: float, length: int, k0: int,
               seed: int) -> dict:
    """One closed loop with a fault at step ``k0``; ``options`` None: no estimator (the frozen RTI)."""
    est = None if options is None else Recording(MovingHorizonEstimator(cart, DT, **{**MHE, **options}))
    mu_plant, mu_true, faults = mu, mu, []
    if kind == "parameter":
        mu_plant, mu_true = 0.0, 0.2
        faults = [Fault("parameter", t=k0 * DT, value=[mu_true])]
    elif kind != "none":
        faults = [Fault(kind, t=k0 * DT, samples=length)]
    res = _closed_loop(cart, _controller(est), mu_plant, noise, seed=seed, faults=faults)
    out = {"cost": float(res.cost), "controller_failures": int(res.failures)}
    if est is not None:
        err = np.abs(np.array([r.p_hat[0] for r in est.results])[k0:] - mu_true)
        out.update({"rejections": int(est.estimator.rejections), "gate_reopenings": int(est.estimator.gate_reopenings),
                    "mu_error_max": float(err.max()), "mu_error_at_0.5s": float(err[10]),
                    "mu_error_at_1s": float(err[20]),
                    "status": "".join({"ok": ".", "partial": "p", "missing": "m", "rejected": "R"}[r.measurement]
                                      for r in est.results[k0 - 2 : k0 + 12])})
    return out


def _fault_case(cart, case: str, options: dict | None, mu: float, noise: float, starts, seeds) -> dict:
    """A fault case over fault times and seeds: medians and maxima, and the first run's record."""
    kind, length = FAULT_CASES[case] if case in FAULT_CASES else ("none", 0)
    runs = [_fault_run(cart, kind, options, mu, noise, length, k0, seed) for k0 in starts for seed in seeds]
    out = {"runs": len(runs), "cost_median": float(np.median([r["cost"] for r in runs])),
           "cost_max": float(np.max([r["cost"] for r in runs])),
           "controller_failures": int(sum(r["controller_failures"] for r in runs))}
    if options is not None:
        for key in ("mu_error_max", "mu_error_at_0.5s", "mu_error_at_1s"):
            out[f"{key}_median"] = float(np.median([r[key] for r in runs]))
        out["rejections_total"] = int(sum(r["rejections"] for r in runs))
        out["gate_reopenings_total"] = int(sum(r["gate_reopenings"] for r in runs))
        out["first_run_status"] = runs[0]["status"]
    return out


def _faults(cart, mu: float, noise: float, starts, seeds) -> dict:
    out: dict = {}
    for case in ("no_fault", *FAULT_CASES):
        rows = {name: _fault_case(cart, case, opts, mu, noise, starts, seeds) for name, opts in ESTIMATORS.items()}
        rows["no_estimator"] = _fault_case(cart, case, None, mu, noise, starts, seeds)
        out[case] = rows
    # the gate's re-opening: a real jump wants it early, a sensor fault later than it lasts
    out["gate_reopen_sweep"] = {
        f"K={K}": {case: _fault_case(cart, case, {"gate_reopen": K}, mu, noise, starts, seeds)
                   for case in ("mu_jump", "frozen_3", "frozen_6")}
        for K in (1, 2, 3, 5, 8)
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50, help="Monte-Carlo closed loops per variant")
    ap.add_argument("--mu", type=float, default=0.1, help="the plant's friction (the MHE starts from 0)")
    ap.add_argument("--no-faults", action="store_true", help="only the consistency runs")
    ap.add_argument("--fault-seeds", type=int, default=4, help="seeds per fault case (each at 0.5 s and 1 s)")
    ap.add_argument("--out", default=str(RECORD))
    args = ap.parse_args(argv)
    if args.runs < 2:
        ap.error("--runs must be >= 2")
    cart = models.get_system("cart_pendulum")
    noise = MHE["meas_std"]
    variants = {
        "mhe_default": lambda: MovingHorizonEstimator(cart, DT, **MHE),
        # the estimator's model is the truth's: a constant parameter
        "mhe_constant_parameter": lambda: MovingHorizonEstimator(cart, DT, **MHE, param_walk_std=1e-6),
        "mhe_smoothed_arrival": lambda: MovingHorizonEstimator(cart, DT, **MHE, arrival_update="smoothed"),
        "mhe_study": lambda: MovingHorizonEstimator(cart, DT, **MHE, substeps=2, gate=False, loss="l2",
                                                    param_rate_max=None, arrival_update="smoothed"),
        "ekf": lambda: ExtendedKalmanEstimator(cart, DT, estimate=("mu",), meas_std=noise, process_std=1e-6,
                                               param_std=1e-3, prior_param_std=1.0, p_init=[0.0]),
    }
    t0 = time.perf_counter()
    consistency = {name: _consistency(cart, make, args.runs, args.mu, noise) for name, make in variants.items()}
    starts, fault_seeds = (K_FAULT, 2 * K_FAULT), list(range(args.fault_seeds))
    faults = None if args.no_faults else _faults(cart, args.mu, noise, starts, fault_seeds)
    config = {
        "runs": args.runs, "seeds": list(range(args.runs)), "mu_plant": args.mu, "noise_std": noise,
        "duration_s": SWINGUP.horizon, "dt": DT, "controller": "RealTimeIteration(swingup_ocp(0.0, horizon=3.0))",
        "mhe": MHE, "ekf": {"process_std": 1e-6, "param_std": 1e-3}, "fault_seeds": fault_seeds,
        "fault_steps": list(starts), "fault_cases": FAULT_CASES, "estimator_options": ESTIMATORS,
    }
    result = {
        "benchmark": "perf_mhe_consistency",
        **provenance(config),
        "consistency": consistency,
        "faults": faults,
        "wall_s": time.perf_counter() - t0,
    }
    emit_json(jsonable(result), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
