"""Task definitions: the problems of the thesis as data."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cost import QuadraticCost

__all__ = ["SwingUpTask", "SWINGUP"]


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
