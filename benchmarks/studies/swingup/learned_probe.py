"""One learned-NMPC cell with other settings than the study's, for the tuning notes on the study page.

``python -m ocrl.benchmarks.studies.swingup.learned_probe --mu 0.2 --seed 1 --samples 2000 --plan learned``
prints one JSON object: the settings, the final regret, and per round the samples so far, the
evaluation episode's regret, whether the fit was deployed and the round's seconds. Without
options it is the study's ``NMPC-learned`` cell (``LEARNED_CALLS``); ``--adapt`` the
``NMPC-learned-adapt`` one.
"""

from __future__ import annotations

import argparse
import json
import sys

from ocrl.benchmarks.studies.swingup.methods import LEARNED_CALLS


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mu", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--adapt", action="store_true", help="NMPC-learned-adapt's settings (MHE of mu on top)")
    p.add_argument("--plan", choices=("refined", "nominal", "learned"), default=None)
    p.add_argument("--inputs", default=None, help="comma list of s,phi,sd,phid,F or 'all'")
    p.add_argument("--hidden", default=None, help="e.g. 32x32")
    p.add_argument("--mhe-prior-std", type=float, default=None)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--exploration-std", type=float, default=None)
    a = p.parse_args(argv)
    from ocrl.benchmarks.studies.swingup.nmpc import run_learned_swingup

    cfg = dict(LEARNED_CALLS["NMPC-learned-adapt" if a.adapt else "NMPC-learned"])
    if a.plan:
        cfg["plan"] = a.plan
    if a.inputs:
        cfg["inputs"] = None if a.inputs == "all" else a.inputs.split(",")
    if a.hidden:
        cfg["hidden"] = [int(h) for h in a.hidden.split("x")]
    for key in ("mhe_prior_std", "epochs", "exploration_std"):
        if getattr(a, key) is not None:
            cfg[key] = getattr(a, key)
    out = run_learned_swingup(mu=a.mu, seed=a.seed, samples=a.samples, **cfg)
    rounds = [{k: r[k] for k in ("samples", "regret", "accepted", "seconds")} for r in out["learning"]["rounds"]]
    doc = {"mu": a.mu, "seed": a.seed, "samples": a.samples, "config": cfg, "regret": out["regret"],
           "fallbacks": out["learning"]["fallbacks"], "rounds": rounds,
           "mu_hat_final": out["mu_hat"][-1] if out.get("mu_hat") else None}
    json.dump(doc, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
