"""State and parameter estimation: moving horizon estimation (Kalman-filter baselines to come)."""

from .mhe import MHEResult, MovingHorizonEstimator

__all__ = ["MovingHorizonEstimator", "MHEResult"]
