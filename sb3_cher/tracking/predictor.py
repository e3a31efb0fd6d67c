"""Target prediction for points on a spinning object (the paper's Section 7.2, Eqs. 18-21).

From successive relative-rotation estimates of the object (``R_t`` between frames ``t-1`` and ``t``,
or its axis ``n_t`` and angle ``kappa_t`` of Eq. 17) the :class:`TargetPredictor`

1. estimates the spin axis ``n_r`` and the spin rate with a :class:`~sb3_cher.tracking.SpinFilter`
   (a linear Kalman filter on ``omega = log(R_t) / dt``),
2. follows the target points: their current positions are observed either directly (noisy
   measurements, the paper's set-up) or by composing the rotation estimates onto the positions
   designated at :meth:`TargetPredictor.reset` (dead reckoning, when only point clouds are seen),
3. filters each target point and predicts it ``horizon_steps`` control steps ahead, with one of
   two methods:

``"ekf"`` (the paper)
    The point is projected onto the rotation plane ``S_perp(n_r)`` (the transformation ``T`` of
    Eq. 21) and filtered by filterpy's ``ExtendedKalmanFilter`` with the state
    ``X = [x, y, varsigma, v]`` (plane position, heading of the velocity, speed), the motion model
    of Eq. 18 (a turn at the estimated spin rate) and the observation ``Z = [x, y]`` of Eq. 19.
    The prediction iterates Eq. 18 and maps the plane position back to 3-D (Eq. 21).

``"spin"``
    The point's position relative to the spin centre is filtered by a linear Kalman filter whose
    transition is the estimated rotation itself, ``p_{t+1} - c = exp([omega]_x dt) (p_t - c)``, and
    predicted with the exact rotation ``exp([omega]_x tau)`` for any horizon ``tau``. It carries no
    heading or speed state and no first-order (Euler) integration error.

When a pose estimate fails (too few points), :meth:`TargetPredictor.coast` advances every filter
on its own prediction. ``benchmarks/prediction_accuracy.py`` compares the two methods.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

from sb3_cher.tracking.so3 import (
    ROTATION_ATOL,
    exp_map,
    minimal_rotation,
    plane_basis,
    rotation_from_axis_angle,
    validate_points,
    validate_rotation,
    validate_vector,
)
from sb3_cher.tracking.spin_filter import SpinFilter

PredictionMethod = Literal["ekf", "spin"]
PREDICTION_METHODS = ("ekf", "spin")

#: Default process covariance of the ``"ekf"`` method on ``[x, y, varsigma, v]``, per control step:
#: 1 mm on the plane position, 0.02 rad on the heading and 5 mm/s on the speed (standard deviations).
DEFAULT_EKF_PROCESS_NOISE = np.diag([1e-3**2, 1e-3**2, 0.02**2, 5e-3**2])
#: Default measurement covariance of the ``"ekf"`` method on the observed plane position (5 mm std).
DEFAULT_EKF_MEASUREMENT_NOISE = np.diag([5e-3**2, 5e-3**2])
#: Default process covariance of the ``"spin"`` method on the 3-D position (1 mm std per step).
DEFAULT_SPIN_PROCESS_NOISE = np.diag([1e-3**2] * 3)
#: Default measurement covariance of the ``"spin"`` method on the observed 3-D position (5 mm std).
DEFAULT_SPIN_MEASUREMENT_NOISE = np.diag([5e-3**2] * 3)


def _as_covariance(value: float | np.ndarray | None, dim: int, default: np.ndarray, name: str) -> np.ndarray:
    """A (dim, dim) symmetric positive semi-definite covariance from a scalar, a diagonal or a matrix."""
    if value is None:
        return default.copy()
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(dim)
    elif arr.shape == (dim,):
        arr = np.diag(arr)
    if arr.shape != (dim, dim):
        raise ValueError(
            f"{name} must be a variance, a ({dim},) diagonal or a ({dim}, {dim}) matrix, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(arr, arr.T, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    if np.min(np.linalg.eigvalsh(arr)) < -1e-15:
        raise ValueError(f"{name} must be positive semi-definite (a covariance), got eigenvalues < 0")
    return arr


class _TurnEKF(ExtendedKalmanFilter):
    """EKF on ``[x, y, varsigma, v]`` with the turn model of Eq. 18 (spin rate as a known input)."""

    def __init__(self, dt: float) -> None:
        super().__init__(dim_x=4, dim_z=2)
        self.dt = dt
        self.spin_rate = 0.0

    @staticmethod
    def motion(state: np.ndarray, spin_rate: float, dt: float) -> np.ndarray:
        """Eq. 18: one control step of the state (a (4, 1) column)."""
        x, y, heading, speed = state[:, 0]
        return np.array(
            [
                [x + speed * np.cos(heading) * dt],
                [y + speed * np.sin(heading) * dt],
                [heading + spin_rate * dt],
                [speed],
            ]
        )

    def motion_jacobian(self) -> np.ndarray:
        _, _, heading, speed = self.x[:, 0]
        jac = np.eye(4)
        jac[0, 2] = -speed * np.sin(heading) * self.dt
        jac[0, 3] = np.cos(heading) * self.dt
        jac[1, 2] = speed * np.cos(heading) * self.dt
        jac[1, 3] = np.sin(heading) * self.dt
        return jac

    def predict_x(self, u=0) -> None:  # noqa: ARG002  (filterpy's signature)
        # filterpy's predict() is linear (x = F x + B u): the nonlinear model goes here, and F is
        # set to the Jacobian before predict() propagates the covariance (FACTS.md section 6).
        self.x = self.motion(self.x, self.spin_rate, self.dt)

    def step(self, spin_rate: float) -> None:
        self.spin_rate = spin_rate
        self.F = self.motion_jacobian()
        self.predict()
        self.x[2, 0] = np.arctan2(np.sin(self.x[2, 0]), np.cos(self.x[2, 0]))


_H_EKF = np.hstack([np.eye(2), np.zeros((2, 2))])  # Eq. 19: Z = [I 0] X


def _h_jacobian(_state: np.ndarray) -> np.ndarray:
    return _H_EKF


def _h_of_x(state: np.ndarray) -> np.ndarray:
    return _H_EKF @ state


class TargetPredictor:
    """Predict where target points on a spinning object will be, from its rotation estimates.

    Typical use, once per control step::

        predictor = TargetPredictor(dt=0.05, horizon_steps=1, method="ekf")
        predictor.reset(points=targets_at_t0, center=object_centre)
        for each new frame:
            R = estimator.relative_rotation(cloud_prev, cloud_now)   # or predictor.coast() on failure
            predictor.update(R)
            goals = predictor.predict()          # (k, 3) targets horizon_steps ahead

    :param dt: control cycle ``delta_t`` (s): the time between two rotation estimates.
    :param horizon_steps: default number of control steps to predict ahead (``1``: the paper's
        ``p_{t+1}``; more compensates the reaction time of the policy). ``0`` returns the filtered
        current positions.
    :param method: ``"ekf"`` (Eqs. 18-20) or ``"spin"`` (rotation-model Kalman filter), see the
        module docstring.
    :param process_noise: process covariance ``Q`` of the per-point filter, per control step: for
        ``"ekf"`` on ``[x (m), y (m), varsigma (rad), v (m/s)]`` (default
        :data:`DEFAULT_EKF_PROCESS_NOISE`), for ``"spin"`` on the 3-D position in m
        (default :data:`DEFAULT_SPIN_PROCESS_NOISE`). A scalar is a variance times the identity, a
        vector a diagonal.
    :param measurement_noise: measurement covariance ``R`` of the observed target position: for
        ``"ekf"`` (2, 2) on the plane position, for ``"spin"`` (3, 3), in m^2 (defaults 5 mm std).
    :param rotation_noise: standard deviation (rad) of one relative-rotation estimate, used by the
        spin-axis/rate filter (:class:`~sb3_cher.tracking.SpinFilter`).
    :param spin_drift: standard deviation (rad/s) of the spin change per step in that filter.
    :param rotation_atol: tolerance for an input matrix to count as a rotation.
    """

    def __init__(
        self,
        dt: float,
        horizon_steps: int = 1,
        method: PredictionMethod = "ekf",
        process_noise: float | np.ndarray | None = None,
        measurement_noise: float | np.ndarray | None = None,
        rotation_noise: float = 0.02,
        spin_drift: float = 1e-3,
        rotation_atol: float = ROTATION_ATOL,
    ) -> None:
        if method not in PREDICTION_METHODS:
            raise ValueError(f"unknown method {method!r}; valid choices: {', '.join(PREDICTION_METHODS)}")
        self.method = method
        self.dt = float(dt)
        self.horizon_steps = self._check_horizon(horizon_steps)
        self.spin_filter = SpinFilter(self.dt, rotation_noise=rotation_noise, spin_drift=spin_drift)
        if method == "ekf":
            self.process_noise = _as_covariance(process_noise, 4, DEFAULT_EKF_PROCESS_NOISE, "process_noise")
            self.measurement_noise = _as_covariance(
                measurement_noise, 2, DEFAULT_EKF_MEASUREMENT_NOISE, "measurement_noise"
            )
        else:
            self.process_noise = _as_covariance(process_noise, 3, DEFAULT_SPIN_PROCESS_NOISE, "process_noise")
            self.measurement_noise = _as_covariance(
                measurement_noise, 3, DEFAULT_SPIN_MEASUREMENT_NOISE, "measurement_noise"
            )
        if np.min(np.linalg.eigvalsh(self.measurement_noise)) <= 0:
            raise ValueError("measurement_noise must be positive definite")
        self.rotation_atol = float(rotation_atol)
        self._center: np.ndarray | None = None
        self._points0: np.ndarray | None = None
        self.n_updates = 0
        self.n_coasts = 0
        self.consecutive_coasts = 0

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_horizon(horizon_steps: int) -> int:
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)):
            raise TypeError(f"horizon_steps must be an int, got {type(horizon_steps).__name__}")
        if horizon_steps < 0:
            raise ValueError(f"horizon_steps must be >= 0, got {horizon_steps}")
        return int(horizon_steps)

    def reset(self, points: np.ndarray, center: np.ndarray) -> None:
        """Start following new target points.

        :param points: (k, 3) positions of the target points at time 0 (world frame), e.g. the grasp
            points designated on the first point cloud.
        :param center: (3,) centre of rotation (the object's centre of mass, e.g. the cloud centroid).
        """
        self._center = validate_vector(center, "center").copy()
        self._points0 = validate_points(points, "points").copy()
        self._orientation = np.eye(3)
        self._observed = self._points0 - self._center  # latest observed offsets from the centre
        self.spin_filter.reset()
        self.n_updates = 0
        self.n_coasts = 0
        self.consecutive_coasts = 0
        self._filters: list[_TurnEKF | KalmanFilter] = []
        self._basis: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._axial = np.zeros(len(self._points0))

    @property
    def num_points(self) -> int:
        """Number of target points followed (0 before :meth:`reset`)."""
        return 0 if self._points0 is None else len(self._points0)

    @property
    def ready(self) -> bool:
        """Whether :meth:`predict` can be called (at least one rotation was measured)."""
        return self.n_updates > 0

    # ----------------------------------------------------------------- updates
    def update(
        self,
        rotation: np.ndarray | None = None,
        *,
        axis: np.ndarray | None = None,
        angle: float | None = None,
        observed_points: np.ndarray | None = None,
        center: np.ndarray | None = None,
        relative_to: Literal["previous", "reset"] = "previous",
    ) -> None:
        """Fuse the rotation of the object over the last control step.

        Give either ``rotation`` (a (3, 3) matrix, world frame) or its ``axis`` and ``angle`` (Eq. 17).

        :param relative_to: ``"previous"``: the rotation from the previous frame to this one (the
            paper's two-frame estimate; composing them lets estimation errors accumulate as a random
            walk). ``"reset"``: the rotation from the frame of :meth:`reset` to this one, e.g. from
            registering every cloud against the first (or a keyframe of known rotation); its errors
            do not accumulate.

        :param observed_points: (k, 3) measured positions of the target points now; when omitted they
            are obtained by composing the rotation estimates onto the points given to :meth:`reset`.
        :param center: (3,) new centre of rotation, if the object translates.
        :raises RuntimeError: before :meth:`reset`.
        :raises ValueError: for a matrix that is not a rotation, NaN/inf, or wrong shapes.
        """
        self._require_reset()
        if rotation is not None and (axis is not None or angle is not None):
            raise ValueError("give either rotation or axis and angle, not both")
        if rotation is None:
            if axis is None or angle is None:
                raise ValueError("update() needs a rotation matrix, or an axis and an angle")
            rotation = rotation_from_axis_angle(axis, angle)
        rot = validate_rotation(rotation, "rotation", atol=self.rotation_atol)
        if observed_points is not None:
            observed_points = validate_points(observed_points, "observed_points")
            if observed_points.shape != self._points0.shape:
                raise ValueError(
                    f"observed_points must have shape {self._points0.shape}, got {observed_points.shape}"
                )
        if relative_to not in ("previous", "reset"):
            raise ValueError(f"relative_to must be 'previous' or 'reset', got {relative_to!r}")
        if center is not None:
            self._move_center(validate_vector(center, "center"))

        if relative_to == "reset":
            # The step rotation between two absolute estimates: consecutive errors cancel when summed,
            # so the spin filter's running mean does not drift either.
            rot, self._orientation = rot @ self._orientation.T, rot
        else:
            self._orientation = rot @ self._orientation
        self.spin_filter.update(rot)
        if observed_points is not None:
            self._observed = observed_points - self._center
        else:
            # Dead reckoning: the designated points turned about the (current estimate of the) centre.
            self._observed = (self._points0 - self._center) @ self._orientation.T

        if self.method == "ekf":
            self._update_ekf(self._observed)
        else:
            self._update_spin(self._observed)
        self.n_updates += 1
        self.consecutive_coasts = 0

    def coast(self) -> None:
        """Advance one control step on the filters' own prediction (a pose estimate failed)."""
        self._require_ready("coast")
        self.spin_filter.coast()
        step = self.spin_filter.rotation_over(self.dt)
        self._orientation = step @ self._orientation
        self._observed = self._observed @ step.T
        for filt in self._filters:
            if isinstance(filt, _TurnEKF):
                filt.step(self.spin_filter.spin_rate)
            else:
                filt.F = step
                filt.predict()
        self.n_coasts += 1
        self.consecutive_coasts += 1

    def _update_ekf(self, observed: np.ndarray) -> None:
        rate = self.spin_filter.spin_rate
        axis = self.spin_filter.axis
        if self._basis is None:
            normal = axis if axis is not None else np.array([0.0, 0.0, 1.0])
            e1, e2 = plane_basis(normal)
            self._basis = (e1, e2, normal)
            for i, offset in enumerate(observed):
                self._filters.append(self._new_ekf(offset, rate))
                self._axial[i] = float(np.dot(offset, normal))
            return
        if axis is not None:
            self._transport_basis(axis)
        e1, e2, normal = self._basis
        for i, (filt, offset) in enumerate(zip(self._filters, observed)):
            filt.step(rate)
            z = np.array([[np.dot(offset, e1)], [np.dot(offset, e2)]])  # column vector
            filt.update(z, _h_jacobian, _h_of_x, R=self.measurement_noise)
            # The axial offset of a point is constant for a fixed axis: average its observations.
            gain = max(1.0 / (self.n_updates + 1), 0.2)
            self._axial[i] += gain * (float(np.dot(offset, normal)) - self._axial[i])

    def _new_ekf(self, offset: np.ndarray, rate: float) -> _TurnEKF:
        e1, e2, _ = self._basis
        x, y = float(np.dot(offset, e1)), float(np.dot(offset, e2))
        filt = _TurnEKF(self.dt)
        # Counter-clockwise about the normal: the velocity is tangent, (-y, x) / r, of speed rate * r.
        filt.x = np.array([[x], [y], [np.arctan2(x, -y)], [rate * np.hypot(x, y)]])
        pos_var = float(np.max(np.diag(self.measurement_noise)))
        speed_std = max(0.2 * rate * np.hypot(x, y), 0.01)
        filt.P = np.diag([pos_var, pos_var, 0.2**2, speed_std**2])
        filt.Q = self.process_noise
        filt.R = self.measurement_noise
        return filt

    def _transport_basis(self, new_normal: np.ndarray) -> None:
        """Carry the plane basis to a new axis estimate and re-express every EKF state in it."""
        e1, e2, normal = self._basis
        turn = minimal_rotation(normal, new_normal)
        new_e1, new_e2 = turn @ e1, turn @ e2
        new_e1 -= np.dot(new_e1, new_normal) * new_normal  # keep the basis orthonormal numerically
        new_e1 /= np.linalg.norm(new_e1)
        new_e2 = np.cross(new_normal, new_e1)
        for i, filt in enumerate(self._filters):
            x, y, heading, speed = filt.x[:, 0]
            position = x * e1 + y * e2 + self._axial[i] * normal
            direction = np.cos(heading) * e1 + np.sin(heading) * e2
            filt.x[0, 0] = np.dot(position, new_e1)
            filt.x[1, 0] = np.dot(position, new_e2)
            filt.x[2, 0] = np.arctan2(np.dot(direction, new_e2), np.dot(direction, new_e1))
            self._axial[i] = float(np.dot(position, new_normal))
        self._basis = (new_e1, new_e2, new_normal)

    def _move_center(self, new_center: np.ndarray) -> None:
        """Use a new estimate of the rotation centre; filter states are offsets from it, so shift them."""
        shift = new_center - self._center
        self._center = new_center.copy()
        self._observed = self._observed - shift
        if not self._filters:
            return
        if self.method == "ekf":
            e1, e2, normal = self._basis
            for i, filt in enumerate(self._filters):
                filt.x[0, 0] -= np.dot(shift, e1)
                filt.x[1, 0] -= np.dot(shift, e2)
                self._axial[i] -= float(np.dot(shift, normal))
        else:
            for filt in self._filters:
                filt.x[:, 0] -= shift

    def _update_spin(self, observed: np.ndarray) -> None:
        if not self._filters:
            var = float(np.max(np.diag(self.measurement_noise)))
            for offset in observed:
                filt = KalmanFilter(dim_x=3, dim_z=3)
                filt.x = offset.reshape(3, 1).copy()
                filt.P = var * np.eye(3)
                filt.H = np.eye(3)
                filt.Q = self.process_noise
                filt.R = self.measurement_noise
                self._filters.append(filt)
            return
        step = self.spin_filter.rotation_over(self.dt)
        for filt, offset in zip(self._filters, observed):
            # The transition is linear given omega: p_{t+1} - c = exp([omega] dt) (p_t - c).
            filt.F = step
            filt.predict()
            filt.update(offset.reshape(3, 1))

    # -------------------------------------------------------------- prediction
    def predict(self, horizon_steps: int | None = None) -> np.ndarray:
        """Predicted target positions ``horizon_steps`` control steps ahead (Eq. 21), shape (k, 3).

        :param horizon_steps: steps ahead; default the constructor's ``horizon_steps``. ``0`` gives
            the filtered current positions.
        :raises RuntimeError: before the first :meth:`update`.
        """
        self._require_ready("predict")
        steps = self.horizon_steps if horizon_steps is None else self._check_horizon(horizon_steps)
        if self.method == "ekf":
            e1, e2, normal = self._basis
            rate = self.spin_filter.spin_rate
            out = np.empty((len(self._filters), 3))
            for i, filt in enumerate(self._filters):
                state = filt.x.copy()
                for _ in range(steps):
                    state = _TurnEKF.motion(state, rate, self.dt)
                out[i] = state[0, 0] * e1 + state[1, 0] * e2 + self._axial[i] * normal
        else:
            ahead = exp_map(self.spin_filter.angular_velocity * steps * self.dt)
            out = np.stack([filt.x[:, 0] for filt in self._filters]) @ ahead.T
        return out + self._center

    def predict_duration(self, seconds: float) -> np.ndarray:
        """Predicted target positions ``seconds`` ahead (rounded to whole control steps for ``"ekf"``)."""
        if not (np.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"seconds must be a non-negative number, got {seconds}")
        return self.predict(int(round(seconds / self.dt)))

    # ----------------------------------------------------------------- queries
    @property
    def axis(self) -> np.ndarray | None:
        """Estimated unit spin axis ``n_r`` (world frame), ``None`` before a measurement or at zero spin."""
        return self.spin_filter.axis if self.spin_filter.initialized else None

    @property
    def spin_rate(self) -> float:
        """Estimated spin rate (rad/s)."""
        self._require_ready("spin_rate")
        return self.spin_filter.spin_rate

    @property
    def angular_velocity(self) -> np.ndarray:
        """Estimated angular velocity vector (rad/s, world frame)."""
        self._require_ready("angular_velocity")
        return self.spin_filter.angular_velocity

    @property
    def orientation(self) -> np.ndarray:
        """Composed rotation of the object since :meth:`reset` (dead reckoning of the estimates)."""
        self._require_reset()
        return self._orientation.copy()

    @property
    def observed_points(self) -> np.ndarray:
        """(k, 3) latest observed target positions (given, or dead-reckoned), before filtering."""
        self._require_reset()
        return self._observed + self._center

    @property
    def center(self) -> np.ndarray:
        """Current centre of rotation."""
        self._require_reset()
        return self._center.copy()

    @property
    def covariances(self) -> list[np.ndarray]:
        """Per-point state covariances: (4, 4) on ``[x, y, varsigma, v]`` (``"ekf"``), (3, 3) (``"spin"``)."""
        self._require_ready("covariances")
        return [filt.P.copy() for filt in self._filters]

    def _require_reset(self) -> None:
        if self._points0 is None:
            raise RuntimeError("TargetPredictor.reset(points, center) must be called first")

    def _require_ready(self, what: str) -> None:
        self._require_reset()
        if self.n_updates == 0:
            raise RuntimeError(
                f"TargetPredictor.{what} needs at least one rotation measurement: call update() first"
            )
