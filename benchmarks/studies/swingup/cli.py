"""The swing-up study's commands: ``ocrl ocp swingup``, ``ocrl nmpc swingup`` (and ``rl``, ``regret``)."""

from __future__ import annotations

import argparse
import json

from ocrl.benchmarks.cli_args import finite_float

__all__ = ["add_parsers"]


def _cmd_ocp_swingup(args: argparse.Namespace) -> int:
    from ocrl.ocp.plotting import plot_trajectory
    from ocrl.ocp.problems.swingup import solve_swingup

    if args.horizon is not None and args.horizon <= 0:
        raise ValueError(f"--horizon must be positive, got {args.horizon}")
    if args.dt is not None and args.dt <= 0:
        raise ValueError(f"--dt must be positive, got {args.dt}")
    if args.mu < 0:
        raise ValueError(f"--mu must be >= 0, got {args.mu}")
    sol = solve_swingup(
        args.mu,
        args.horizon,
        args.dt,
        solver=args.solver,
        qp=args.qp,
        integrator=args.integrator,
        multistart=not args.no_multistart,
    )
    out = {
        "status": sol.status,
        "success": sol.success,
        "cost": sol.cost,
        "solve_time_s": sol.solve_time_s,
        "build_time_s": sol.info["build_time_s"],
        "iterations": sol.iterations,
        "solver": sol.solver,
        "integrator": args.integrator,
        "mu": args.mu,
        "regret_hanging": sol.info["regret_hanging"],
        "hanging_cost": sol.info["hanging_cost"],
        "guess": sol.info.get("guess"),
        "multistart": sol.info.get("multistart"),
        "t": sol.t.tolist(),
        "x": sol.x.tolist(),
        "u": sol.u.tolist(),
    }
    if args.plot:
        plot_trajectory(
            sol.t,
            sol.x,
            sol.u,
            args.plot,
            title=f"swing-up OC, mu = {args.mu:g}, cost {sol.cost:.3f}",
            state_names=("s [m]", "phi [rad]", "sd [m/s]", "phid [rad/s]"),
            control_names=("F [N]",),
        )
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{sol.solver}: {sol.status} in {sol.iterations} iterations, {sol.solve_time_s:.3f} s "
            f"(winning guess: {out['guess']})"
        )
        print(f"cost {sol.cost:.6f}, regret of hanging still {out['regret_hanging']:.4f} (thesis: 11.73)")
        print(f"final state {[round(float(v), 4) for v in sol.x[-1]]}")
        if args.plot:
            print(f"figure written to {args.plot}")
    return 0 if sol.success else 1

def _cmd_nmpc_swingup(args: argparse.Namespace) -> int:
    from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup

    if args.mu < 0 or args.model_mu < 0:
        raise ValueError("--mu and --model-mu must be >= 0")
    if args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if args.noise < 0:
        raise ValueError(f"--noise must be >= 0, got {args.noise}")
    out = run_nmpc_swingup(
        args.controller,
        args.mu,
        args.model_mu,
        args.qp,
        args.duration,
        args.noise,
        args.seed,
        estimator=args.estimator,
        mhe_mode=args.mhe_mode,
    )
    if args.plot:
        import numpy as np

        from ocrl.ocp.plotting import plot_trajectory
        from ocrl.ocp.problems.swingup import solve_swingup

        oc = solve_swingup(args.mu)
        plot_trajectory(
            np.asarray(out["t"]),
            np.asarray(out["x"]),
            np.asarray(out["u"]),
            args.plot,
            title=f"{args.controller} closed loop, mu = {args.mu:g} (model {args.model_mu:g}), "
            f"regret {out['regret']:.3f}",
            state_names=("s [m]", "phi [rad]", "sd [m/s]", "phid [rad/s]"),
            control_names=("F [N]",),
            reference=(oc.t, oc.x, oc.u),
            labels=(args.controller, "OC"),
        )
    if args.json:
        print(json.dumps(out))
    else:
        t = out["timing"]
        print(
            f"{args.controller}: cost {out['cost']:.4f}, OC {out['oc_cost']:.4f}, regret {out['regret']:.4f}; "
            f"failures {out['failures']}, violations {out['violations']['total']}"
        )
        print("R2 vs OC: " + ", ".join(f"{k} {100 * v:.2f}%" for k, v in out["r2"].items()))
        if "mu_hat" in out:
            print(
                f"mu_hat: after 1.5 s {out['mu_hat'][min(30, len(out['mu_hat']) - 1)]:.4f}, "
                f"final {out['mu_hat'][-1]:.4f} (true {args.mu:g})"
            )
        for phase, st in t.items():
            print(f"{phase}: median {st['median']:.3f}, p95 {st['p95']:.3f}, max {st['max']:.3f}")
    return 0


