"""The cart-pendulum tracking a moving cart reference while balancing, with a custom path constraint.

The pendulum is held upright while the cart follows a square wave of +-0.5 m (smoothed steps
every 2 s); a path constraint keeps the cart slower than 0.8 m/s and the pendulum within 0.25 rad
of upright. RTI NMPC reads the reference at every node of its 1.5 s horizon (it sees the steps
coming); the same controller given only the reference's present value, copied across the horizon,
is shown beside it.

    python examples/cart_tracking.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ocrl import models
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop


def cart_reference(t):
    """States ``(s, phi, sd, phid)`` to track: the cart at +-0.5 m, switching every 2 s; upright."""
    t = np.asarray(t, float)
    s = 0.5 * np.tanh(8.0 * np.sin(np.pi * t / 2.0))
    return np.stack([s, 0 * t, 0 * t, 0 * t], axis=1)


def present_only(t):
    """The reference's value now, copied across the horizon (what a fixed x_ref gives)."""
    return np.tile(cart_reference(np.asarray(t)[:1]), (len(t), 1))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 4 s closed loop instead of 8 s")
    ap.add_argument("--out", default="results/examples/cart_tracking")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    cart = models.get_system("cart_pendulum")

    def speed_and_lean(x, u):  # g(x, u) >= 0 at every node
        return [0.8**2 - x[2] ** 2, 0.25**2 - x[1] ** 2]

    cost = QuadraticCost(np.diag([20.0, 5.0, 0.5, 0.1]), [[1e-3]])
    ocp = OCP.from_system(cart, horizon=1.5, dt=0.05, x0=np.zeros(4), cost=cost, reference=cart_reference,
                          path_constraints=speed_and_lean, path_at_terminal=False)
    duration = 4.0 if args.quick else 8.0

    runs = {}
    for name, ref in (("reference along the horizon", cart_reference), ("present value only", present_only)):
        res = simulate_closed_loop(cart, RealTimeIteration(ocp.replace(reference=ref)), ocp.x0, duration, ocp.dt,
                                   cost=cost, reference=cart_reference)  # both scored against the moving one
        runs[name] = res
        print(f"{name}: cost {res.cost:.3f}, {res.failures} failed steps, max |sd| {np.abs(res.x[:, 2]).max():.3f} "
              f"m/s, max |phi| {np.abs(res.x[:, 1]).max():.3f} rad, feedback "
              f"{res.timing['feedback_ms']['median']:.2f} ms")
    fig, ax = plt.subplots(4, 1, figsize=(7, 7.5), sharex=True)
    t = next(iter(runs.values())).t
    ax[0].plot(t, cart_reference(t)[:, 0], "k:", label="reference")
    ax[2].axhspan(-0.8, 0.8, color="0.92", lw=0, label="allowed")
    for name, r in runs.items():
        ax[0].plot(r.t, r.x[:, 0], label=name)
        ax[1].plot(r.t, r.x[:, 1])
        ax[2].plot(r.t, r.x[:, 2])
        ax[3].step(r.t[:-1], r.u[:, 0], where="post")
    for a, label in zip(ax, ("s [m]", "phi [rad]", "sd [m/s]", "F [N]"), strict=True):
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[2].legend(fontsize=7)
    ax[3].set_xlabel("t [s]")
    fig.suptitle("cart-pendulum tracking a square wave under RTI NMPC")
    fig.tight_layout()
    fig.savefig(out / "cart_tracking.png", dpi=110)
    print(f"figure in {out}/")
    return {name: {"cost": float(r.cost), "failures": r.failures, "max_speed": float(np.abs(r.x[:, 2]).max()),
                   "max_lean": float(np.abs(r.x[:, 1]).max())} for name, r in runs.items()}


if __name__ == "__main__":
    main()
