"""State and parameter estimation: moving horizon estimation, EKF/UKF baselines, adaptive control."""

from .adaptive import AdaptiveController
from .kalman import ExtendedKalmanEstimator, UnscentedKalmanEstimator
from .mhe import MHEResult, MHETrajectory, MovingHorizonEstimator

__all__ = [
    "MovingHorizonEstimator",
    "MHEResult",
    "MHETrajectory",
    "ExtendedKalmanEstimator",
    "UnscentedKalmanEstimator",
    "AdaptiveController",
]
