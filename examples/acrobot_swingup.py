"""The acrobot from a URDF: swing-up OCP, then RTI NMPC on the plant.

example-robot-data's double pendulum driven at joint2 (joint1 passive), +-2 N m. The OCP is
solved with IPOPT from structured guesses; the same problem then runs as real-time-iteration
NMPC on the plant (Pinocchio's ABA, not the controller's CasADi model).

    python examples/acrobot_swingup.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ocrl.models import from_urdf
from ocrl.ocp import (
    OCP,
    IpoptSolver,
    QuadraticCost,
    RealTimeIteration,
    plot_trajectory,
    simulate_closed_loop,
    solve_multistart,
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 2 s closed loop instead of 6 s")
    ap.add_argument("--out", default="results/examples/acrobot_swingup")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # the model: one call from the URDF (joint damping from the URDF, efforts given)
    acrobot = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0])

    # the problem: from hanging (q = pi) to upright (q = 0) in 4 s
    ocp = OCP.from_system(acrobot, horizon=4.0, dt=0.02, x0=[np.pi, 0.0, 0.0, 0.0],
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    sol = solve_multistart(IpoptSolver(ocp))
    print(f"OCP: {sol.status}, cost {sol.cost:.3f}, best guess {sol.info['guess']!r}")
    plot_trajectory(sol.t, sol.x, sol.u, out / "ocp.png", title="acrobot swing-up (OCP)",
                    state_names=acrobot.state_names, control_names=acrobot.control_names)

    # the closed loop: RTI NMPC on the plant
    rti = RealTimeIteration(ocp)
    res = simulate_closed_loop(acrobot, rti, ocp.x0, 2.0 if args.quick else 6.0, ocp.dt, cost=ocp.cost)
    up = np.pi - np.mod(np.pi - res.x[-1, :2], 2 * np.pi)
    print(f"NMPC: {res.failures} failed steps of {len(res.u)}, final angles {np.round(up, 4)}, "
          f"feedback {res.timing['feedback_ms']['median']:.2f} ms (median)")
    plot_trajectory(res.t, res.x, res.u, out / "nmpc.png", title="acrobot under RTI NMPC",
                    state_names=acrobot.state_names, control_names=acrobot.control_names,
                    reference=(sol.t, sol.x, sol.u), labels=("closed loop", "OCP"))
    print(f"figures in {out}/")
    return {"ocp_cost": float(sol.cost), "failures": res.failures, "final_angles": up.tolist()}


if __name__ == "__main__":
    main()
