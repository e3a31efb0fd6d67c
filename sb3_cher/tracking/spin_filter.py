"""A Kalman filter whose state is the object's angular velocity (linear in log R).

For a body spinning at a constant angular velocity ``omega`` about a fixed axis, the relative
rotation between two frames ``dt`` apart is ``R_rel = exp([omega]_x dt)``, so its logarithm
``log(R_rel) / dt = omega`` is a *linear* measurement of the state. The filter is therefore a plain
linear Kalman filter (filterpy's ``KalmanFilter``) with a random-walk model for ``omega``:

.. math::

    \\omega_{t+1} = \\omega_t + w_t,\\ w_t \\sim N(0, \\sigma_d^2 I), \\qquad
    z_t = \\log(\\hat R_t) / \\delta_t = \\omega_t + r_t,\\ r_t \\sim N(0, (\\sigma_R / \\delta_t)^2 I)

where ``sigma_R`` is the standard deviation (radians) of one relative-rotation estimate and
``sigma_d`` how much the spin may drift per step. With ``sigma_d = 0`` the estimate is exactly
the running mean of the measured rotation vectors divided by ``dt``.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from sb3_cher.common.so3 import exp_map, log_map, validate_real, validate_rotation

#: Turning angles (rad) above which :meth:`SpinFilter.rotation_over` reduces the angle modulo 2 pi.
_REDUCE_ABOVE_RAD = 1e6


class SpinFilter:
    """Filter the angular velocity ``omega`` (rad/s, world frame) from successive relative rotations.

    :param dt: time between two rotation estimates (s), the control cycle.
    :param rotation_noise: standard deviation (rad) of the error of one relative-rotation estimate,
        per axis; sets the measurement covariance ``R = (rotation_noise / dt)^2 I``.
    :param spin_drift: standard deviation (rad/s) of the change of ``omega`` per step; sets the
        process covariance ``Q = spin_drift^2 I``. Zero means a constant spin (a torque-free body
        spinning about a principal axis).
    """

    def __init__(self, dt: float, rotation_noise: float = 0.02, spin_drift: float = 1e-3) -> None:
        dt = validate_real(dt, "dt", " of s")
        rotation_noise = validate_real(rotation_noise, "rotation_noise", " of rad")
        spin_drift = validate_real(spin_drift, "spin_drift", " of rad/s")
        if dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if rotation_noise <= 0:
            raise ValueError(f"rotation_noise must be a positive std in radians, got {rotation_noise}")
        if spin_drift < 0:
            raise ValueError(f"spin_drift must be a non-negative std in rad/s, got {spin_drift}")
        self.dt = dt
        self.rotation_noise = rotation_noise
        self.spin_drift = spin_drift
        self._kf = KalmanFilter(dim_x=3, dim_z=3)
        self._kf.F = np.eye(3)
        self._kf.H = np.eye(3)
        self._kf.Q = self.spin_drift**2 * np.eye(3)
        self._kf.R = (self.rotation_noise / self.dt) ** 2 * np.eye(3)
        self.reset()

    def reset(self) -> None:
        """Forget every measurement."""
        self._kf.x = np.zeros((3, 1))
        self._kf.P = np.eye(3)
        self.n_updates = 0

    @property
    def initialized(self) -> bool:
        """Whether at least one rotation has been measured."""
        return self.n_updates > 0

    def update(self, relative_rotation: np.ndarray) -> np.ndarray:
        """Advance one step and fuse a measured relative rotation (frame ``t-1`` to frame ``t``).

        :param relative_rotation: (3, 3) rotation, validated (finite, orthonormal, det 1).
        :return: the measured angular velocity ``log(R) / dt`` (rad/s).
        """
        rot = validate_rotation(relative_rotation, "relative_rotation")
        measured = log_map(rot) / self.dt
        if self.n_updates == 0:
            # Initialise from the first measurement instead of a zero prior, which would bias the
            # first estimates towards "not spinning".
            self._kf.x = measured.reshape(3, 1)
            self._kf.P = self._kf.R.copy()
        else:
            self._kf.predict()
            # filterpy subtracts an (m, 1) prediction: a 1-D z would broadcast to (m, m).
            self._kf.update(measured.reshape(3, 1))  # column vector
        self.n_updates += 1
        return measured

    def coast(self) -> None:
        """Advance one step without a measurement (the estimate stays, its covariance grows)."""
        if self.n_updates == 0:
            raise RuntimeError("SpinFilter.coast() called before any rotation was measured")
        self._kf.predict()

    @property
    def angular_velocity(self) -> np.ndarray:
        """Estimated angular velocity vector ``omega`` (rad/s): spin axis times spin rate."""
        return self._kf.x[:, 0].copy()

    @property
    def spin_rate(self) -> float:
        """Estimated spin rate ``|omega|`` (rad/s)."""
        return float(np.linalg.norm(self._kf.x))

    @property
    def axis(self) -> np.ndarray | None:
        """Estimated unit spin axis, or ``None`` while the spin rate is indistinguishable from zero."""
        rate = self.spin_rate
        if rate < 1e-9:
            return None
        return self.angular_velocity / rate

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) covariance of the angular-velocity estimate ((rad/s)^2)."""
        return self._kf.P.copy()

    def rotation_over(self, duration: float) -> np.ndarray:
        """Rotation ``exp([omega]_x duration)`` the object is predicted to turn in ``duration`` seconds.

        :raises ValueError: if ``duration`` is not a finite number (an infinite one would give NaN).
        """
        duration = validate_real(duration, "duration", " of s")
        with np.errstate(over="ignore"):  # an overflow is detected here and reduced or refused
            rotvec = self.angular_velocity * duration
            angle = float(np.linalg.norm(rotvec)) if np.isfinite(rotvec).all() else float("inf")
            if angle > _REDUCE_ABOVE_RAD:
                # The same rotation with the angle reduced modulo a full turn: a turn of 1e300 rad
                # would overflow the rotation vector's norm to inf and come back as NaN. (At such
                # angles the float product has lost every digit of the angle; the predictor bounds
                # its horizons.)
                turn = self.spin_rate * duration
                if not np.isfinite(turn):
                    raise ValueError(f"duration {duration!r} s is too long: the turn angle overflows")
                rotvec = self.angular_velocity / self.spin_rate * np.fmod(turn, 2 * np.pi)
        return exp_map(rotvec)
