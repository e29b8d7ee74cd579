"""An MPML compensator (SB3's SAC) beside RTI NMPC on the acrobot, whose plant has Coulomb friction.

example-robot-data's double pendulum driven at joint2 (+-2 N m), balanced upright by RTI NMPC on
its frictionless model; the plant has 0.3 N m of Coulomb friction at joint2, which turns the
balance into a limit cycle. An RL agent learns a compensating torque (at most 0.5 N m) that makes
the plant follow the model's one-step predictions (MPML, thesis Ch. 4); RL never replaces the
NMPC, it adds to it.

    python examples/acrobot_mpml.py [--quick] [--out DIR] [--steps N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from stable_baselines3 import SAC

from ocrl.learning import configure_torch_cpu, make_compensation_env
from ocrl.models import PlantOptions, from_urdf
from ocrl.ocp import OCP, QuadraticCost, RealTimeIteration, simulate_closed_loop


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="300 training steps and a 2 s test instead of 6 s")
    ap.add_argument("--steps", type=int, default=20_000, help="SAC training steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/examples/acrobot_mpml")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps, duration = (300, 2.0) if args.quick else (args.steps, 6.0)
    configure_torch_cpu(1)

    acrobot = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0])
    ocp = OCP.from_system(acrobot, horizon=1.5, dt=0.02, x0=[0.3, -0.6, 0.0, 0.0], substeps=4,
                          cost=QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1)))
    plant = PlantOptions(coulomb={"joint2": 0.3}, method="implicit-friction")
    nmpc = RealTimeIteration(ocp)

    # the environment: the NMPC inside, the action its compensation, the reward MPML's
    env = make_compensation_env(acrobot, ocp, nmpc, "mpml", plant=plant, u_rl_max=0.5, init_noise=0.1,
                                horizon=3.0, reward_scale=100.0)
    agent = SAC("MlpPolicy", env, seed=args.seed, device="cpu", gamma=0.9, learning_starts=min(500, steps // 2),
                policy_kwargs={"net_arch": [64, 64]}, verbose=0)
    agent.learn(steps)

    runs = {"NMPC": nmpc, "NMPC + MPML": env.policy_controller(agent)}
    res = {k: simulate_closed_loop(acrobot, c, ocp.x0, duration, ocp.dt, plant_options=plant, cost=ocp.cost)
           for k, c in runs.items()}
    tail = int(round(2.0 / ocp.dt))  # the last 2 s: the limit cycle's size
    summary = {}
    for k, r in res.items():
        amp = np.abs(r.x[-tail:, :2]).max(axis=0)
        summary[k] = {"cost": float(r.cost), "failures": r.failures, "amplitude": amp.tolist()}
        print(f"{k}: cost {r.cost:.2f}, {r.failures} failed steps, swing in the last 2 s {np.round(amp, 3)} rad")
    u_rl = np.array([s["u_rl"][0] for s in res["NMPC + MPML"].stats])
    v2 = res["NMPC + MPML"].x[:-1, 3]
    friction = 0.3 * np.tanh(2000.0 * v2)  # the torque the plant's friction takes away
    summary["corr_u_rl_friction"] = float(np.corrcoef(u_rl, friction)[0, 1]) if u_rl.std() > 0 else 0.0
    print(f"correlation of the learned compensation with the friction torque: {summary['corr_u_rl_friction']:.2f}")

    fig, ax = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, r in res.items():
        ax[0].plot(r.t, r.x[:, 0], label=k)
        ax[1].plot(r.t, r.x[:, 1], label=k)
    ax[2].step(res["NMPC + MPML"].t[:-1], u_rl, where="post", label="learned u_RL")
    ax[2].plot(res["NMPC + MPML"].t[:-1], friction, ":", label="friction torque 0.3 sign(v2)")
    for a, lab in zip(ax, ("q_joint1 [rad]", "q_joint2 [rad]", "torque [N m]"), strict=True):
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    ax[2].set_xlabel("t [s]")
    fig.suptitle(f"acrobot with Coulomb friction: RTI NMPC alone and with MPML ({steps} SAC steps)")
    fig.tight_layout()
    fig.savefig(out / "acrobot_mpml.png", dpi=110)
    print(f"figure in {out}/")
    return summary


if __name__ == "__main__":
    main()
