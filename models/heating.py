"""Motor heating: winding temperatures from copper losses, and a friction that grows with them.

A plant-side effect (the controller's model does not know it), like :class:`~ocrl.models.PlantOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MotorHeating"]


@dataclass(frozen=True)
class MotorHeating:
    """Leg-motor temperatures and a Coulomb friction that grows with them.

    The thesis names the effect (on the real Leo the gearbox friction depends on the motor
    temperature, and NMPC fails at 38 degC, Ch. 4.5.1 and 4.6) but gives no model: this first-
    order one and every number in it are assumptions, of the order of small DC motors' data
    sheets. Each leg joint's motors (alike in both legs) heat by their copper losses
    ``P = i^2 R``, ``i = (U - K_tau K_G phid) / R`` and cool to ambient through one thermal
    resistance, ``C dT/dt = P - (T - T_amb) / R_th`` (solved exactly over a sample, ``P`` held);
    the joint's Coulomb amplitude is ``c (1 + alpha (T - t_ref))`` (not below 0), rounded to
    1e-3 N m (the plant's right-hand side is cached per friction value).

    Parameters
    ----------
    t_ambient : float
        Ambient temperature (degC).
    t_start : float, optional
        Motor temperature at the first reset (default ``t_ambient``); later resets keep it.
    r_th : float
        Winding-to-ambient thermal resistance (K/W).
    tau_th : float
        Thermal time constant ``R_th C`` (s).
    alpha : float
        Relative friction change per kelvin.
    t_ref : float
        Temperature at which the friction is the plant's nominal one.
    """

    t_ambient: float = 25.0
    t_start: float | None = None
    r_th: float = 15.0
    tau_th: float = 300.0
    alpha: float = 0.01
    t_ref: float = 25.0

    def __post_init__(self) -> None:
        for name in ("t_ambient", "r_th", "tau_th", "alpha", "t_ref"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"MotorHeating.{name} must be finite")
        if self.r_th <= 0 or self.tau_th <= 0:
            raise ValueError(f"r_th and tau_th must be positive, got {self.r_th}, {self.tau_th}")

    def friction(self, base, temperature) -> np.ndarray:
        """Coulomb amplitudes at ``temperature`` from the nominal ``base`` ones."""
        c = np.asarray(base, float) * np.maximum(0.0, 1.0 + self.alpha * (np.asarray(temperature) - self.t_ref))
        return np.round(c, 3)

    def update(self, temperature, power, dt: float) -> np.ndarray:
        """Temperatures after ``dt`` with the copper losses ``power`` (W per motor) held."""
        t_eq = self.t_ambient + np.asarray(power, float) * self.r_th
        return t_eq + (np.asarray(temperature, float) - t_eq) * np.exp(-dt / self.tau_th)
