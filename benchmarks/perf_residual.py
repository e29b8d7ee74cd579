"""The compiled RTI with a learned residual against the nominal one, and the residual's training time.

Problem: the cart-pendulum swing-up RTI (60 intervals of 0.05 s, 5 RK4 substeps, 5 s closed loop
on the nominal plant). Controllers: the nominal RTI and the learned model's
(:meth:`ocrl.models.System.with_residual`, an :class:`~ocrl.models.MLPResidual` of all five
``[x, u]`` inputs) with 2x64 and 3x256 tanh networks; the compiled kernel evaluates the residual
for all intervals at once (``ocp/csrc/mlp_residual.c``). The residuals' output layers are zero
(hidden layers as initialised): the three closed loops then follow the same trajectory with the
same QPs, so the differences are the residual's computation alone (the closed-loop costs must
agree to rounding). All controllers start from the same nominal IPOPT plan.

Timing: per-sample wall and CPU time of both phases (feedback: measured state in, control out;
preparation: shift, linearisation with the residual, condensing), pooled over ``--repeats``
closed loops that alternate between the controllers run by run in this process; median, p95 and
max, and ratios against the nominal controller. ``--load`` lists the numbers of busy background
processes to run the same comparison under (default ``0 2``). Build times are measured in a
fresh codegen cache (``--keep-cache`` uses the normal one).

Training: :meth:`MLPResidual.fit` (PyTorch, float64, Adam on minibatches of 256, early stopping)
on ``--samples`` (z, r) pairs from the plant with Coulomb-like friction ``mu = 0.3`` against the
nominal model (the 2x64 network by default, ``--train-networks``), and the same algorithm in
JAX/optax (jit-compiled epochs, float64) in this process where JAX is installed: seconds per round
(one fit, JAX's compilation of its epoch included) and per epoch, both on one thread.

BLAS and OpenMP run single-threaded (set before NumPy loads), as the controllers' hot paths do.

``--in-ode`` also times the 2x64 residual as a term of the ode instead (evaluated in every RK4
stage of every substep, with its derivatives, inside the generated linearisation): the design the
library does not use, and why.

Usage: ``python -m ocrl.benchmarks.perf_residual [--repeats 10] [--load 0 2] [--samples 2500 5000]
[--in-ode] [--out FILE]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from ocrl.benchmarks.perf_vs_acados import background_load  # noqa: E402
from ocrl.io import emit_json, provenance  # noqa: E402

PHASES = ("feedback", "preparation")
NETWORKS = {"mlp_2x64": (64, 64), "mlp_3x256": (256, 256, 256)}
#: the issue's bound: the 2x64 residual's RTI at most this times the nominal per-sample CPU time
TARGET_RATIO = 1.5


def _summary(samples: list[float]) -> dict[str, float | None]:
    if not samples:
        return {"median": None, "p95": None, "max": None, "n": 0}
    a = np.asarray(samples)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a)),
            "n": int(a.size)}


class _NominalInit:
    """The initial plan of every controller: IPOPT on the nominal swing-up (the learned models'
    own NLP is not compiled; their residuals are zero at this theta, so it is their optimum too)."""

    def __init__(self, ocp0) -> None:
        from ocrl.ocp import IpoptSolver

        self.np = ocp0.np
        self.solver = IpoptSolver(ocp0)
        self._cache = {}

    def solve(self, x0, p=None, t0=0.0, **kw):
        key = tuple(np.round(np.asarray(x0, float), 12))
        if key not in self._cache:
            self._cache[key] = self.solver.solve(x0=x0, p=None if p is None else np.asarray(p)[: self.np], t0=t0)
        return self._cache[key]


def build_controllers(cache: str | None = None, in_ode: bool = False) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """The nominal and learned RTIs (kernel), their build facts, and the plant; built in the
    codegen cache ``cache`` (default: the normal one; the initial IPOPT plan always uses that).
    ``in_ode`` adds ``mlp_2x64_in_ode``: the same 2x64 residual as a term of the ode, evaluated
    in every RK4 stage with its derivatives inside the generated linearisation (the design
    :meth:`ocrl.models.System.with_residual` does not use; minutes to compile)."""
    from ocrl import models
    from ocrl.models import MLPResidual
    from ocrl.ocp import RealTimeIteration
    from ocrl.ocp.problems.swingup import SWINGUP, swingup_ocp

    ocp0 = swingup_ocp(0.0, horizon=3.0)
    plant = models.get_system("cart_pendulum", s_max=SWINGUP.s_max, f_max=SWINGUP.f_max)
    init = _NominalInit(ocp0)
    init.solve(SWINGUP.x0)
    if cache is not None:
        os.environ["OCRL_CACHE"] = cache
    ctrls, facts = {}, {}
    t0 = time.perf_counter()
    ctrls["nominal"] = RealTimeIteration(ocp0, init_solver=init, init_multistart=False, backend="kernel")
    facts["nominal"] = {"construct_s": time.perf_counter() - t0,
                        "kernel_build_s": ctrls["nominal"]._kernel.build_time_s, "n_theta": 0}
    for name, hidden in NETWORKS.items():
        res = MLPResidual(5, 2, hidden, activation="tanh")
        L = plant.with_residual(res)
        t0 = time.perf_counter()
        ocp1 = dataclasses.replace(ocp0, ode=L.ode, p=L.parameters(p=[0.0]), residual=L.acceleration_residual())
        c = RealTimeIteration(ocp1, init_solver=init, init_multistart=False, backend="kernel")
        facts[name] = {"construct_s": time.perf_counter() - t0, "kernel_build_s": c._kernel.build_time_s,
                       "n_theta": res.n_theta, "batched_residual": bool(c.kernel_residual),
                       "network": repr(res)}
        ctrls[name] = c
    if in_ode:
        import casadi as ca

        res = MLPResidual(5, 2, NETWORKS["mlp_2x64"], activation="tanh")
        L = plant.with_residual(res)
        x, u, p = L.symbols
        xdot = L.ode(x, u, p) + ca.vertcat(ca.SX.zeros(L.nq), L.acceleration_residual()(x, u, p))
        ode = ca.Function("ode", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
        t0 = time.perf_counter()
        ocp2 = dataclasses.replace(ocp0, ode=ode, p=L.parameters(p=[0.0]))
        c = RealTimeIteration(ocp2, init_solver=init, init_multistart=False, backend="kernel")
        facts["mlp_2x64_in_ode"] = {"construct_s": time.perf_counter() - t0, "kernel_build_s": c._kernel.build_time_s,
                                    "n_theta": res.n_theta, "batched_residual": False, "network": repr(res),
                                    "residual_in": "ode (every RK4 stage of every substep)"}
        ctrls["mlp_2x64_in_ode"] = c
    return ctrls, facts, plant


def timed_runs(ctrls: dict, plant, repeats: int, load: int) -> dict[str, Any]:
    """Interleaved closed loops under ``load`` busy processes: per controller and phase the pooled
    samples' summaries (wall and CPU), the costs; ratios against the nominal controller."""
    from ocrl.ocp import simulate_closed_loop
    from ocrl.ocp.problems.swingup import SWINGUP

    def run(c):
        return simulate_closed_loop(plant, c, SWINGUP.x0, 5.0, SWINGUP.dt, p_true=[0.0], cost=SWINGUP.cost,
                                    gamma=SWINGUP.gamma)

    for c in ctrls.values():  # warm-up: first calls, caches, page faults
        run(c)
    samples = {n: {p: {"wall": [], "cpu": []} for p in PHASES} for n in ctrls}
    costs = {n: [] for n in ctrls}
    failures = {n: 0 for n in ctrls}
    la0 = os.getloadavg()
    t0 = time.perf_counter()
    with background_load(load) as n_load:
        for _ in range(repeats):
            for name, c in ctrls.items():
                r = run(c)
                costs[name].append(float(r.cost))
                failures[name] += int(r.failures)
                for p in PHASES:
                    samples[name][p]["wall"] += [s[f"{p}_ms"] for s in r.stats if f"{p}_ms" in s]
                    samples[name][p]["cpu"] += [s[f"{p}_cpu_ms"] for s in r.stats if f"{p}_cpu_ms" in s]
    out: dict[str, Any] = {"load_processes": n_load, "loadavg_before": list(la0),
                           "loadavg_after": list(os.getloadavg()), "wall_s": time.perf_counter() - t0,
                           "controllers": {}, "ratios_over_nominal": {}}
    for name in ctrls:
        out["controllers"][name] = {
            **{p: {k: _summary(samples[name][p][k]) for k in ("wall", "cpu")} for p in PHASES},
            "cost": float(np.median(costs[name])), "failures": failures[name]}
    base = out["controllers"]["nominal"]
    for name in ctrls:
        if name == "nominal":
            continue
        ours = out["controllers"][name]
        out["ratios_over_nominal"][name] = {
            p: {f"{k}_{s}": ours[p][k][s] / base[p][k][s] if base[p][k][s] else None
                for k in ("wall", "cpu") for s in ("median", "p95", "max")} for p in PHASES}
        out["ratios_over_nominal"][name]["cost_difference"] = ours["cost"] - base["cost"]
    r = out["ratios_over_nominal"].get("mlp_2x64")
    if r is not None:
        out["mlp_2x64_within_target"] = bool(all(r[p]["cpu_median"] <= TARGET_RATIO for p in PHASES))
    return out


