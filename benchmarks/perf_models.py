"""Speed of the model right-hand sides: CasADi SX (plain, JIT) against Pinocchio's ``aba``.

Prints one JSON object: per system, ODE evaluations per second of

* ``pin_aba_python`` - the numeric plant RHS (actuation + ``pinocchio.aba``) called from Python
  per state: the baseline every ratio refers to;
* ``casadi_sx`` - ``System.ode`` (the SX virtual machine) called from Python per state;
* ``casadi_sx_map`` - the same function mapped over a batch in one call (no Python per state);
* ``casadi_jit`` / ``casadi_jit_map`` - the same, compiled to C by CasADi's JIT (if a compiler exists).

All variants run in the same process on the same random states; ratios are against the baseline.
Usage: ``python -m ocrl.benchmarks.perf_models [--systems ...] [--seconds S] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time

import numpy as np

from ocrl import models
from ocrl.io import emit_json, provenance


def _rate(fn, n_items: int, seconds: float) -> float:
    """Items per second of ``fn()`` (which processes ``n_items``), best of repeated timed blocks."""
    fn()  # warm-up
    best, t_end = 0.0, time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = max(best, n_items / dt)
        if time.perf_counter() > t_end:
            return best


def bench_system(name: str, seconds: float, batch: int, seed: int, jit: bool) -> dict:
    s = models.get_system(name)
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(batch, s.nx)) * 0.5
    U = rng.uniform(s.u_min, s.u_max, size=(batch, s.nu))
    P = np.tile(s.p0, (batch, 1))
    rhs = s.plant_rhs()
    n_single = min(batch, 200)

    def loop(f):
        def run():
            for k in range(n_single):
                f(X[k], U[k], P[k])

        return run

    out = {"nx": s.nx, "nu": s.nu, "batch": batch}
    rates = {"pin_aba_python": _rate(loop(rhs), n_single, seconds)}
    rates["casadi_sx"] = _rate(loop(s.ode), n_single, seconds)
    fmap = s.ode.map(batch)
    rates["casadi_sx_map"] = _rate(lambda: fmap(X.T, U.T, P.T), batch, seconds)
    if jit:
        fj = s.ode_jit()
        fjm = fj.map(batch)
        rates["casadi_jit"] = _rate(loop(fj), n_single, seconds)
        rates["casadi_jit_map"] = _rate(lambda: fjm(X.T, U.T, P.T), batch, seconds)
        # the compiled code computes the same numbers
        err = np.max(np.abs(np.array(fjm(X.T, U.T, P.T)) - np.array(fmap(X.T, U.T, P.T))))
        out["jit_max_abs_diff"] = float(err)
    out["evals_per_s"] = {k: round(v, 1) for k, v in rates.items()}
    base = rates["pin_aba_python"]
    out["ratio_vs_pin_aba_python"] = {k: round(v / base, 3) for k, v in rates.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="*", default=models.list_systems())
    ap.add_argument("--seconds", type=float, default=1.0, help="timing budget per variant")
    ap.add_argument("--batch", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-jit", action="store_true")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    jit = not args.no_jit and (shutil.which("gcc") or shutil.which("cc")) is not None
    result = {
        "benchmark": "perf_models",
        **provenance({k: v for k, v in vars(args).items()} | {"jit": jit}),
        "systems": {},
    }
    for name in args.systems:
        result["systems"][name] = bench_system(name, args.seconds, args.batch, args.seed, jit)
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