def add_parsers(sub) -> None:
    """Register the study's commands on the ``ocrl`` sub-parsers: ``ocp``, ``nmpc``, ``rl``, ``regret``."""
    from ocrl.benchmarks.studies.swingup.regret_cli import add_parser as add_regret
    from ocrl.benchmarks.studies.swingup.rl_cli import add_parser as add_rl

    p_ocp = sub.add_parser("ocp", help="solve optimal control problems")
    osub = p_ocp.add_subparsers(dest="action", metavar="PROBLEM")
    osub.required = True
    p_sw = osub.add_parser("swingup", help="the cart-pendulum swing-up OCP of the thesis (the thesis's numbers)")
    p_sw.add_argument("--mu", type=finite_float, default=0.0, help="pendulum friction (N s m^-2), default 0")
    p_sw.add_argument("--horizon", type=finite_float, default=None, help="horizon T in s (default 5)")
    p_sw.add_argument("--dt", type=finite_float, default=None, help="sampling time in s (default 0.05)")
    p_sw.add_argument("--solver", choices=["ipopt", "sqp"], default="ipopt")
    p_sw.add_argument("--qp", choices=["osqp", "proxsuite"], default="proxsuite", help="QP backend of the SQP")
    p_sw.add_argument("--integrator", choices=["rk4", "cvodes"], default="rk4")
    p_sw.add_argument("--no-multistart", action="store_true", help="one solve from the resting guess")
    p_sw.add_argument("--json", action="store_true", help="print one JSON object")
    p_sw.add_argument("--plot", metavar="FILE", help="write a figure of states and force")
    p_sw.set_defaults(func=_cmd_ocp_swingup)

    p_nmpc = sub.add_parser("nmpc", help="run NMPC closed loops on the plant")
    nsub = p_nmpc.add_subparsers(dest="action", metavar="PROBLEM")
    nsub.required = True
    p_ns = nsub.add_parser("swingup", help="cart-pendulum swing-up closed loop (iNMPC or RTI)")
    p_ns.add_argument("--controller", choices=["inmpc", "rti"], default="rti")
    p_ns.add_argument("--mu", type=finite_float, default=0.0, help="the plant's (true) friction")
    p_ns.add_argument("--model-mu", type=finite_float, default=0.0, help="the controller's model friction")
    p_ns.add_argument(
        "--qp",
        choices=["auto", "proxsuite", "osqp", "hpipm", "proxsuite-sparse", "osqp-sparse"],
        default="auto",
        help="QP backend of the RTI",
    )
    p_ns.add_argument("--duration", type=finite_float, default=5.0)
    p_ns.add_argument("--noise", type=finite_float, default=0.0, help="measurement noise std (all states)")
    p_ns.add_argument("--seed", type=int, default=0)
    p_ns.add_argument(
        "--estimator",
        choices=["mhe", "ekf", "ukf"],
        default=None,
        help="adaptive control: estimate mu on-line and feed it to the controller",
    )
    p_ns.add_argument(
        "--mhe-mode",
        choices=["ideal", "rti"],
        default="ideal",
        help="MHE solved to convergence (ideal) or one Gauss-Newton step per sample (rti)",
    )
    p_ns.add_argument("--json", action="store_true")
    p_ns.add_argument("--plot", metavar="FILE")
    p_ns.set_defaults(func=_cmd_nmpc_swingup)

    add_rl(sub)
    add_regret(sub)
