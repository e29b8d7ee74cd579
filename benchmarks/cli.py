"""The ``ocrl`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["main", "build_parser"]


def _cmd_models_list(args: argparse.Namespace) -> int:
    import models

    for name in models.list_systems():
        print(models.get_system(name))
    return 0


def _models_check(args: argparse.Namespace) -> int:
    import models
    from models.check import model_twin_errors, twin_errors
    from models.robots import load_example_robot

    names = args.systems or models.list_systems()
    report = {"tolerance": args.tol, "samples": args.samples, "seed": args.seed, "systems": {}}
    ok = True
    for name in names:
        errs = twin_errors(models.get_system(name), args.samples, args.seed)
        report["systems"][name] = errs
        ok &= max(errs.values()) <= args.tol
    for robot in args.robots:
        errs = model_twin_errors(load_example_robot(robot), args.samples, args.seed)
        report["systems"][f"example-robot-data:{robot}"] = errs
        ok &= max(errs.values()) <= args.tol
    report["ok"] = bool(ok)
    print(json.dumps(report, indent=2))
    return 0 if ok else 1


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _cmd_ocp_swingup(args: argparse.Namespace) -> int:
    from ocp.plotting import plot_trajectory
    from ocp.swingup import solve_swingup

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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ocrl`` (one sub-command per job)."""
    parser = argparse.ArgumentParser(
        prog="ocrl", description="ocrl: optimal control, NMPC, estimation and RL compensators for robots."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p_models = sub.add_parser("models", help="list the robot models and check their CasADi twins")
    msub = p_models.add_subparsers(dest="action", metavar="ACTION")
    msub.required = True
    p_list = msub.add_parser("list", help="list the systems with their states, controls and parameters")
    p_list.set_defaults(func=_cmd_models_list)
    p_check = msub.add_parser("check", help="compare every system's CasADi twin with Pinocchio (JSON report)")
    p_check.add_argument("--systems", nargs="*", help="systems to check (default: all)")
    p_check.add_argument("--robots", nargs="*", default=["double_pendulum"], help="example-robot-data robots")
    p_check.add_argument("--samples", type=int, default=20, help="random states per system")
    p_check.add_argument("--seed", type=int, default=0)
    p_check.add_argument("--tol", type=float, default=1e-9, help="largest accepted relative error")
    p_check.set_defaults(func=_models_check)

    p_ocp = sub.add_parser("ocp", help="solve optimal control problems")
    osub = p_ocp.add_subparsers(dest="action", metavar="PROBLEM")
    osub.required = True
    p_sw = osub.add_parser("swingup", help="the cart-pendulum swing-up OCP of the thesis (SPEC numbers)")
    p_sw.add_argument("--mu", type=_finite_float, default=0.0, help="pendulum friction (N s m^-2), default 0")
    p_sw.add_argument("--horizon", type=_finite_float, default=None, help="horizon T in s (default 5)")
    p_sw.add_argument("--dt", type=_finite_float, default=None, help="sampling time in s (default 0.05)")
    p_sw.add_argument("--solver", choices=["ipopt", "sqp"], default="ipopt")
    p_sw.add_argument("--qp", choices=["osqp", "proxsuite"], default="proxsuite", help="QP backend of the SQP")
    p_sw.add_argument("--integrator", choices=["rk4", "cvodes"], default="rk4")
    p_sw.add_argument("--no-multistart", action="store_true", help="one solve from the resting guess")
    p_sw.add_argument("--json", action="store_true", help="print one JSON object")
    p_sw.add_argument("--plot", metavar="FILE", help="write a figure of states and force")
    p_sw.set_defaults(func=_cmd_ocp_swingup)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ocrl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"ocrl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
