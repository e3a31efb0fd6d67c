"""Estimate the spin centre of an object from the centroids of its scans.

The centroid of a scan is not the centre of mass: the surface is sampled, not the volume, and an
asymmetric object (an antenna, unequal panels) puts the surface centroid off the centre. But that
offset ``d`` is fixed in the body, so with the orientation ``R_t`` since the first scan each scan's
centroid is a linear measurement of the centre ``c`` and of ``d``:

.. math::

    s_t = c + R_t\\, d + \\text{noise}.

:class:`SpinCenterEstimator` solves this least-squares problem incrementally, with a ridge term
``lambda |d|^2`` that keeps ``c`` at the mean centroid until the object has turned enough to tell ``c``
from ``d``. The component of ``c`` along the spin axis is not observable (and does not matter: a
rotation about the axis is the same about any point on it).
"""

from __future__ import annotations

import numpy as np

from sb3_cher.tracking.so3 import validate_rotation, validate_vector


class SpinCenterEstimator:
    """Running least-squares estimate of the rotation centre from scan centroids and orientations.

    :param prior_weight: ridge weight ``lambda`` on the body offset ``d``, in "scans": how many scans
        of evidence it takes to move the estimate away from the mean centroid.
    """

    def __init__(self, prior_weight: float = 5.0) -> None:
        if not (np.isfinite(prior_weight) and prior_weight > 0):
            raise ValueError(f"prior_weight must be positive, got {prior_weight}")
        self.prior_weight = float(prior_weight)
        self.reset()

    def reset(self) -> None:
        """Forget every scan."""
        self._normal = np.zeros((6, 6))
        self._normal[3:, 3:] = self.prior_weight * np.eye(3)
        self._rhs = np.zeros(6)
        self.num_scans = 0

    def add(self, centroid: np.ndarray, orientation: np.ndarray) -> None:
        """Add one scan: its centroid (3,) and the object's rotation (3, 3) since the first scan."""
        s = validate_vector(centroid, "centroid")
        rot = validate_rotation(orientation, "orientation")
        design = np.hstack([np.eye(3), rot])  # s = [I R] [c; d]
        self._normal += design.T @ design
        self._rhs += design.T @ s
        self.num_scans += 1

    @property
    def center(self) -> np.ndarray:
        """Current estimate of the rotation centre (3,)."""
        if self.num_scans == 0:
            raise RuntimeError("SpinCenterEstimator.center needs at least one scan: call add() first")
        return np.linalg.solve(self._normal, self._rhs)[:3]

    @property
    def body_offset(self) -> np.ndarray:
        """Current estimate of the surface centroid's offset from the centre, in the first scan's frame."""
        if self.num_scans == 0:
            raise RuntimeError("SpinCenterEstimator.body_offset needs at least one scan: call add() first")
        return np.linalg.solve(self._normal, self._rhs)[3:]
