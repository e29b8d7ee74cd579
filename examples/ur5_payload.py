"""A UR5 point-to-point motion under torque limits, with a payload its model does not have.

example-robot-data's UR5, torque limits lowered to half the URDF's efforts so that the
motion saturates them. RTI NMPC moves the arm between two postures on a plant that carries a
2 kg payload at the tool frame; the model declares the payload as a parameter, so the same
controller runs with the nominal model (0 kg), told the true mass, and fed by an MHE that
estimates the payload from noisy measurements.

    python examples/ur5_payload.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ocrl.estimation import AdaptiveController, MovingHorizonEstimator
from ocrl.models import from_urdf
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, plot_trajectory, simulate_closed_loop


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 1.5 s closed loop instead of 3 s")
    ap.add_argument("--out", default="results/examples/ur5_payload")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    ur5 = from_urdf("ur5", params=["payload"])  # torque bounds from the URDF's efforts (150, 28 N m)
    ur5_limits = ur5.u_max / 2.0
    start = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])
    goal = np.array([1.2, -1.0, 1.0, -1.0, -1.6, 0.5])
    cost = QuadraticCost(np.diag([100.0] * 6 + [1.0] * 6), 1e-5 * np.eye(6), x_ref=np.r_[goal, np.zeros(6)])
    ocp = OCP.from_system(ur5, horizon=1.0, dt=0.05, x0=np.r_[start, np.zeros(6)], cost=cost, substeps=2,
                          u_min=-ur5_limits, u_max=ur5_limits)
    payload = np.array([2.0])  # kg, at the tool frame
    duration = 1.5 if args.quick else 3.0

    runs = {}
    models = (("nominal model (0 kg)", ur5.p0), ("model told 2 kg", payload), ("MHE of the payload", ur5.p0))
    for name, p_model in models:
        controller = RealTimeIteration(ocp.replace(p=p_model), init_multistart=False)
        if name.startswith("MHE"):  # compiled in a full run (about 4 MB of C, once); the quick run skips that
            mhe = MovingHorizonEstimator(ur5, ocp.dt, horizon=10, estimate=["payload"], meas_std=1e-3,
                                         substeps=ocp.substeps, mode="rti", codegen=not args.quick)
            controller = AdaptiveController(controller, mhe)
        r = simulate_closed_loop(ur5, controller, ocp.x0, duration, ocp.dt, p_true=payload, cost=ocp.cost,
                                 noise_std=1e-4)
        runs[name] = r
        err = np.abs(r.x[-1, :6] - goal)
        print(f"{name}: cost {r.cost:.3f}, {r.failures} failed steps, largest joint error at the end "
              f"{err.max():.4f} rad, torque bound active in {np.mean(np.isclose(np.abs(r.u), ur5_limits).any(1)):.0%} "
              f"of samples, feedback {r.timing['feedback_ms']['median']:.2f} ms")
    p_hat = [s["p_hat"][0] for s in runs["MHE of the payload"].stats]
    print(f"MHE: payload estimate {p_hat[9]:.3f} kg after 0.5 s, {p_hat[-1]:.3f} kg at the end")
    (a, ra), (b, rb), _ = runs.items()
    plot_trajectory(ra.t, ra.x[:, :6], ra.u, out / "ur5_payload.png", title="UR5 with a 2 kg unmodelled payload",
                    state_names=ur5.state_names[:6], control_names=ur5.control_names,
                    reference=(rb.t, rb.x[:, :6], rb.u), labels=(a, b))
    print(f"figure in {out}/")
    return {name: {"cost": float(r.cost), "failures": r.failures,
                   "final_error": float(np.abs(r.x[-1, :6] - goal).max()),
                   "u_within_bounds": bool(np.all(np.abs(r.u) <= ur5_limits + 1e-9))} for name, r in runs.items()} | {
        "p_hat_0.5s": float(p_hat[9])}


if __name__ == "__main__":
    main()
