"""Learning the CAL / MPML compensators (and the plain-RL baseline) on Leo's squat (Ch. 4.5).

* :func:`compensator_config` - the :class:`~ocrl.learning.sb3.RLConfig` (TD3, the deterministic
  policy gradient family of the thesis's learner, with its autoregressive exploration noise);
* :func:`train_compensator` - train and save a run;
* :func:`evaluate_compensator` - one deterministic 15 s squat episode of the compensated NMPC
  (:class:`ocrl.learning.compensators.CompensatedController`) with the Ch. 4.5.4 measures, and the
  RMSE of its joint angles against NMPC on the ideal plant from the same start.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ocrl.learning.compensators import COMPENSATION_MODES, CompensatedController
from ocrl.learning.sb3 import RLConfig, load, load_config, train

__all__ = [
    "SQUAT_ENV",
    "REWARD_SCALES",
    "FALL_REWARD",
    "SPLIT_AT_SWITCH",
    "MODE_DEFAULTS",
    "TRAIN_STEPS",
    "compensator_config",
    "train_compensator",
    "evaluate_compensator",
]

SQUAT_ENV = "ocrl/LeoSquatCompensation-v0"
#: Learner reward scales: per-step rewards of order 0.1 on the Coulomb plant with no compensation
#: (measured: MPML mismatch ~8e-3 rad per step; CAL's stage cost ~2e-6 near the stalled setpoint).
REWARD_SCALES = {"mpml": 10.0, "cal": 5e4, "rl": 5e4}
#: Volts of a full RL action: the Coulomb friction is 0.2 N m, i.e. 0.34 V of a leg joint's two
#: motors (0.585 N m/V) or 0.68 V of the shoulder's one; 2 V leaves room (thesis: |u_RL| <= 10 V,
#: plain RL needs the full range).
U_RL_MAX = {"mpml": 2.0, "cal": 2.0, "rl": 10.0}
#: Discount of the thesis's learner (Ch. 4.5.3).
GAMMA = 0.97
#: Per-mode defaults of the learner. CAL: the thesis's gamma = 0.99 variant with 5-step TD returns
#: and a larger exploration innovation; with 1-step TD3 (gamma 0.97 or 0.99, sigma 0.05-0.2) CAL
#: plateaued at 0-0.25 squats on the Coulomb plant within 30k steps, with these it met the issue's
#: criterion at 70k and 90k steps (2.5 squats at 80k; the study's README). MPML and plain RL: gamma 0.97, 1-step.
MODE_DEFAULTS: dict[str, dict[str, Any]] = {
    "mpml": {"gamma": GAMMA, "sigma": 0.05},
    "cal": {"gamma": 0.99, "n_steps": 5, "sigma": 0.2},
    "rl": {"gamma": GAMMA, "sigma": 0.05},
}
#: Training steps of ``ocrl squat`` by default (MPML meets the criterion at 5k, CAL at 70k).
TRAIN_STEPS = {"mpml": 50_000, "cal": 90_000, "rl": 50_000}
#: Reward of a fall (before the scale) for plain RL only: the thesis uses none with NMPC
#: underneath; without it a falling robot ends its costs. -0.1 is about a fallen robot's stage
#: cost (2.6e-3) for 1 / (1 - gamma) = 33 steps.
FALL_REWARD = {"mpml": 0.0, "cal": 0.0, "rl": -0.1}
#: One learner episode per reach for the ``-L`` rewards (see ``LeoSquatCompensationEnv``).
SPLIT_AT_SWITCH = {"mpml": False, "cal": True, "rl": True}


def compensator_config(
    mode: str = "mpml",
    plant: str = "coulomb",
    steps: int = 50_000,
    seed: int = 0,
    sigma: float | None = None,
    algo: str = "td3",
    u_rl_max: float | None = None,
    **hyper,
) -> RLConfig:
    """The RL configuration of a compensator.

    Parameters
    ----------
    mode : {"mpml", "cal", "rl"}
    plant : {"ideal", "coulomb"}
        The plant RL learns on.
    steps : int
        Environment steps (thesis: 10^6; issue target <= 2 * 10^5).
    sigma : float, optional
        Innovation of the exploration noise ``du' = 0.5 du + N(0, sigma)`` in action units
        (1 = ``u_rl_max`` volts); default ``MODE_DEFAULTS[mode]["sigma"]``.
    u_rl_max : float, optional
        Volts of a full action (default ``U_RL_MAX[mode]``).
    hyper : dict
        Overrides of the algorithm's hyper-parameters (over ``MODE_DEFAULTS[mode]``'s gamma and
        n_steps).
    """
    if mode not in COMPENSATION_MODES:
        raise ValueError(f"mode must be one of {COMPENSATION_MODES}, got {mode!r}")
    defaults = {k: v for k, v in MODE_DEFAULTS[mode].items() if k != "sigma"}
    sigma = MODE_DEFAULTS[mode]["sigma"] if sigma is None else sigma
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be a number >= 0, got {sigma!r}")
    base: dict[str, Any] = {**defaults, "learning_starts": 1000, "policy_kwargs": {"net_arch": [64, 64]}}
    if algo in ("td3", "ddpg"):
        base["ar1_noise"] = {"sigma": float(sigma), "rho": 0.5}
        base["action_noise_std"] = None
    return RLConfig(
        env=SQUAT_ENV,
        env_kwargs={
            "mode": mode,
            "plant": plant,
            "u_rl_max": float(U_RL_MAX[mode] if u_rl_max is None else u_rl_max),
            "fall_reward": FALL_REWARD[mode],
            "split_at_switch": SPLIT_AT_SWITCH[mode],
        },
        algo=algo,
        steps=int(steps),
        seed=int(seed),
        hyperparams={**base, **hyper},
        reward_scale=REWARD_SCALES[mode],
    )


def train_compensator(
    out: str | Path,
    progress: bool = False,
    callback=None,
    monitor=None,
    overwrite: bool = False,
    **kwargs,
) -> dict[str, Any]:
    """Train :func:`compensator_config` (``kwargs``) into ``out`` (cached like :func:`ocrl.learning.sb3.train`).

    The falls and constraint violations met while learning (:class:`ocrl.learning.callbacks.SafetyMonitor`,
    the thesis's Fig. 4.4 counts) are written to ``out/safety.json`` and returned with the model:
    ``{"model", "config", "safety", "cached"}`` (``safety`` is ``None`` for a cached run trained
    without this function). ``monitor`` is the :class:`~ocrl.learning.callbacks.SafetyMonitor` to count
    with (e.g. one a periodic assessment reads while training); ``overwrite`` retrains a finished run.
    """
    from ocrl.io import write_json
    from ocrl.learning.callbacks import SafetyMonitor

    out = Path(out)
    cfg = compensator_config(**kwargs)
    cached = (out / "run.json").exists() and not overwrite
    monitor = monitor if monitor is not None else SafetyMonitor()
    extra = list(callback) if isinstance(callback, (list, tuple)) else [] if callback is None else [callback]
    model = train(cfg, out, progress=progress, callback=[monitor, *extra], overwrite=overwrite)
    safety_file = out / "safety.json"
    if not cached:
        write_json(safety_file, {**monitor.summary(), "history": [list(h) for h in monitor.history]})
    safety = json.loads(safety_file.read_text()) if safety_file.exists() else None
    return {"model": model, "config": cfg, "safety": safety, "cached": cached}


def evaluate_compensator(
    run: str | Path | None = None,
    *,
    model=None,
    mode: str | None = None,
    plant: str = "coulomb",
    start: str = "lower",
    duration: float | None = None,
    rmse: bool = True,
    u_rl_max: float | None = None,
    temperature: float | None = None,
) -> dict[str, Any]:
    """One deterministic squat episode of the NMPC compensated by a trained policy.

    Give a run directory ``run`` (its mode and scale are read from its configuration) or a
    ``model`` with ``mode``. Returns :meth:`~.episode.SquatResult.summary` plus ``rmse`` (against
    NMPC on the ideal plant from the same start; ``rmse=False`` skips that second episode) and
    the result itself under ``"result"``. ``u_rl_max`` (with ``model``) is the volts of a full
    action it was trained with (default ``U_RL_MAX[mode]``). ``temperature``: the motors' at the
    start (degC), for plants with ``+thermal``.
    """
    from ocrl.benchmarks.studies.squat.episode import run_squat, squat_rmse
    from ocrl.learning.envs.leo_squat import SquatEpisode, episode_observation
    from ocrl.ocp.problems.squat import squat_nmpc, squat_system

    if run is not None:
        cfg = load_config(run)
        model = load(run)
        mode = cfg.env_kwargs["mode"]
        u_rl_max = cfg.env_kwargs["u_rl_max"]
    else:
        if model is None or mode is None:
            raise ValueError("give a run directory, or a model and its mode")
        u_rl_max = U_RL_MAX[mode] if u_rl_max is None else u_rl_max
    system = squat_system()
    nominal = None if mode == "rl" else squat_nmpc(system=system)
    episode = SquatEpisode(system, plant)
    ctrl = CompensatedController(
        nominal, model, mode=mode, u_rl_max=u_rl_max, observation=lambda x: episode_observation(episode, x),
        nu=system.nu, u_max=episode.task.u_max,
    )
    res = run_squat(ctrl, episode=episode, start=start, duration=duration, temperature=temperature)
    out = {**res.summary(), "result": res}
    if rmse:
        ref = run_squat(squat_nmpc(system=system), "ideal", system=system, start=start, duration=duration)
        out["rmse"] = squat_rmse(res, ref)
    return out
