"""Target prediction and tracking of points on a spinning object (the paper's Section 7.2 and 8).

- :class:`TargetTracker`: the whole chain, scan in and predicted targets out (pose estimator,
  keyframes, spin centre, predictor, gate); :class:`GroundTruthEstimator` is the simulator's truth
  behind the estimator interface. The episode runner and its metrics are in
  :mod:`sb3_cher.tracking.runner`.
- :class:`TargetPredictor`: spin axis/rate estimation and per-point filtering, with the paper's
  EKF (Eqs. 18-21) or a rotation-model Kalman filter, predicting any number of steps ahead, with an
  innovation gate and a consensus of the first estimates.
- :class:`SpinFilter`: Kalman filter on the angular velocity (linear in ``log R``).
- :class:`TransformCenterEstimator`: the spin centre from rigid transforms between scans;
  :class:`SpinCenterEstimator`: from scan centroids and orientations (whole-surface scans only).
- :class:`SpinningObject`: ground-truth kinematics of a spinning box and its point clouds.
- :mod:`sb3_cher.tracking.bounds`: Theorem 1 (Eq. 22).
"""

from sb3_cher.common.so3 import axis_angle, validate_rotation
from sb3_cher.tracking.bounds import (
    convergence_time_bound,
    measured_convergence_time,
    prediction_error_bound,
    tracking_error_bound,
)
from sb3_cher.tracking.center import SpinCenterEstimator, TransformCenterEstimator
from sb3_cher.tracking.predictor import PREDICTION_METHODS, TargetPredictor, UpdateOutcome
from sb3_cher.tracking.spin_filter import SpinFilter
from sb3_cher.tracking.spinning_object import PAPER_SPIN_SPEEDS, PAPER_TARGET_RADIUS, SpinningObject
from sb3_cher.tracking.tracker import GroundTruthEstimator, RegistrationEstimate, TargetTracker, TrackerStep

__all__ = [
    "PAPER_SPIN_SPEEDS",
    "PAPER_TARGET_RADIUS",
    "PREDICTION_METHODS",
    "GroundTruthEstimator",
    "RegistrationEstimate",
    "SpinCenterEstimator",
    "SpinFilter",
    "SpinningObject",
    "TargetPredictor",
    "TargetTracker",
    "TrackerStep",
    "TransformCenterEstimator",
    "UpdateOutcome",
    "axis_angle",
    "convergence_time_bound",
    "measured_convergence_time",
    "prediction_error_bound",
    "tracking_error_bound",
    "validate_rotation",
]
