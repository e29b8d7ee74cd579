"""A learned residual beside MPML on the acrobot whose plant has Coulomb friction: three NMPCs side by side.

example-robot-data's double pendulum driven at joint2 (+-2 N m), balanced upright by RTI NMPC on
its frictionless model; the plant has 0.3 N m of Coulomb friction at joint2 (the stick-slip limit
cycle of ``examples/acrobot_mpml.py``). Three controllers on the same plant and the same start:

* NMPC: the RTI on the nominal model, frozen;
* NMPC + MPML: the same RTI with an SAC compensator trained for ``--steps`` plant steps;
* NMPC-learned: an RTI on the model with a learned residual acceleration
  (``System.with_residual``), whose weights :class:`ResidualLearner` fits in rounds of
  exploring episodes on the plant (about the same number of plant samples), gates against the
  nominal model on held-out data and deploys as parameters (no rebuild).

    python examples/acrobot_residual.py [--quick] [--out DIR] [--steps N] [--inputs all|q_joint2,v_joint2,...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from stable_baselines3 import SAC

from ocrl.learning import configure_torch_cpu, make_compensation_env
from ocrl.learning.residual import ExploringController, ResidualLearner, Transitions
from ocrl.models import MLPResidual, PlantOptions, from_urdf
from ocrl.ocp import OCP, IpoptSolver, QuadraticCost, RealTimeIteration, simulate_closed_loop


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="300 plant steps for each learner, a 2x16 residual and a 2 s test instead of 6 s")
    ap.add_argument("--steps", type=int, default=5_000, help="plant steps for SAC and for the residual's data")
    ap.add_argument("--inputs", default="all", help="the residual's inputs: 'all' of [x, u] or names, comma-separated")
    ap.add_argument("--hidden", default=None, help="hidden widths of the residual, e.g. 32,32 (quick: 16,16)")
    ap.add_argument("--no-mpml", action="store_true", help="skip the MPML training (its row is then absent)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/examples/acrobot_residual")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps, duration = (300, 2.0) if args.quick else (args.steps, 6.0)
    hidden = tuple(int(h) for h in (args.hidden or ("16,16" if args.quick else "32,32")).split(","))
    configure_torch_cpu(1)

    acrobot = from_urdf("double_pendulum", actuated=["joint2"], u_max=[2.0])
    cost = QuadraticCost(np.diag([10.0, 10.0, 0.1, 0.1]), 0.01 * np.eye(1))
    x0 = np.array([0.3, -0.6, 0.0, 0.0])
    dt, substeps, episode = 0.02, 4, 3.0  # an exploring episode: 3 s, as the MPML environment's
    ocp = OCP.from_system(acrobot, horizon=1.5, dt=dt, x0=x0, substeps=substeps, cost=cost)
    plant = PlantOptions(coulomb={"joint2": 0.3}, method="implicit-friction")
    nmpc = RealTimeIteration(ocp)

    def test(controller):
        return simulate_closed_loop(acrobot, controller, x0, duration, dt, plant_options=plant, cost=cost)

    res, timing = {"NMPC": test(nmpc)}, {}

    # NMPC + MPML, as examples/acrobot_mpml.py: SAC learns a compensating torque (<= 0.5 N m)
    if not args.no_mpml:
        t0 = time.perf_counter()
        env = make_compensation_env(acrobot, ocp, nmpc, "mpml", plant=plant, u_rl_max=0.5, init_noise=0.1,
                                    horizon=episode, reward_scale=100.0)
        agent = SAC("MlpPolicy", env, seed=args.seed, device="cpu", gamma=0.9,
                    learning_starts=min(500, steps // 2), policy_kwargs={"net_arch": [64, 64]}, verbose=0)
        agent.learn(steps)
        timing["NMPC + MPML"] = time.perf_counter() - t0
        res["NMPC + MPML"] = test(env.policy_controller(agent))

    # NMPC-learned: the residual's weights are parameters of one RTI, built once
    names = [*acrobot.state_names, *acrobot.control_names]
    inputs = names if args.inputs == "all" else args.inputs.split(",")
    learned = acrobot.with_residual(MLPResidual(len(inputs), acrobot.nv, hidden), inputs=inputs)
    t0 = time.perf_counter()
    ocp_learned = OCP.from_system(learned, horizon=1.5, dt=dt, x0=x0, substeps=substeps, cost=cost)
    # --quick: the initial IPOPT solve (at each episode's reset) in CasADi's virtual machine rather
    # than a minute of compiling its NLP, and one solve instead of the multistart
    quick = {"init_solver": IpoptSolver(ocp_learned, codegen=False), "init_multistart": False} if args.quick else {}
    rti = RealTimeIteration(ocp_learned, **quick)
    build_s = time.perf_counter() - t0

    def run(controller, k):
        if isinstance(controller, ExploringController):  # collection: a perturbed start, as MPML's episodes
            start = x0 + np.random.default_rng([args.seed, k]).normal(0.0, 0.1, 4)
            return simulate_closed_loop(acrobot, controller, start, episode, dt, plant_options=plant, cost=cost)
        return test(controller)  # evaluation: the test episode, without exploration

    t0 = time.perf_counter()
    learner = ResidualLearner(learned, rti, run, exploration_std=0.03, substeps=substeps, seed=args.seed,
                              fit_options={"epochs": 300, "patience": 50})
    rounds = int(np.ceil(steps / int(round(episode / dt))))

    def progress(h):
        print(f"round {h.round}: {h.samples} samples, fit {'accepted' if h.accepted else 'refused (fallback)'} "
              f"(held-out error {h.error_learned:.3g} vs nominal {h.error_nominal:.3g}), "
              f"test cost {h.evaluation['cost']:.2f}", flush=True)

    learner.learn(rounds, max_samples=steps, progress=progress)
    timing["NMPC-learned"] = time.perf_counter() - t0
    res["NMPC-learned"] = test(rti)  # the last deployed weights (the last round's evaluation)

    tail = int(round(2.0 / dt))  # the last 2 s: the limit cycle's size
    summary = {"steps": steps, "duration": duration, "residual": repr(learned.residual), "inputs": inputs,
               "rti_build_s": build_s, "training_s": timing}
    for k, r in res.items():
        amp = np.abs(r.x[-tail:, :2]).max(axis=0)
        summary[k] = {"cost": float(r.cost), "failures": int(r.failures), "amplitude": amp.tolist(),
                      "median_cpu_ms": {t: v["median"] for t, v in r.timing.items() if t.endswith("cpu_ms")}}
        print(f"{k}: cost {r.cost:.2f}, {r.failures} failed steps, swing in the last 2 s {np.round(amp, 3)} rad")
    hist = learner.history
    curve = {"samples": [h.samples for h in hist], "cost": [h.evaluation["cost"] for h in hist],
             "accepted": [h.accepted for h in hist], "error_nominal": [h.error_nominal for h in hist],
             "error_learned": [h.error_learned for h in hist], "deployed_worse": [h.deployed_worse for h in hist]}
    costs = np.array(curve["cost"])
    # off the collected data: the one-step errors of the deployed residual and of the nominal model
    # on the transitions of NMPC-learned's own test episode
    own = Transitions(dt)
    own.add_closed_loop(res["NMPC-learned"], -1)
    e_nominal, e_learned = learner.errors(learner.theta, own)
    np.save(out / "theta.npy", learner.theta)
    summary["learning"] = {"rounds": len(hist), "samples": learner.samples, "fallbacks": learner.fallbacks,
                           "worse_than_nmpc": int(np.sum(costs > res["NMPC"].cost)),
                           "cost_median_last_half": float(np.median(costs[len(costs) // 2 :])),
                           "test_episode_error": {"nominal": e_nominal, "learned": e_learned},
                           "curve": curve}
    print(f"NMPC-learned: {len(hist)} rounds, {learner.samples} plant samples, {learner.fallbacks} fallbacks, "
          f"{summary['learning']['worse_than_nmpc']} evaluations worse than the frozen NMPC; "
          f"median cost over the last half of the rounds {summary['learning']['cost_median_last_half']:.2f}")
    print(f"one-step error on NMPC-learned's test episode: learned {e_learned:.3g}, nominal {e_nominal:.3g}")

    fig = plt.figure(figsize=(7, 8))
    ax = fig.subplots(3, 1)
    for k, r in res.items():
        ax[0].plot(r.t, r.x[:, 0], label=k)
        ax[1].plot(r.t, r.x[:, 1], label=k)
    for a, lab in zip(ax[:2], ("q_joint1 [rad]", "q_joint2 [rad]"), strict=True):
        a.set_ylabel(lab)
        a.set_xlabel("t [s]")
    s, acc = np.array(curve["samples"]), np.array(curve["accepted"])
    ax[2].plot(s, costs, "o-", ms=3, color="C2", label="NMPC-learned (test episode after each round)")
    ax[2].plot(s[~acc], costs[~acc], "x", color="k", ms=7, label="fallback to the nominal model")
    for i, k in enumerate(("NMPC", "NMPC + MPML")):
        if k in res:
            ax[2].axhline(res[k].cost, color=f"C{i}", ls="--", label=f"{k}" + (f" ({steps} steps)" if i else ""))
    ax[2].set_xlabel("plant samples collected")
    ax[2].set_ylabel("closed-loop cost")
    ax[2].set_yscale("log")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"acrobot with Coulomb friction: RTI NMPC, + MPML, with a learned residual ({learned.residual.n_in}"
                 f" inputs, {'x'.join(map(str, hidden))})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "acrobot_residual.png", dpi=110)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "learning"} | {
        "learning": {k: v for k, v in summary["learning"].items() if k != "curve"}}))
    print(f"figure in {out}/")
    return summary


if __name__ == "__main__":
    main()
