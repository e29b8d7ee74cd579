"""The method registry of the regret study: name -> one cell's computation.

A *cell* is one closed loop (or, for ``OC``, one optimal-control solution) of one method on the
cart-pendulum plant with pendulum friction ``mu``, for one seed. Every method function has the
signature ``fn(mu, seed, ctx) -> dict`` and returns the keys of :data:`RESULT_KEYS`:

``cost``
    the trajectory cost (3.6) of the run;
``oc_cost``
    the cost of OC re-solved with the true ``mu`` (the regret baseline);
``regret``
    ``cost - oc_cost`` (0 for OC by definition);
``violated``
    whether any sample left the cart's position bounds (``violations["samples"] > 0``);
``violation_samples``, ``failures``
    number of samples outside the bounds and of controller steps that reported a failure;
``x``, ``u``
    the trajectory (lists, ``K + 1`` states and ``K`` controls);
``r2``
    R^2 per component ``s, phi, sd, phid, F`` against OC at the same ``mu``.

The NMPC methods and OC are deterministic (no noise): they need one seed only, and the runner
schedules them with seed 0 alone. ``RL`` and ``RL-adapt`` are stochastic; their seed is the
training seed of the policy learned at ``mu = 0``. ``NMPC-learned`` and ``NMPC-learned-adapt``
are stochastic too: their seed seeds the exploration noise and the fits of the residual learned on
the plant at the cell's ``mu`` (:func:`ocrl.benchmarks.studies.swingup.nmpc.run_learned_swingup`);
their cell is the last evaluation episode, and they add ``learning`` (the learning curve: per round
the samples so far, the evaluation episode's regret, whether the fit was deployed; the number of
fallbacks to the nominal model), which the runner writes to ``learning/<cell>.json``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ocrl.benchmarks.engine.store import config_hash

__all__ = [
    "METHODS",
    "FROZEN",
    "STOCHASTIC",
    "RL_METHODS",
    "RESULT_KEYS",
    "R2_KEYS",
    "CellContext",
    "method_config",
    "config_hash",
    "mu_tag",
    "policy_dir",
    "adapted_dir",
    "train_policy",
    "progress_path",
    "DEFAULT_METHODS",
    "LEARNED_METHODS",
    "LEARNED_CALLS",
    "learned_config",
    "run_method",
    "check_methods",
]

#: Method names, in the order used in files, tables and plots.
METHODS: tuple[str, ...] = ("OC", "iNMPC", "NMPC", "iNMPC-adapt", "NMPC-adapt", "RL", "RL-adapt",
                             "NMPC-learned", "NMPC-learned-adapt")
#: The thesis's methods: what the smoke and quick profiles run by default (the learned ones on request).
DEFAULT_METHODS: tuple[str, ...] = METHODS[:7]
#: Methods that do not adapt to the friction (the thesis's "frozen" methods).
FROZEN: tuple[str, ...] = ("iNMPC", "NMPC", "RL")
#: NMPC on a model with a residual learned on the plant at the cell's mu (with MHE of mu on top).
LEARNED_METHODS: tuple[str, ...] = ("NMPC-learned", "NMPC-learned-adapt")
#: Methods with a random component: run with several seeds.
STOCHASTIC: tuple[str, ...] = ("RL", "RL-adapt", *LEARNED_METHODS)
#: Methods that need the policy trained at mu = 0.
RL_METHODS: tuple[str, ...] = ("RL", "RL-adapt")
RESULT_KEYS: tuple[str, ...] = (
    "cost",
    "oc_cost",
    "regret",
    "violated",
    "violation_samples",
    "failures",
    "x",
    "u",
    "r2",
)
R2_KEYS: tuple[str, ...] = ("s", "phi", "sd", "phid", "F")

#: Bump when a method's computation changes so that stored cells are not reused.
CELL_VERSION = 1


@dataclass(frozen=True)
class CellContext:
    """What a cell needs besides ``(method, mu, seed)``; it is sent to the workers.

    Attributes
    ----------
    out_dir : str
        The study's output folder (policies are cached under ``out_dir/policies``; with Dask the
        folder must be on a file system the workers share).
    duration : float
        Length of every closed loop and assessment episode in s (5 s, as the OC horizon).
    rl_steps : int or None
        Environment steps of the RL training at ``mu = 0``.
    rl_schedule_steps : int or None
        The run its learning-rate decay and curriculum are laid out for (default ``rl_steps``;
        :func:`ocrl.benchmarks.studies.swingup.rl.swingup_config`).
    rl_algo : str
        The RL algorithm handed to :func:`ocrl.benchmarks.studies.swingup.rl.train_swingup`.
    rl_variant : str
        How it is trained (:data:`ocrl.benchmarks.studies.swingup.rl.TRAINING_VARIANTS`).
    adapt_fraction : float
        ``RL-adapt`` continues training for ``adapt_fraction * rl_steps`` steps on the plant.
    learned_samples : int
        Plant samples (sampling intervals, exploration episodes only) the learned methods collect
        for their residual (``NMPC-learned``, ``NMPC-learned-adapt``).
    eval_seed : int
        Seed of the (deterministic) RL assessment episode.
    """

    out_dir: str
    duration: float = 5.0
    rl_steps: int | None = None
    rl_algo: str = "sac"
    rl_variant: str = "sb3"
    adapt_fraction: float = 0.05
    eval_seed: int = 0
    rl_schedule_steps: int | None = None
    learned_samples: int = 1000


def method_config(method: str, ctx: CellContext) -> dict[str, Any]:
    """The part of the configuration that affects ``method``'s results (hashed into the cell key)."""
    cfg: dict[str, Any] = {"cell_version": CELL_VERSION, "method": method, "duration": float(ctx.duration)}
    if method in NMPC_CALLS:
        cfg["call"] = dict(NMPC_CALLS[method])
    if method in LEARNED_CALLS:
        cfg["learned"] = learned_config(method, ctx)
    if method in RL_METHODS:
        cfg.update(rl_config(ctx))
        if method == "RL-adapt":
            cfg["adapt_fraction"] = float(ctx.adapt_fraction)
    return cfg


