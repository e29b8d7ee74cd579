"""The acrobot balancing on a plant with five times its model's joint damping: RTI NMPC frozen,
and RTI NMPC with an MHE that estimates the damping.

example-robot-data's double pendulum driven at joint2 (+-2 N m); the model has the URDF's
damping 0.05 at joint2, the plant 0.25. Both controllers start from a push away from upright
and see noisy full-state measurements.

    python examples/acrobot_mhe.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ocrl.estimation import AdaptiveController, MovingHorizonEstimator
from ocrl.models import from_urdf
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 1.5 s closed loop instead of 4 s")
    ap.add_argument("--out", default="results/examples/acrobot_mhe")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # the model declares its joint-2 damping as a parameter; the plant has five times it
    acrobot = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0], params=["damping:joint2"])
    p_plant = 5.0 * acrobot.p0
    ocp = OCP.from_system(acrobot, horizon=1.5, dt=0.02, x0=[0.3, -0.6, 0.0, 0.0], substeps=4,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    duration = 1.5 if args.quick else 4.0

    runs = {}
    for name in ("frozen", "with MHE"):
        controller = RealTimeIteration(ocp)
        if name == "with MHE":  # the estimate goes to the controller every sample
            mhe = MovingHorizonEstimator(acrobot, ocp.dt, horizon=25, estimate=["damping:joint2"],
                                         meas_std=1e-3, substeps=ocp.substeps, mode="rti")
            controller = AdaptiveController(controller, mhe)
        runs[name] = simulate_closed_loop(acrobot, controller, ocp.x0, duration, ocp.dt, p_true=p_plant,
                                          cost=ocp.cost, noise_std=1e-3)
        r = runs[name]
        print(f"RTI {name}: cost {r.cost:.2f}, {r.failures} failed steps, final q {np.round(r.x[-1, :2], 3)}")

    p_hat = np.array([s["p_hat"][0] for s in runs["with MHE"].stats])
    fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for name, r in runs.items():
        for i, ls in enumerate(("-", "--")):
            ax[0].plot(r.t, r.x[:, i], ls, label=f"{acrobot.state_names[i]}, {name}")
        ax[1].step(r.t[:-1], r.u[:, 0], where="post", label=name)
    ax[2].plot(runs["with MHE"].t[:-1], p_hat, label="MHE estimate")
    ax[2].axhline(p_plant[0], color="k", ls=":", label="plant")
    ax[0].set_ylabel("angle [rad]")
    ax[1].set_ylabel("tau_joint2 [N m]")
    ax[2].set_ylabel("damping:joint2")
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.suptitle("acrobot, plant damping 5x the model's: RTI frozen vs RTI + MHE")
    fig.tight_layout()
    fig.savefig(out / "acrobot_mhe.png", dpi=110)
    i1 = int(round(1.0 / ocp.dt))
    print(f"estimate after 1 s: {p_hat[i1 - 1]:.4f} (plant {p_plant[0]:g}); figure in {out}/")
    return {"cost": {k: float(r.cost) for k, r in runs.items()},
            "failures": {k: r.failures for k, r in runs.items()},
            "final_q": {k: r.x[-1, :2].tolist() for k, r in runs.items()},
            "p_hat_1s": float(p_hat[i1 - 1]), "p_plant": float(p_plant[0])}


if __name__ == "__main__":
    main()
