"""Exploration noises as Stable-Baselines3 ``ActionNoise`` objects.

:class:`AR1ActionNoise` is the thesis's "Ornstein-Uhlenbeck" exploration of Ch. 4
(``du_{k+1} = rho du_k + N(0, sigma)``, rho = 0.5): a first-order autoregressive process in
discrete time, whose stationary standard deviation is ``sigma / sqrt(1 - rho^2)`` and whose
lag-``j`` autocorrelation is ``rho^j``. (SB3's ``OrnsteinUhlenbeckActionNoise`` is the
continuous-time process with ``theta`` and ``dt``; the two coincide for ``rho = 1 - theta dt``
up to the noise scaling, which is why the thesis's form is kept literally here.)
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.noise import ActionNoise

__all__ = ["AR1ActionNoise"]


class AR1ActionNoise(ActionNoise):
    """``du_{k+1} = rho du_k + N(0, sigma^2)`` per action dimension, reset to 0 at episode starts.

    Parameters
    ----------
    sigma : float or array_like
        Standard deviation of the innovation (action units), >= 0.
    size : int
        Action dimension.
    rho : float
        Memory in [0, 1) (thesis: 0.5).
    seed : int, optional
        Seed of the noise's own generator.
    """

    def __init__(self, sigma, size: int, rho: float = 0.5, seed: int | None = None) -> None:
        super().__init__()
        self.sigma = np.broadcast_to(np.asarray(sigma, float), (int(size),)).copy()
        if not np.all(np.isfinite(self.sigma)) or np.any(self.sigma < 0):
            raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
        if not (np.isfinite(rho) and 0.0 <= rho < 1.0):
            raise ValueError(f"rho must be in [0, 1), got {rho!r}")
        self.rho = float(rho)
        self._rng = np.random.default_rng(seed)
        self.reset()

    def __call__(self) -> np.ndarray:
        self._du = self.rho * self._du + self._rng.normal(0.0, 1.0, self.sigma.shape) * self.sigma
        return self._du.astype(np.float32)

    def reset(self, indices=None) -> None:
        self._du = np.zeros_like(self.sigma)

    def __repr__(self) -> str:
        return f"AR1ActionNoise(sigma={self.sigma.tolist()}, rho={self.rho})"