def rl_config(ctx: CellContext) -> dict[str, Any]:
    """The configuration of the RL training at ``mu = 0`` (shared by ``RL`` and ``RL-adapt``).

    It includes the learner's full configuration (hyper-parameters, environment options; the seed
    aside), so a change of the RL defaults does not silently reuse cached policies or cells.
    """
    cfg: dict[str, Any] = {"rl_algo": ctx.rl_algo, "rl_steps": ctx.rl_steps, "eval_seed": int(ctx.eval_seed)}
    if ctx.rl_steps is not None:
        # the variant shows in the learner's configuration (backend, n_envs, hyper-parameters)
        learner = _rl_module().swingup_config(
            0.0, int(ctx.rl_steps), 0, ctx.rl_algo, ctx.rl_variant, schedule_steps=ctx.rl_schedule_steps
        ).to_dict()
        for own_key in ("seed", "steps"):  # keys of their own (the cell's seed, rl_steps)
            learner.pop(own_key)
        cfg["learner"] = learner
    return cfg


def mu_tag(mu: float) -> str:
    """``mu`` as used in keys and file names (rounded to 6 decimals, ``%g``): 0.04 -> ``"0.04"``."""
    return f"{round(float(mu), 6):g}"


def policy_dir(ctx: CellContext, seed: int) -> Path:
    """Cache folder of the policy trained at ``mu = 0`` with ``seed`` (one per RL configuration)."""
    return Path(ctx.out_dir) / "policies" / f"rl-{config_hash(rl_config(ctx))}" / f"seed{seed}"


def adapted_dir(ctx: CellContext, seed: int, mu: float) -> Path:
    """Cache folder of the policy of ``seed`` adapted to the plant with friction ``mu``."""
    cfg = {**rl_config(ctx), "adapt_fraction": float(ctx.adapt_fraction)}
    return Path(ctx.out_dir) / "policies" / f"rl-{config_hash(cfg)}" / f"seed{seed}_mu{mu_tag(mu)}"


