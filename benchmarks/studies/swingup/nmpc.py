"""NMPC closed loops of the swing-up study: the thesis's iNMPC and RTI controllers, frozen or
adaptive (MHE, EKF, UKF), on a plant whose friction differs from the controller's model."""

from __future__ import annotations

import warnings

import numpy as np

from ocrl import models
from ocrl.ocp.problems.swingup import SWINGUP, solve_swingup, swingup_ocp

__all__ = ["nmpc_controller", "run_nmpc_swingup"]


def nmpc_controller(kind: str, model_mu: float = 0.0, qp: str = "auto", horizon: float | None = None):
    """The thesis's NMPC controllers on the swing-up: ``"inmpc"`` (IPOPT to convergence every
    sample, horizon 5 s) or ``"rti"`` (real-time iteration, horizon 3 s = 60 intervals)."""
    if kind == "inmpc":
        from ocrl.ocp.nmpc import IdealNMPC

        return IdealNMPC(swingup_ocp(model_mu, horizon=horizon or SWINGUP.horizon))
    if kind == "rti":
        from ocrl.ocp.rti import RealTimeIteration

        return RealTimeIteration(swingup_ocp(model_mu, horizon=horizon or 3.0), qp=qp)
    raise ValueError(f"unknown controller {kind!r}; choose 'inmpc' or 'rti'")


def run_nmpc_swingup(
    controller: str = "rti",
    mu: float = 0.0,
    model_mu: float = 0.0,
    qp: str = "auto",
    duration: float = 5.0,
    noise: float = 0.0,
    seed: int = 0,
    horizon: float | None = None,
    estimator: str | None = None,
    mhe_mode: str = "ideal",
) -> dict:
    """Closed loop of an NMPC controller on the cart-pendulum plant with friction ``mu``.

    The controller's model has friction ``model_mu`` (default 0: the frozen ideal model of the
    thesis). With ``estimator="mhe"``, ``"ekf"`` or ``"ukf"`` the controller is adaptive (the thesis's
    *-adapt): the estimate of ``mu`` (starting from ``model_mu``) is handed to it every sample,
    and the result adds ``mu_hat`` (per sample) and ``estimator_ms`` {median, p95, max}.
    ``mhe_mode`` is the MHE's mode: ``"ideal"`` (solved to convergence) or ``"rti"`` (one
    Gauss-Newton step per sample, the real-time pairing for ``controller="rti"``).
    Returns the closed-loop record (``ClosedLoopResult.to_dict()``) plus ``regret``
    against OC re-solved with the true ``mu``, ``r2`` (per component, vs the OC trajectory, over
    the common horizon) and the OC cost.
    """
    from ocrl.ocp.closed_loop import r_squared, simulate_closed_loop

    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive number, got {duration!r}")
    if not np.isfinite(mu) or mu < 0 or not np.isfinite(model_mu) or model_mu < 0:
        raise ValueError(f"friction values must be finite and >= 0, got mu={mu!r}, model_mu={model_mu!r}")
    task = SWINGUP
    system = models.get_system("cart_pendulum")
    ctrl = nmpc_controller(controller, model_mu, qp, horizon)
    if estimator is not None:
        from ocrl.estimation.adaptive import AdaptiveController
        from ocrl.estimation.kalman import ExtendedKalmanEstimator, UnscentedKalmanEstimator
        from ocrl.estimation.mhe import MovingHorizonEstimator

        std = max(noise, 1e-3)
        if estimator == "mhe":
            # the thesis's MHE: plain least squares on every sample, no gate, no Huber loss, no
            # limit on the step, the arrival cost's mean the window's smoothed estimate (the
            # library's default is the filtered one, consistent with its covariance). The library's
            # gate rejects one consistent sample in a thousand (gate_probability 0.999; measured
            # NIS mean 4.0 on 4 entries, max 17.5 against the gate's 18.5 in one noisy run), which
            # would change recorded results that were computed without it; said here, not in the
            # cell's key, which stays as recorded.
            est = MovingHorizonEstimator(
                system,
                task.dt,
                horizon=20,
                estimate=("mu",),
                substeps=2,
                meas_std=std,
                prior_param_std=1.0,
                p_init=[model_mu],
                mode=mhe_mode,
                gate=False,
                loss="l2",
                param_rate_max=None,
                arrival_update="smoothed",
            )
        elif estimator in ("ekf", "ukf"):
            cls = ExtendedKalmanEstimator if estimator == "ekf" else UnscentedKalmanEstimator
            est = cls(system, task.dt, estimate=("mu",), substeps=2, meas_std=std, param_std=3e-3, p_init=[model_mu])
        else:
            raise ValueError(f"unknown estimator {estimator!r}; choose 'mhe', 'ekf' or 'ukf'")
        with warnings.catch_warnings():
            # the study's estimators keep their 2 RK4 substeps on purpose (its recorded results were
            # computed so); a user's own AdaptiveController is still warned about the mismatch
            warnings.filterwarnings("ignore", message="the estimator integrates with RK4 steps")
            ctrl = AdaptiveController(ctrl, est)
    res = simulate_closed_loop(
        system,
        ctrl,
        task.x0,
        duration,
        task.dt,
        p_true=[mu],
        cost=task.cost,
        gamma=task.gamma,
        noise_std=noise,
        seed=seed,
    )
    out = res.to_dict()
    # the contract lists both phases; ideal NMPC has no preparation phase (all work is feedback)
    out["timing"].setdefault("preparation_ms", {"median": 0.0, "p95": 0.0, "max": 0.0})
    oc = solve_swingup(mu, horizon=duration if abs(duration / task.dt - round(duration / task.dt)) < 1e-9 else None)
    k = min(len(oc.u), len(res.u))
    xr = np.asarray(res.x)[: k + 1]
    ur = np.asarray(res.u)[:k]
    r2x = r_squared(xr, oc.x[: k + 1])
    r2u = r_squared(ur, oc.u[:k])
    out.update(
        {
            "controller": controller,
            "qp": qp if controller == "rti" else None,
            "mu": mu,
            "model_mu": model_mu,
            "oc_cost": oc.cost,
            "regret": out["cost"] - oc.cost,
            "r2": dict(
                zip(
                    ["s", "phi", "sd", "phid", "F"],
                    [*np.atleast_1d(r2x).tolist(), *np.atleast_1d(r2u).tolist()],
                    strict=True,
                )
            ),
            "init_time_s": getattr(ctrl, "init_time_s", None),
            "estimator": estimator,
            "mhe_mode": mhe_mode if estimator == "mhe" else None,
        }
    )
    if estimator is not None:
        out["mu_hat"] = [st["p_hat"][0] for st in res.stats]
        out["estimator_ms"] = out["timing"].get("estimator_ms")
    return out
