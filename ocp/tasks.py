"""Task definitions: the problems of the thesis as data."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocrl.ocp.cost import QuadraticCost

__all__ = ["SwingUpTask", "SWINGUP", "LeoSquatTask", "LEO_SQUAT"]


@dataclass(frozen=True)
class SwingUpTask:
    """The cart-pendulum swing-up of Ch. 3.4 / Table 3.1 (weights as the released code, SPEC.md)."""

    x0: np.ndarray = field(default_factory=lambda: np.array([0.0, np.pi, 0.0, 0.0]))
    W: np.ndarray = field(default_factory=lambda: np.diag([2.0, 1.0, 0.2, 0.5]))
    V: np.ndarray = field(default_factory=lambda: np.array([[0.0005]]))
    gamma: float = 0.99
    horizon: float = 5.0
    dt: float = 0.05
    s_max: float = 2.4
    f_max: float = 150.0

    @property
    def cost(self) -> QuadraticCost:
        return QuadraticCost(self.W, self.V)

    @property
    def n_intervals(self) -> int:
        return int(round(self.horizon / self.dt))


#: The SPEC task with its default numbers.
SWINGUP = SwingUpTask()


@dataclass(frozen=True)
class LeoSquatTask:
    """Leo's squatting task of Ch. 4.5 (SPEC.md): reach the upper and lower setpoints in turn.

    The NMPC stage cost (Ch. 4.5.2) is the least-squares ``L = |r|^2`` of the residuals ``r = (
    w_height (height - h_bar), w_com (x_c - x_c0), w_pose (pose - pose_ref), w_vel phid_legs)``
    with ``height`` the root point's height,
    ``x_c`` the horizontal centre of mass, ``pose = ankle + knee + hip`` (the torso pitch) and
    ``phid_legs`` the rates of ankle, knee and hip. The objective is its plain sum over the
    1 s horizon ((4.2a): a Lagrange term, no discount, no terminal cost). The setpoint
    switches when the root point is within ``switch_tol`` of it.

    The weights multiply the residuals, not their squares. The thesis prints ``L = 0.05 (height -
    h_bar)^2 + ...``, but the authors' released NMPC (MUSCOD least squares, ikoryakovskiy/grl,
    ``nmpc_leo_squat_*``) and RL reward (``rbdl_leo_squatting_task.cpp``) square weighted
    residuals, ``(50 (height - h_bar))^2 + (100 (x_c - x_c0))^2 + (50 (pose - 0.3))^2 + (3
    phid)^2``: the thesis's numbers divided by 1000, which gives the same optimum. Read as
    weights of squares instead, the rate penalty is 17x stronger relative to the height error and
    the NMPC creeps (measured: 0.006 m/s, one setpoint in ~12 s instead of ~2.5 s).

    ``com_ref`` (``x_c0``) ``None`` is the middle of the foot, between heel and toe, as in the
    authors' code (``support_center``). Joint rates are bounded by ``v_max`` in the NMPC (the
    authors' MUSCOD problem: 10 rad/s; not in the thesis).
    """

    setpoints: tuple[float, float] = (0.28, 0.35)
    switch_tol: float = 0.01
    w_height: float = 0.05
    w_com: float = 0.10
    w_pose: float = 0.05
    pose_ref: float = 0.3
    w_vel: float = 0.003
    com_ref: float | None = None
    horizon: float = 1.0
    dt: float = 1.0 / 30.0
    episode: float = 15.0
    u_max: float = 10.0
    fall_angle: float = 1.0  # rad (57.3 deg) of torso pitch
    v_max: float = 10.0

    def __post_init__(self) -> None:
        lo, hi = self.setpoints
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"setpoints must be two heights 0 < lower < upper, got {self.setpoints!r}")
        for name in ("switch_tol", "horizon", "dt", "episode", "u_max", "fall_angle", "v_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")

    @property
    def n_intervals(self) -> int:
        return int(round(self.horizon / self.dt))

    @property
    def n_steps(self) -> int:
        return int(round(self.episode / self.dt))


#: Leo's squat with the thesis's numbers.
LEO_SQUAT = LeoSquatTask()