def check_methods(names) -> tuple[str, ...]:
    """Validate method names (exact spelling); raise ``ValueError`` listing the valid ones."""
    names = tuple(names)
    bad = [n for n in names if n not in METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {', '.join(map(repr, bad))}; valid methods: {', '.join(METHODS)}")
    if not names:
        raise ValueError(f"no methods given; valid methods: {', '.join(METHODS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate method names in {list(names)}")
    return tuple(m for m in METHODS if m in names)


# --- OC ---------------------------------------------------------------------------------------


def _oc(mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
    import numpy as np

    from ocrl.ocp.problems.swingup import SWINGUP, solve_swingup

    sol = solve_swingup(mu, horizon=ctx.duration)
    if not sol.success:
        raise RuntimeError(f"OC did not converge at mu={mu:g}: {sol.status}")
    x = np.asarray(sol.x)
    samples = int(np.sum(np.abs(x[:, 0]) > SWINGUP.s_max + 1e-6))
    return {
        "cost": float(sol.cost),
        "oc_cost": float(sol.cost),
        "regret": 0.0,
        "violated": samples > 0,
        "violation_samples": samples,
        "failures": 0,
        "x": x.tolist(),
        "u": np.asarray(sol.u).tolist(),
        "r2": dict.fromkeys(R2_KEYS, 1.0),
    }


# --- NMPC -------------------------------------------------------------------------------------

#: method -> keyword arguments of :func:`ocrl.ocp.problems.swingup.run_nmpc_swingup` (besides ``mu`` and
#: ``duration``): the one place that defines the NMPC methods. Frozen: the ideal model mu = 0;
#: adaptive: MHE estimates mu starting from 0. These arguments are part of the method's
#: configuration hash, so changing one (e.g. ``"mhe_mode": "rti"`` for NMPC-adapt) recomputes
#: that method's cells instead of reusing stored ones.
NMPC_CALLS: dict[str, dict[str, Any]] = {
    "iNMPC": {"controller": "inmpc", "model_mu": 0.0},
    "NMPC": {"controller": "rti", "model_mu": 0.0},
    "iNMPC-adapt": {"controller": "inmpc", "model_mu": 0.0, "estimator": "mhe"},
    "NMPC-adapt": {"controller": "rti", "model_mu": 0.0, "estimator": "mhe", "mhe_mode": "rti"},  # real-time MHE
}


def _closed_loop_result(res: dict[str, Any]) -> dict[str, Any]:
    """A cell's :data:`RESULT_KEYS` (and the final estimate of an adaptive method) from a closed
    loop's record (:func:`~ocrl.benchmarks.studies.swingup.nmpc.run_nmpc_swingup`'s)."""
    samples = int(res["violations"]["samples"])
    out = {
        "cost": float(res["cost"]),
        "oc_cost": float(res["oc_cost"]),
        "regret": float(res["regret"]),
        "violated": samples > 0,
        "violation_samples": samples,
        "failures": int(res["failures"]),
        "x": res["x"],
        "u": res["u"],
        "r2": {k: res["r2"][k] for k in R2_KEYS},
    }
    if res.get("mu_hat"):
        out["mu_hat_final"] = float(res["mu_hat"][-1])
    return out


def _nmpc(method: str) -> Callable[[float, int, CellContext], dict[str, Any]]:
    def run(mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
        from ocrl.benchmarks.studies.swingup.nmpc import run_nmpc_swingup

        return _closed_loop_result(run_nmpc_swingup(mu=mu, duration=ctx.duration, **NMPC_CALLS[method]))

    run.__name__ = f"run_{method.replace('-', '_')}"
    return run


# --- NMPC on a learned model -----------------------------------------------------------------

#: How the residual of the learned methods is learned (keywords of
#: :func:`ocrl.benchmarks.studies.swingup.nmpc.run_learned_swingup` besides ``mu``, ``seed``,
#: ``duration`` and the budget ``samples``, which is the profile's). The plant's mismatch is the
#: pendulum's viscous torque ``-mu phid``; its accelerations are ``H(phi)^-1 [0, -mu phid]``, a
#: function of ``phi`` and ``phid`` alone: those are the residual's inputs. The study page says
#: what else was tried.
#: The RTI's initial plan is the nominal model's refined on the learned one (``plan="refined"``:
#: planned on the learned model alone, its 3 s multistart sometimes keeps a near-rest plan and the
#: swing-up comes late). NMPC-learned-adapt's MHE is the study's with a tight prior on mu (0.01
#: instead of 1): the residual explains the friction, the estimate corrects what is left.
_LEARNED_BASE: dict[str, Any] = {
    "model_mu": 0.0, "hidden": [16, 16], "inputs": ["phi", "phid"], "activation": "tanh", "bound": 3.0,
    "exploration_std": 0.03, "epochs": 300, "substeps": 5, "plan": "refined",
}
LEARNED_CALLS: dict[str, dict[str, Any]] = {
    "NMPC-learned": dict(_LEARNED_BASE),
    "NMPC-learned-adapt": {**_LEARNED_BASE, "estimator": "mhe", "mhe_mode": "rti", "mhe_prior_std": 0.01},
}


def learned_config(method: str, ctx: CellContext) -> dict[str, Any]:
    """The keywords of ``method``'s :func:`~ocrl.benchmarks.studies.swingup.nmpc.run_learned_swingup`
    call (its budget included), hashed into its cell keys."""
    return {**LEARNED_CALLS[method], "samples": int(ctx.learned_samples)}


def _learned(method: str) -> Callable[[float, int, CellContext], dict[str, Any]]:
    def run(mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
        from ocrl.benchmarks.studies.swingup.nmpc import run_learned_swingup

        cfg = learned_config(method, ctx)
        res = run_learned_swingup(mu=mu, seed=seed, duration=ctx.duration, **cfg)
        return {**_closed_loop_result(res), "learning": res["learning"]}

    run.__name__ = f"run_{method.replace('-', '_')}"
    return run


# --- RL ---------------------------------------------------------------------------------------


def _rl_module():
    """The study's RL module, imported when an RL cell runs (it loads torch and SB3)."""
    from ocrl.benchmarks.studies.swingup import rl

    return rl


def train_policy(seed: int, ctx: CellContext) -> str:
    """Train (or load from the cache) the policy at ``mu = 0`` for ``seed``; returns its folder."""
    if ctx.rl_steps is None:
        raise ValueError("the profile sets no RL budget (rl_steps)")
    rl = _rl_module()
    from ocrl.learning.callbacks import ProgressFile

    run_dir = rl.train_swingup(
        policy_dir(ctx, seed), mu=0.0, steps=int(ctx.rl_steps), seed=int(seed), algo=ctx.rl_algo,
        variant=ctx.rl_variant, schedule_steps=ctx.rl_schedule_steps, progress=False,
        callback=ProgressFile(progress_path(ctx, seed)),
    )
    return str(run_dir)


def progress_path(ctx: CellContext, seed: int) -> Path:
    """Where the training of ``seed`` reports its progress (read by the study's main process)."""
    return Path(ctx.out_dir) / "progress" / f"train_seed{seed}.json"


def _rl_result(res: dict[str, Any]) -> dict[str, Any]:
    violated = bool(res["violated"])
    return {
        "cost": float(res["cost"]),
        "oc_cost": float(res["oc_cost"]),
        "regret": float(res["regret"]),
        "violated": violated,
        "violation_samples": int(res.get("violation_samples", int(violated))),
        "failures": 0,
        "x": [list(map(float, r)) for r in res["x"]],
        "u": [list(map(float, r)) for r in res["u"]],
        "r2": {k: float(res["r2"][k]) for k in R2_KEYS},
    }


def _trained(seed: int, ctx: CellContext) -> str:
    """The policy folder of ``seed``; trains it if the training stage did not (normally it did)."""
    d = policy_dir(ctx, seed)
    return str(d) if (d / "run.json").exists() else train_policy(seed, ctx)


def _rl(mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
    rl = _rl_module()
    run_dir = _trained(seed, ctx)
    return _rl_result(rl.evaluate_swingup(run_dir, mu=mu, seed=ctx.eval_seed))


def _rl_adapt(mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
    rl = _rl_module()
    run_dir = _trained(seed, ctx)
    adapted = rl.adapt_swingup(
        run_dir, adapted_dir(ctx, seed, mu), mu=mu, fraction=ctx.adapt_fraction, seed=int(seed), progress=False
    )
    return _rl_result(rl.evaluate_swingup(adapted, mu=mu, seed=ctx.eval_seed))


#: name -> cell function ``fn(mu, seed, ctx) -> dict``.
REGISTRY: dict[str, Callable[[float, int, CellContext], dict[str, Any]]] = {
    "OC": _oc,
    **{m: _nmpc(m) for m in NMPC_CALLS},
    "RL": _rl,
    "RL-adapt": _rl_adapt,
    **{m: _learned(m) for m in LEARNED_CALLS},
}


def run_method(method: str, mu: float, seed: int, ctx: CellContext) -> dict[str, Any]:
    """Compute one cell; returns the :data:`RESULT_KEYS` (and maybe extras such as ``mu_hat_final``).

    Raises
    ------
    KeyError
        For a method name not in :data:`METHODS`.
    """
    out = REGISTRY[method](float(mu), int(seed), ctx)
    missing = [k for k in RESULT_KEYS if k not in out]
    if missing:
        raise RuntimeError(f"method {method} returned no {missing}")
    return out


def context_dict(ctx: CellContext) -> dict[str, Any]:
    """``ctx`` as a plain dict (for provenance)."""
    return asdict(ctx)