# ------------------------------------------------------------------ training
def training_data(n: int, seed: int = 0):
    """``n`` pairs ``(z, r)``: states and forces drawn over the swing-up's range, the plant with
    ``mu = 0.3`` one sample on, the acceleration residual against the nominal model."""
    from ocrl import models
    from ocrl.models.residual_system import residual_targets
    from ocrl.ocp.problems.swingup import SWINGUP

    s = models.get_system("cart_pendulum", s_max=SWINGUP.s_max, f_max=SWINGUP.f_max)
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n),
                         rng.uniform(-8, 8, n)])
    U = rng.uniform(-SWINGUP.f_max, SWINGUP.f_max, (n, 1))
    dt = SWINGUP.dt
    F = s.rk4(dt, 5).map(n)
    p_true = np.array([0.3])
    Xn = np.asarray(F(X.T, U.T, np.repeat(p_true[:, None], n, axis=1))).T
    R = residual_targets(s, X, U, Xn, dt, p=[0.0], substeps=5)
    return np.hstack([X, U]), R


def fit_jax(res, Z, R, *, epochs: int = 600, lr: float = 3e-3, weight_decay: float = 1e-6, batch_size: int = 256,
            val_fraction: float = 0.2, seed: int = 0, patience: int = 100) -> dict[str, Any]:
    """:meth:`MLPResidual.fit`'s algorithm in JAX/optax (float64): the same split, normalisation,
    Adam with L2 weight decay (torch's ``weight_decay``), minibatches, bounded output and early
    stopping; one jit-compiled function per epoch (a scan over the full minibatches, then the last
    partial one). XLA runs on one thread, as torch does in the fit (``XLA_FLAGS``, set before JAX
    is first imported). Returns seconds (with and without the first epoch's compilation), epochs,
    RMSE."""
    if "jax" not in sys.modules:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import optax

    from ocrl.models.residual import split_and_normalise

    t0 = time.perf_counter()
    tr, val, (m_in, s_in, m_out, s_out) = split_and_normalise(Z, R, val_fraction, seed)
    n_val = len(val)
    rng = np.random.default_rng(seed)
    rng.permutation(len(Z))  # the split's draw: the epochs' orders follow it, as in the torch fit's loop
    Zt, Yt = jnp.asarray((Z - m_in) * s_in), jnp.asarray((R - m_out) / s_out)
    widths = res.widths
    key = jax.random.PRNGKey(seed)
    params = []
    for k in range(len(widths) - 1):  # torch.nn.Linear's initialisation
        key, k1, k2 = jax.random.split(key, 3)
        bound = 1.0 / np.sqrt(widths[k])
        params.append((jax.random.uniform(k1, (widths[k + 1], widths[k]), jnp.float64, -bound, bound),
                       jax.random.uniform(k2, (widths[k + 1],), jnp.float64, -bound, bound)))
    b = res.bound

    def predict(ps, z):
        h = z
        for i, (W, c) in enumerate(ps):
            h = h @ W.T + c
            if i < len(ps) - 1:
                h = jnp.tanh(h)
        return b * jnp.tanh(h / b)

    def loss(ps, idx):
        return jnp.mean((predict(ps, Zt[idx]) - Yt[idx]) ** 2)

    opt = optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(lr))
    state = opt.init(params)

    @jax.jit
    def step(carry, idx):
        ps, st = carry
        g = jax.grad(loss)(ps, idx)
        upd, st = opt.update(g, st, ps)
        return (optax.apply_updates(ps, upd), st), None

    n_full = len(tr) // batch_size

    @jax.jit
    def epoch_fn(ps, st, order):
        (ps, st), _ = jax.lax.scan(step, (ps, st), order[: n_full * batch_size].reshape(n_full, batch_size))
        return ps, st

    val_idx = jnp.asarray(val if n_val else tr)
    val_loss = jax.jit(loss)
    best, best_params, since, epoch, t_first = np.inf, params, 0, 0, None
    for epoch in range(1, int(epochs) + 1):  # noqa: B007 (the epochs run are reported)
        order = jnp.asarray(tr[rng.permutation(len(tr))])
        params, state = epoch_fn(params, state, order)
        if len(tr) % batch_size:
            (params, state), _ = step((params, state), order[n_full * batch_size:])
        v = float(val_loss(params, val_idx))
        if t_first is None:
            t_first = time.perf_counter() - t0
        if v < best - 1e-12:
            best, best_params, since = v, params, 0
        else:
            since += 1
            if since >= patience:
                break
    seconds = time.perf_counter() - t0
    pred = np.asarray(predict(best_params, Zt)) * s_out + m_out
    rmse = np.sqrt(np.mean((pred[val] - R[val]) ** 2, axis=0)).tolist()
    return {"seconds": seconds, "seconds_first_epoch": t_first, "epochs": epoch, "val_rmse": rmse,
            "seconds_per_epoch_after_first": (seconds - t_first) / max(epoch - 1, 1),
            "xla_flags": os.environ.get("XLA_FLAGS")}


