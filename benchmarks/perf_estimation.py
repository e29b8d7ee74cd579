"""Time per sample of the estimators on the same noisy swing-up data (1 s window at 0.05 s).

Variants, all run in this process on identical data (the OC swing-up controls applied to the
plant with friction ``mu``, full-state measurements with noise ``--noise``):

* ``mhe_ideal`` - the moving horizon estimator solved to convergence every sample (IPOPT);
* ``mhe_rti`` - the real-time MHE (Kuehl, Diehl et al. 2011): one Gauss-Newton step per
  sample, a compiled condensed linearisation and a small dense ProxSuite QP;
* ``ekf`` - the filterpy EKF on the augmented state (the baseline the ratios refer to);
* ``ukf`` - the filterpy UKF on the same augmented state.

Reports per-sample time over the full windows (median, p95, max; the time of ``update``, all
in), the friction error after 1.5 s and at the end, and the ratio of each variant's median time
to the EKF's; for ``mhe_rti`` also the median linearisation and QP times and the QP iterations.
Target (issue): real-time MHE <= 5 ms. On a loaded machine single samples can take a
scheduler time slice longer (a few ms), which shows in ``max`` and sometimes ``p95``.
Usage: ``python -m ocrl.benchmarks.perf_estimation [--mu MU] [--noise S] [--out FILE]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ocrl import models
from ocrl.estimation.kalman import ExtendedKalmanEstimator, UnscentedKalmanEstimator
from ocrl.estimation.mhe import MovingHorizonEstimator
from ocrl.io import emit_json, provenance
from ocrl.ocp.problems.swingup import solve_swingup


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mu", type=float, default=0.1)
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=20, help="MHE window in samples (20 = 1 s)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    cart = models.get_system("cart_pendulum")
    oc = solve_swingup(args.mu)
    rng = np.random.default_rng(args.seed)
    xs = [oc.x[0].copy()]
    for u in oc.u[:60]:  # 3 s: the swing-up and the start of the balance
        xs.append(cart.simulate(xs[-1], u, 0.05, p=[args.mu]))
    ys = [x + rng.normal(0, args.noise, 4) for x in xs]
    std = max(args.noise, 1e-6)
    # the estimators as the swing-up study configures them (2 RK4 substeps per sample)
    common = dict(estimate=("mu",), substeps=2, meas_std=std, p_init=[0.0])
    make = {
        "mhe_ideal": lambda: MovingHorizonEstimator(cart, 0.05, horizon=args.window, prior_param_std=1.0, **common),
        "mhe_rti": lambda: MovingHorizonEstimator(
            cart, 0.05, horizon=args.window, prior_param_std=1.0, mode="rti", **common
        ),
        "ekf": lambda: ExtendedKalmanEstimator(cart, 0.05, param_std=3e-3, **common),
        "ukf": lambda: UnscentedKalmanEstimator(cart, 0.05, param_std=3e-3, **common),
    }
    variants = {}
    for name, factory in make.items():
        for _warm in range(2):  # the first pass builds the per-window-length solvers
            est = factory()
            times, mu_hat, infos = [], [], []
            for k, y in enumerate(ys):
                t0 = time.perf_counter()
                r = est.update(y, oc.u[k - 1] if k else None)
                times.append(1e3 * (time.perf_counter() - t0))
                mu_hat.append(float(r.p_hat[0]))
                infos.append(getattr(r, "info", {}) or {})
        steady = times[args.window + 1 :]  # full windows only
        variants[name] = {
            "ms_per_sample": {
                "median": float(np.median(steady)),
                "p95": float(np.percentile(steady, 95)),
                "max": float(np.max(steady)),
            },
            "mu_error_at_1.5s": abs(mu_hat[30] - args.mu),
            "mu_error_final": abs(mu_hat[-1] - args.mu),
            "failures": int(getattr(est, "failures", 0)),
        }
        full = infos[args.window + 1 :]
        if full and "qp_ms" in full[0]:
            variants[name]["phases_median_ms"] = {
                "linearise": float(np.median([i["linearise_ms"] for i in full])),
                "qp": float(np.median([i["qp_ms"] for i in full])),
            }
            variants[name]["qp_iterations"] = {
                "median": float(np.median([i["qp_iterations"] for i in full])),
                "max": int(max(i["qp_iterations"] for i in full)),
            }
    base = variants["ekf"]["ms_per_sample"]["median"]
    for v in variants.values():
        v["time_ratio_vs_ekf"] = round(v["ms_per_sample"]["median"] / base, 2)
    result = {
        "benchmark": "perf_estimation",
        **provenance(vars(args) | {"samples": len(ys), "dt": 0.05}),
        "variants": variants,
        "target": "real-time MHE <= 5 ms per sample with a 1 s window at 0.05 s",
        "target_met": bool(variants["mhe_rti"]["ms_per_sample"]["median"] <= 5.0),
    }
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
