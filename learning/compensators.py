"""RL compensators beside a nominal controller (thesis Ch. 4): CAL and MPML.

RL never replaces the controller here: it learns a compensating control ``u_RL`` that is added
to the nominal controller's ``u_hat`` (any controller of the protocol, e.g. the squat's RTI
NMPC), ``u = clip(u_hat + u_RL, +-u_max)``. The two ways of rewarding it:

* **CAL** (Compensatory Action Learning): ``r = -L(x', u)``, the nominal controller's own stage
  cost: RL improves what the NMPC optimises, on the real plant;
* **MPML** (Model-Plant Mismatch Learning): ``r = -||phi' - phi_hat'||_2`` with
  ``phi_hat'`` the nominal model's one-step prediction from ``(x, u_hat)``: RL makes the real
  plant behave like the model under the nominal control, so the NMPC's predictions come true.

:class:`CompensatedController` is the controller (for closed loops and benchmarks);
:class:`ocrl.learning.envs.leo_squat.LeoSquatCompensationEnv` (``ocrl/LeoSquatCompensation-v0``)
is the gymnasium environment an SB3 algorithm learns ``u_RL`` in (plant + nominal NMPC + task);
``mode="rl"`` drops the nominal controller (``u = u_RL``): the plain-RL baseline.
"""

from __future__ import annotations

import time

import numpy as np

from ocrl.ocp.controller import ControllerBase, check_controller

__all__ = ["CompensatedController", "COMPENSATION_MODES"]

COMPENSATION_MODES = ("cal", "mpml", "rl")


def _policy_action(policy, obs) -> np.ndarray:
    if hasattr(policy, "predict"):
        a, _ = policy.predict(obs, deterministic=True)
    else:
        a = policy(obs)
    return np.asarray(a, float).reshape(-1)


class CompensatedController(ControllerBase):
    """``u = clip(nominal(x) + u_rl_max * policy(obs(x)), u_min, u_max)``.

    Parameters
    ----------
    nominal : Controller
        The nominal controller (any of the protocol: RTI, iNMPC, LQR...); ``None`` for plain RL.
    policy : SB3 model or callable
        ``predict(obs, deterministic=True)`` or ``obs -> action`` with actions in ``[-1, 1]``.
    mode : {"cal", "mpml", "rl"}
        How the policy was rewarded (recorded in the stats; the control law is the same).
    u_max, u_min : float or array_like, optional
        Bounds of the total control (default: the nominal controller's ``u_min`` / ``u_max``;
        a scalar ``u_max`` alone means ``+-u_max``). Needed with ``nominal=None``.
    u_rl_max : float or array_like, optional
        Scale of the compensation (action 1 = ``u_rl_max``; default: half the bounds' range).
    observation : callable, optional
        ``x -> obs`` of the policy (default: the state itself).
    nu : int, optional
        Number of controls (default: the nominal controller's).
    """

    def __init__(
        self,
        nominal,
        policy,
        mode: str = "mpml",
        u_max=None,
        u_rl_max=None,
        observation=None,
        nu: int | None = None,
        u_min=None,
    ) -> None:
        if mode not in COMPENSATION_MODES:
            raise ValueError(f"mode must be one of {COMPENSATION_MODES}, got {mode!r}")
        if (nominal is None) != (mode == "rl"):
            raise ValueError('mode="rl" is the policy alone (nominal=None); "cal" and "mpml" need a nominal controller')
        if nominal is not None:
            check_controller(nominal)
        nu = int(getattr(nominal, "nu", 0) or 0) if nu is None else int(nu)
        if nu < 1:
            raise ValueError("say how many controls there are (nu=...): the nominal controller does not")
        if u_max is None:
            u_max = getattr(nominal, "u_max", None)
            u_min = getattr(nominal, "u_min", None) if u_min is None else u_min
        if u_max is None:
            raise ValueError("give the control bounds (u_max=..., u_min=...): there is no nominal controller to take "
                             "them from")
        hi = np.broadcast_to(np.asarray(u_max, float), (nu,)).copy()
        lo = -hi if u_min is None else np.broadcast_to(np.asarray(u_min, float), (nu,)).copy()
        if u_rl_max is None:
            u_rl_max = 0.5 * (hi - lo)
        scale = np.broadcast_to(np.asarray(u_rl_max, float), (nu,)).copy()
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"the compensation's scale u_rl_max must be finite and > 0 (infinite control bounds need "
                             f"it given), got {scale}")
        super().__init__(nu, None, lo, hi)
        self.nominal, self.policy, self.mode = nominal, policy, mode
        self.u_rl_max = scale
        self.observation = observation if observation is not None else (lambda x: np.asarray(x, float))

    def _reset(self, x0) -> None:
        if self.nominal is not None:
            self.nominal.reset(x0)

    @property
    def ocp(self):
        """The nominal controller's problem (its bounds are what the closed loop checks), or None."""
        return getattr(self.nominal, "ocp", None)

    def predicted_state(self) -> np.ndarray | None:
        """The nominal controller's prediction of the current state (for missing measurement entries)."""
        pred = getattr(self.nominal, "predicted_state", None)
        return pred() if callable(pred) else None

    def _compute(self, x: np.ndarray, t: float) -> np.ndarray:
        u_hat = np.zeros(self.nu) if self.nominal is None else np.asarray(self.nominal(x, t), float)
        nominal_stats = {} if self.nominal is None else dict(self.nominal.stats)
        t0, c0 = time.perf_counter(), time.process_time()
        a = _policy_action(self.policy, self.observation(x))
        policy_ms, policy_cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)
        if a.shape != (self.nu,) or not np.all(np.isfinite(a)):
            raise ValueError(f"policy action must be {self.nu} finite numbers, got {a!r}")
        u_rl = self.u_rl_max * np.clip(a, -1.0, 1.0)
        ok = bool(nominal_stats.get("success", True))
        extra = {k: v for k, v in nominal_stats.items()
                 if k not in ("status", "success", "iterations", "measurement") and not k.endswith("_ms")}
        extra.update(mode=self.mode, u_nominal=u_hat.tolist(), u_rl=u_rl.tolist(), policy_ms=policy_ms)
        self.set_status(
            nominal_stats.get("status", "policy") if self.nominal is not None else "policy",
            ok,
            int(nominal_stats.get("iterations", 0)),
            **extra,
        )
        if self.nominal is not None:
            # the loop's phases: the nominal feedback and the policy, then the nominal preparation
            self.set_phase_times(
                feedback_ms=float(nominal_stats.get("feedback_ms", 0.0)) + policy_ms,
                feedback_cpu_ms=float(nominal_stats.get("feedback_cpu_ms", 0.0)) + policy_cpu,
                preparation_ms=float(nominal_stats.get("preparation_ms", 0.0)),
                preparation_cpu_ms=float(nominal_stats.get("preparation_cpu_ms", 0.0)),
            )
        return self.clip(u_hat + u_rl)