def training(samples: list[int], networks: dict[str, tuple]) -> dict[str, Any]:
    """Seconds per round (one fit) of each network on each data size, torch and (if installed) JAX."""
    import importlib.util

    from ocrl.models import MLPResidual

    have_jax = importlib.util.find_spec("jax") is not None and importlib.util.find_spec("optax") is not None
    out: dict[str, Any] = {"jax_available": have_jax, "runs": []}
    for n in samples:
        Z, R = training_data(n)
        for name, hidden in networks.items():
            res = MLPResidual(5, 2, hidden)
            rep = res.fit(Z, R)
            row = {"network": name, "samples": n, "torch": {
                "seconds": rep.seconds, "epochs": rep.epochs, "seconds_per_epoch": rep.seconds / rep.epochs,
                "val_rmse": rep.val_rmse, "baseline_rmse": rep.baseline_rmse}}
            if have_jax:
                row["jax"] = fit_jax(res, Z, R)
                row["jax_over_torch_seconds"] = row["jax"]["seconds"] / rep.seconds
            out["runs"].append(row)
            print(f"fit {name} on {n}: torch {rep.seconds:.2f} s ({rep.epochs} epochs)"
                  + (f", jax {row['jax']['seconds']:.2f} s ({row['jax']['epochs']} epochs)" if have_jax else ""),
                  file=sys.stderr)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=10, help="interleaved closed-loop runs per controller")
    ap.add_argument("--load", type=int, nargs="+", default=[0, 2], help="busy background processes, per comparison")
    ap.add_argument("--samples", type=int, nargs="*", default=[2500, 5000], help="training set sizes (none: skip)")
    ap.add_argument("--train-networks", nargs="+", choices=list(NETWORKS), default=["mlp_2x64"],
                    help="networks to time the training of (3x256: minutes per fit)")
    ap.add_argument("--keep-cache", action="store_true", help="build in the normal codegen cache (may be warm)")
    ap.add_argument("--in-ode", action="store_true",
                    help="also time the 2x64 residual inside the ode (evaluated per RK4 stage; minutes to compile)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    result: dict[str, Any] = {"benchmark": "perf_residual", **provenance(dict(vars(args)))}
    result["threads"] = {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    try:
        import importlib.metadata as md

        result["versions_extra"] = {k: _version(md, k) for k in ("torch", "jax", "jaxlib", "optax", "flax")}
    except Exception:  # pragma: no cover - metadata only
        pass
    result["target_ratio"] = TARGET_RATIO
    cache = None if args.keep_cache else tempfile.TemporaryDirectory(prefix="ocrl_perf_residual_")
    old = os.environ.get("OCRL_CACHE")
    try:
        ctrls, facts, plant = build_controllers(None if cache is None else cache.name, in_ode=args.in_ode)
    finally:
        if old is None:
            os.environ.pop("OCRL_CACHE", None)
        else:
            os.environ["OCRL_CACHE"] = old
    result["builds"] = facts
    result["fresh_cache"] = cache is not None
    result["timing"] = {}
    for load in args.load:
        entry = timed_runs(ctrls, plant, args.repeats, load)
        result["timing"][f"load{load}"] = entry
        for name, r in entry["ratios_over_nominal"].items():
            print(f"load {load}: {name} / nominal CPU median: preparation {r['preparation']['cpu_median']:.2f}, "
                  f"feedback {r['feedback']['cpu_median']:.2f}", file=sys.stderr)
    if args.samples:
        result["training"] = training(args.samples, {k: NETWORKS[k] for k in args.train_networks})
    if cache is not None:
        cache.cleanup()
    emit_json(result, args.out)
    return 0


def _version(md, name: str) -> str | None:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return None


if __name__ == "__main__":
    sys.exit(main())
