"""State and parameter estimation: moving horizon estimation, EKF/UKF baselines, adaptive control."""

from ocrl.estimation.adaptive import AdaptiveController
from ocrl.estimation.kalman import ExtendedKalmanEstimator, UnscentedKalmanEstimator
from ocrl.estimation.mhe import MHEResult, MHETrajectory, MovingHorizonEstimator

__all__ = [
    "MovingHorizonEstimator",
    "MHEResult",
    "MHETrajectory",
    "ExtendedKalmanEstimator",
    "UnscentedKalmanEstimator",
    "AdaptiveController",
]
