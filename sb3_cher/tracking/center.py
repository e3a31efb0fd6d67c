"""Estimate the spin centre of an object: from rigid transforms between scans, or from scan centroids.

:class:`TransformCenterEstimator` (what :class:`~sb3_cher.tracking.TargetTracker` uses) takes the
rigid transforms ``b = R a + t`` a registration finds between two scans of an object turning about a
fixed centre ``c``: then ``b - c = R (a - c)``, so ``t = (I - R) c``, a linear measurement of ``c``
whatever part of the object each scan saw. Its component along the spin axis is not observable
(``I - R`` has the axis in its null space) and does not matter.

A registration does not pin its translation down equally in every direction: a view dominated by one
face (a plate seen face-on) fixes the translation along the face's normal and hardly at all along the
face, where ICP keeps what it started from. The tracker starts ICP's translation from the current centre
estimate, so in those directions the measured translation echoes the estimate back and a wrong first
centre (the first scan's centroid, off the centre by the shift of the visible part) confirms itself
(measured on one episode of the tracking experiment: the registrations' error regressed on their start's
error with slope 0.63). :meth:`TransformCenterEstimator.add` weights each measurement with the
registration's point-to-plane information about its translation
(:func:`sb3_cher.perception.icp.translation_information`), so the directions a view constrains are the
ones it measures.

:class:`SpinCenterEstimator` uses the scans' centroids instead, which works only when every scan
samples the whole surface: with a sensor's partial views the centroid moves with what is visible.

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

from sb3_cher.common.so3 import validate_rotation, validate_vector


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


class TransformCenterEstimator:
    """Running least-squares estimate of the rotation centre ``c`` from rigid transforms ``(R, t)``.

    Minimises ``sum_i |(I - R_i) c - t_i|^2 + prior_weight |c - prior|^2``: the prior (e.g. the
    first scan's centroid) fixes the unobservable axial component and holds ``c`` until the object has
    turned enough to tell.

    :param prior: (3,) first guess of the centre.
    :param prior_weight: weight of the prior, in units of ``|I - R|^2`` (``2 - 2 cos(angle)`` per
        direction): ``1e-3`` is the evidence of one transform of about 1.8 deg.
    """

    def __init__(self, prior: np.ndarray, prior_weight: float = 1e-3) -> None:
        if not (np.isfinite(prior_weight) and prior_weight > 0):
            raise ValueError(f"prior_weight must be positive, got {prior_weight}")
        self.prior = validate_vector(prior, "prior").copy()
        self.prior_weight = float(prior_weight)
        self._normal = self.prior_weight * np.eye(3)
        self._rhs = self.prior_weight * self.prior
        self.num_transforms = 0

    def add(
        self, rotation: np.ndarray, translation: np.ndarray, information: np.ndarray | None = None
    ) -> None:
        """Add one transform: cloud b ``~ rotation @ a + translation`` (world frame).

        :param information: ``(3, 3)`` information of the translation (e.g. the registration's,
            :func:`sb3_cher.perception.icp.translation_information`), used for its directions only:
            scaled so that its largest eigenvalue is 1, a direction the registration constrains best
            keeps the weight of an unweighted transform (the prior's unit) and one it hardly constrains
            gets next to none. ``None``: every direction alike.
        """
        rot = validate_rotation(rotation, "rotation")
        t = validate_vector(translation, "translation")
        design = np.eye(3) - rot
        weight = np.eye(3)
        if information is not None:
            info = np.asarray(information, dtype=np.float64)
            if info.shape != (3, 3) or not np.all(np.isfinite(info)):
                raise ValueError(f"information must be a finite (3, 3) matrix, got {info!r}")
            info = (info + info.T) / 2.0
            largest = float(np.linalg.eigvalsh(info)[-1])
            if not largest > 0:
                raise ValueError(f"information must have a positive eigenvalue, got {info!r}")
            weight = info / largest
        self._normal += design.T @ weight @ design
        self._rhs += design.T @ weight @ t
        self.num_transforms += 1

    @property
    def center(self) -> np.ndarray:
        """Current estimate of the rotation centre (3,)."""
        return np.linalg.solve(self._normal, self._rhs)
