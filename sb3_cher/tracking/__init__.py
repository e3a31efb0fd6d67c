"""Target prediction and tracking of points on a spinning object (the paper's Section 7.2 and 8).

- :class:`TargetPredictor`: spin axis/rate estimation and per-point filtering, with the paper's
  EKF (Eqs. 18-21) or a rotation-model Kalman filter, predicting any number of steps ahead.
- :class:`SpinFilter`: Kalman filter on the angular velocity (linear in ``log R``).
- :class:`SpinCenterEstimator`: the spin centre from scan centroids and orientations.
- :class:`SpinningObject`: ground-truth kinematics of a spinning box and its point clouds.
- :mod:`sb3_cher.tracking.bounds`: Theorem 1 (Eq. 22).
"""

from sb3_cher.tracking.bounds import (
    convergence_time_bound,
    measured_convergence_time,
    prediction_error_bound,
    tracking_error_bound,
)
from sb3_cher.tracking.center import SpinCenterEstimator
from sb3_cher.tracking.predictor import PREDICTION_METHODS, TargetPredictor
from sb3_cher.tracking.so3 import axis_angle, validate_rotation
from sb3_cher.tracking.spin_filter import SpinFilter
from sb3_cher.tracking.spinning_object import PAPER_SPIN_SPEEDS, PAPER_TARGET_RADIUS, SpinningObject

__all__ = [
    "PAPER_SPIN_SPEEDS",
    "PAPER_TARGET_RADIUS",
    "PREDICTION_METHODS",
    "SpinCenterEstimator",
    "SpinFilter",
    "SpinningObject",
    "TargetPredictor",
    "axis_angle",
    "convergence_time_bound",
    "measured_convergence_time",
    "prediction_error_bound",
    "tracking_error_bound",
    "validate_rotation",
]
