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

**Outliers.** A pose estimator on a nearly symmetric object now and then returns a rotation flipped
by about 180 deg. Fused, one such estimate corrupts every later prediction, so :meth:`update` guards
itself twice (see :class:`TargetPredictor` for the parameters):

- *consensus*: the first ``consensus`` estimates are held back until that many of them agree with one
  constant-rate motion (from the identity at :meth:`reset` for absolute estimates, between themselves
  for step rotations); only those are fused, the rest count as rejected. A flip at the first estimate,
  or at the first two, therefore never becomes the spin estimate;
- *gate*: once the spin is accepted, an estimate farther than ``gate_deg`` from the rotation the spin
  filter predicts is rejected and the filters coast. If ``relock_after`` estimates in a row are
  rejected and ``consensus`` of them agree with one constant-rate motion among themselves, the
  predictor re-locks onto them: a wrong lock cannot shut good estimates out for the rest of the episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

from sb3_cher.common.so3 import (
    ROTATION_ATOL,
    exp_map,
    log_map,
    minimal_rotation,
    plane_basis,
    rotation_from_axis_angle,
    validate_points,
    validate_real,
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
#: Default innovation gate (deg): between consecutive scans the satellite turns at most 8.6 deg at
#: 3 rad/s, and a flipped estimate is off by about 180 deg, so 30 deg separates the two with room for
#: a spin-rate error accumulated over several coasted steps.
DEFAULT_GATE_DEG = 30.0
#: Default number of first estimates that must agree before the spin is accepted.
DEFAULT_CONSENSUS = 3
#: Default number of rejections in a row after which the predictor tries to re-lock on them.
DEFAULT_RELOCK_AFTER = 10

#: Default agreement of an estimate with a consensus motion (deg): single estimates on LiDAR views are
#: within about 2 deg of the truth (``docs/modules/tracking.md``).
DEFAULT_CONSENSUS_DEG = 10.0
#: Default fastest spin a consensus accepts (deg per step): the tracking env requires
#: ``|spin_rate| * dt < pi / 4`` (beyond, a frame-to-frame rotation of a box is ambiguous).
DEFAULT_MAX_STEP_DEG = 45.0

#: Longest prediction horizon (control steps; 50 000 s at the env's 0.05 s): any realistic look-ahead is
#: far shorter, and the bound keeps every predicted turn angle (at most ``pi / 4`` per step) a few
#: million radians, where floats still resolve it to 1e-9 rad (``predict(10**300)`` would be noise).
MAX_HORIZON_STEPS = 10**6

UpdateStatus = Literal["accepted", "rejected", "pending"]


@dataclass(frozen=True)
class UpdateOutcome:
    """What :meth:`TargetPredictor.update` did with an estimate.

    :ivar status: ``"accepted"`` (fused), ``"rejected"`` (outside the gate, or outvoted by the
        consensus: the filters coasted) or ``"pending"`` (held back until the first estimates agree).
    :ivar deviation_deg: angle between the estimate and the predicted rotation (NaN while pending).
    :ivar reason: why it was rejected (``""`` otherwise).
    :ivar resolved: estimates held back before and decided by this call (the consensus), as
        ``(accepted, rejected)`` counts.
    """

    status: UpdateStatus
    deviation_deg: float = float("nan")
    reason: str = ""
    resolved: tuple[int, int] = (0, 0)


@dataclass
class _Measurement:
    """One estimate given to :meth:`TargetPredictor.update`, kept until the consensus decides on it."""

    step: int  #: control steps since reset
    rotation: np.ndarray
    observed: np.ndarray | None
    center: np.ndarray | None
    #: covariance (rad^2, world frame, left perturbation) of the estimate, for the orientation filter
    rotation_covariance: np.ndarray = field(default_factory=lambda: 0.02**2 * np.eye(3))


def _is_anchor(measurement: _Measurement, anchor: tuple[int, np.ndarray] | None) -> bool:
    return anchor is not None and measurement.step == anchor[0]


def _angle_deg(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    """Geodesic distance (deg) between two rotations."""
    return float(np.degrees(np.linalg.norm(log_map(rotation_a.T @ rotation_b))))


def _as_covariance(value: float | np.ndarray | None, dim: int, default: np.ndarray, name: str) -> np.ndarray:
    """A (dim, dim) symmetric positive semi-definite covariance from a scalar, a diagonal or a matrix."""
    if value is None:
        return default.copy()
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {raw.dtype}: {value!r:.100}")
    arr = raw.astype(np.float64)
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

    @staticmethod
    def motion_steps(state: np.ndarray, spin_rate: float, dt: float, steps: int) -> np.ndarray:
        """Eq. 18 iterated ``steps`` times, in closed form (constant time for any horizon).

        The heading advances by ``d = spin_rate dt`` per step and the position by the speed along the
        heading, so after ``k`` steps the position has moved by ``v dt`` times the sums
        ``sum_j cos(h + j d)`` and ``sum_j sin(h + j d)`` over ``j < k``, which are
        ``sin(k d / 2) / sin(d / 2)`` times ``cos`` and ``sin`` of ``h + (k - 1) d / 2``.
        """
        x, y, heading, speed = state[:, 0]
        turn = spin_rate * dt
        half = 0.5 * turn
        gain = float(steps) if half == 0.0 else np.sin(steps * half) / np.sin(half)
        middle = heading + (steps - 1) * half
        return np.array(
            [
                [x + speed * dt * gain * np.cos(middle)],
                [y + speed * dt * gain * np.sin(middle)],
                [heading + steps * turn],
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
        # set to the Jacobian before predict() propagates the covariance (filterpy's
        # ExtendedKalmanFilter documentation).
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
    :param gate_deg: innovation gate (deg): once the spin is accepted, an estimate farther than this
        from the predicted rotation is rejected and the filters coast (``None``: accept everything).
    :param consensus: how many of the first estimates must agree with one constant-rate motion
        (within ``gate_deg``) before any is fused (``1``: the first estimate is trusted as it is).
    :param relock_after: after this many rejections in a row the predictor re-locks onto the
        rejected estimates if ``consensus`` of them agree with one constant-rate motion (``None``:
        never).
    :param max_step_deg: the fastest spin a consensus may accept, as the rotation per step (deg).
    :param consensus_deg: how close (deg) an estimate must be to a constant-rate motion to support it
        in a consensus (tighter than the gate: one motion explains good estimates to within their
        error, while a symmetric copy of the object drifts off it).
    :param orientation_noise: for absolute estimates (``relative_to="reset"``): standard deviation
        (rad) per step of the object's departure from the constant-spin motion. Given, the orientation
        is filtered (an error-state Kalman filter on SO(3) with an isotropic covariance): each step
        predicts it on the spin filter's rate and fuses the estimate with the gain
        ``P / (P + sigma^2)``, ``sigma`` the estimate's own standard deviation (:meth:`update`'s
        ``rotation_std``, default ``rotation_noise``), so a poor registration moves it little and the
        spin model carries it; the spin filter is fed the steps between filtered orientations.
        ``None`` (default): the orientation is each accepted estimate as it is.
    :param orientation_noise_share: the same departure as a share of each step's rotation (rad per rad
        of the estimated spin rate times ``dt``), added to ``orientation_noise``: the spin model's own
        errors (its axis, its rate) and a registration's grow with the step, so a filter that trusts the
        model over a poor fit at 0.5 rad/s (1.4 deg a step) need not hold the orientation back at
        3 rad/s (8.6 deg a step). Given (with or without ``orientation_noise``), the orientation is
        filtered.
    :param orientation_rate_uncertainty: add the spin filter's own rate uncertainty to the orientation
        filter's step noise (``sqrt(trace(P_omega) / 3) * dt``): large just after the consensus, when
        the rate is still off and a filter that trusts the spin model would take its drift for the rate,
        small once the rate is known. Only with ``orientation_noise`` or ``orientation_noise_share``.
    :param gate_rate_sigmas: widen the gate by this many standard deviations of the orientation the
        spin filter's rate uncertainty adds since the last fused estimate (``sqrt(trace(P_omega) / 3)``
        times the time since then): right after a consensus or a re-lock on a few estimates the rate
        may be off by a share of itself, and a fixed tight gate then rejects the good estimates that
        would correct it. ``None`` (default): the gate is ``gate_deg`` alone. Not the tracking env's
        default: with 3 it brought no miss within the goal without the LiDAR's blind zone and lost
        seed 13001 at 0.5 and 2.0 rad/s (0.036 -> 0.058 m, 0.029 -> 0.158 m; ``docs/modules/tracking.md``).
    :param relock_max_deg: a re-lock (``relock_after``) may move the orientation at most this far (deg)
        from the coasted prediction, and the spin rate by at most half of it; ``None`` (default): any
        re-lock. A run of well-fitting registrations of a quarter-turn symmetric copy otherwise re-locks
        onto the copy. The rate limit applies once the lock is confirmed (``relock_after`` estimates
        accepted through the gate since the consensus or the last re-lock), so a consensus on a wrong
        rate can be left before that.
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
        gate_deg: float | None = DEFAULT_GATE_DEG,
        consensus: int = DEFAULT_CONSENSUS,
        relock_after: int | None = DEFAULT_RELOCK_AFTER,
        max_step_deg: float = DEFAULT_MAX_STEP_DEG,
        consensus_deg: float = DEFAULT_CONSENSUS_DEG,
        orientation_noise: float | None = None,
        orientation_noise_share: float | None = None,
        orientation_rate_uncertainty: bool = False,
        gate_rate_sigmas: float | None = None,
        relock_max_deg: float | None = None,
    ) -> None:
        if method not in PREDICTION_METHODS:
            raise ValueError(f"unknown method {method!r}; valid choices: {', '.join(PREDICTION_METHODS)}")
        self.method = method
        self.dt = validate_real(dt, "dt", " of s")
        if self.dt <= 0:
            raise ValueError(f"dt must be a positive number of s, got {dt!r}")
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
        self.rotation_atol = validate_real(rotation_atol, "rotation_atol")
        if self.rotation_atol <= 0:
            raise ValueError(f"rotation_atol must be positive, got {rotation_atol!r}")
        if gate_deg is not None and not 0 < validate_real(gate_deg, "gate_deg (or None)", " of deg") <= 180:
            raise ValueError(f"gate_deg must be in (0, 180] or None, got {gate_deg!r}")
        self.gate_deg = None if gate_deg is None else float(gate_deg)
        if isinstance(consensus, bool) or not isinstance(consensus, (int, np.integer)) or consensus < 1:
            raise ValueError(f"consensus must be an integer >= 1, got {consensus!r}")
        self.consensus = int(consensus)
        if relock_after is not None and (
            isinstance(relock_after, bool)
            or not isinstance(relock_after, (int, np.integer))
            or relock_after < self.consensus
        ):
            raise ValueError(f"relock_after must be an integer >= consensus ({consensus}) or None")
        self.relock_after = None if relock_after is None else int(relock_after)
        if not 0 < validate_real(max_step_deg, "max_step_deg", " of deg") < 180:
            raise ValueError(f"max_step_deg must be in (0, 180), got {max_step_deg!r}")
        self.max_step = np.deg2rad(float(max_step_deg))
        if not 0 < validate_real(consensus_deg, "consensus_deg", " of deg") <= 180:
            raise ValueError(f"consensus_deg must be in (0, 180], got {consensus_deg!r}")
        self.consensus_deg = float(consensus_deg)
        if orientation_noise is not None and not (
            validate_real(orientation_noise, "orientation_noise (or None)", " of rad") > 0
        ):
            raise ValueError(f"orientation_noise must be > 0 (rad) or None, got {orientation_noise!r}")
        self.orientation_noise = None if orientation_noise is None else float(orientation_noise)
        if orientation_noise_share is not None and not (
            validate_real(orientation_noise_share, "orientation_noise_share (or None)", "") > 0
        ):
            raise ValueError(f"orientation_noise_share must be > 0 or None, got {orientation_noise_share!r}")
        self.orientation_noise_share = (
            None if orientation_noise_share is None else float(orientation_noise_share)
        )
        if not isinstance(orientation_rate_uncertainty, (bool, np.bool_)):
            raise TypeError(
                f"orientation_rate_uncertainty must be a bool, got {orientation_rate_uncertainty!r}"
            )
        self.orientation_rate_uncertainty = bool(orientation_rate_uncertainty)
        if gate_rate_sigmas is not None and not (
            validate_real(gate_rate_sigmas, "gate_rate_sigmas (or None)", "") >= 0
        ):
            raise ValueError(f"gate_rate_sigmas must be >= 0 or None, got {gate_rate_sigmas!r}")
        self.gate_rate_sigmas = None if gate_rate_sigmas is None else float(gate_rate_sigmas)
        if relock_max_deg is not None and not (
            0 < validate_real(relock_max_deg, "relock_max_deg (or None)", " of deg") <= 180
        ):
            raise ValueError(f"relock_max_deg must be in (0, 180] or None, got {relock_max_deg!r}")
        self.relock_max_deg = None if relock_max_deg is None else float(relock_max_deg)
        self.n_relocks_refused = 0
        self.rotation_noise = float(rotation_noise)
        self._window = max(4 * self.consensus, self.relock_after or 0)  # estimates a consensus looks at
        self._center: np.ndarray | None = None
        self._points0: np.ndarray | None = None
        self.n_updates = 0
        self.n_coasts = 0
        self.n_rejected = 0
        self.n_relocks = 0
        self.consecutive_coasts = 0

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_horizon(horizon_steps: int) -> int:
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)):
            raise TypeError(f"horizon_steps must be an int, got {type(horizon_steps).__name__}")
        if not 0 <= horizon_steps <= MAX_HORIZON_STEPS:
            digits = len(str(abs(int(horizon_steps))))
            shown = horizon_steps if digits <= 15 else f"an integer of {digits} digits"
            raise ValueError(
                f"horizon_steps must be in [0, MAX_HORIZON_STEPS = {MAX_HORIZON_STEPS}], got {shown}"
            )
        return int(horizon_steps)

    def reset(self, points: np.ndarray, center: np.ndarray) -> None:
        """Start following new target points.

        :param points: (k, 3) positions of the target points at time 0 (world frame), e.g. the grasp
            points designated on the first point cloud.
        :param center: (3,) centre of rotation (the object's centre of mass, e.g. the cloud centroid).
        """
        self._center = validate_vector(center, "center").copy()
        self._points0 = validate_points(points, "points").copy()
        self._orientation = np.eye(3)  # the accepted estimates as they are (coasted between them)
        self._fused = np.eye(3)  # the filtered orientation (``orientation_noise``), else the same
        self._fused_cov = np.zeros((3, 3))  # its covariance (rad^2, world frame, left perturbation)
        self._observed = self._points0 - self._center  # latest observed offsets from the centre
        self.n_updates = 0
        self.n_coasts = 0
        self.n_rejected = 0
        self.n_relocks = 0
        self.n_relocks_refused = 0
        self.consecutive_coasts = 0
        self._step = 0  # control steps since reset: one per update() or coast()
        self._mode: str | None = None  # relative_to of this episode's estimates
        self._pending: list[_Measurement] = []  # held back until the consensus
        self._rejected_run: list[_Measurement] = []  # rejected in a row since the last acceptance
        self._confirmations = 0  # estimates accepted through the gate since the last lock
        self._last_fused_step = 0  # the step of the last fused estimate
        # With :meth:`move_reference`: the step whose unknown orientation the estimates are relative to
        # until the first lock carries it back to the reset on the consensus rate (then ``None``).
        self._reference_step: int | None = None
        self._reference_orientation = np.eye(3)  # that step's orientation since the reset, once known
        self._clear_filters()

    def _clear_filters(self) -> None:
        self.spin_filter.reset()
        self._filters: list[_TurnEKF | KalmanFilter] = []
        self._basis: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._axial = np.zeros(len(self._points0))

    @property
    def num_points(self) -> int:
        """Number of target points followed (0 before :meth:`reset`)."""
        return 0 if self._points0 is None else len(self._points0)

    @property
    def ready(self) -> bool:
        """Whether :meth:`predict` can be called (the consensus accepted the spin)."""
        return self.n_updates > 0

    @property
    def num_pending(self) -> int:
        """Estimates held back until the first ``consensus`` estimates agree."""
        return len(self._pending)

    @property
    def reference_orientation(self) -> np.ndarray:
        """The orientation since :meth:`reset` of the step :meth:`move_reference` was called at (the
        identity without it), once the spin is accepted."""
        return self._reference_orientation.copy()

    def move_reference(self) -> None:
        """From now on, until the spin is accepted, absolute estimates (``relative_to="reset"``) are
        rotations from the object's orientation *now*, which is not known: e.g. registrations against a
        scan that pins the rotation better than the one the targets were designated on.

        The estimates held back so far are dropped (counted as rejected). The consensus then finds the
        spin from the later estimates alone, and carries this step's orientation back to the reset on
        the consensus rate (``exp(omega * k * dt)`` after ``k`` steps: the object is assumed to spin at
        a constant rate about a fixed axis, as the filters assume); :attr:`reference_orientation` gives
        it, and from the lock on estimates are relative to the reset again (multiply a rotation from
        the reference by it on the right).

        :raises RuntimeError: before :meth:`reset`, once the spin is accepted, or in an episode of step
            rotations (``relative_to="previous"``).
        """
        self._require_reset()
        if self.ready:
            raise RuntimeError("move_reference() is only for the estimates before the spin is accepted")
        if self._mode == "previous":
            raise RuntimeError("move_reference() needs absolute estimates (relative_to='reset')")
        self.n_rejected += len(self._pending)
        self._pending = []
        self._reference_step = self._step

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
        rotation_std: float | None = None,
        rotation_covariance: np.ndarray | None = None,
    ) -> UpdateOutcome:
        """Fuse the rotation of the object over the last control step (one call per step).

        Give either ``rotation`` (a (3, 3) matrix, world frame) or its ``axis`` and ``angle`` (Eq. 17).
        The estimate passes the consensus and the gate first (module docstring): a rejected one changes
        nothing but advances the filters as :meth:`coast` does.

        :param relative_to: ``"previous"``: the rotation from the previous frame to this one (the
            paper's two-frame estimate; composing them lets estimation errors accumulate as a random
            walk). ``"reset"``: the rotation from the frame of :meth:`reset` to this one, e.g. from
            registering every cloud against the first (or a keyframe of known rotation); its errors
            do not accumulate. One episode uses one of the two.
        :param observed_points: (k, 3) measured positions of the target points now; when omitted they
            are obtained by composing the rotation estimates onto the points given to :meth:`reset`.
        :param center: (3,) new centre of rotation, if the object translates (or a better estimate).
        :param rotation_std: standard deviation (rad) of this estimate, for the orientation filter
            (``orientation_noise``); default ``rotation_noise``. E.g. larger for a registration that
            matched a small share of the points.
        :param rotation_covariance: ``(3, 3)`` covariance (rad^2) of this estimate instead of
            ``rotation_std``, for the orientation filter: the error as a left perturbation in the world
            frame (``R_true = exp(e) R``), e.g. the inverse of a registration's rotation information,
            large along a direction the view barely pins down.
        :return: whether the estimate was accepted, rejected or held back, and why.
        :raises RuntimeError: before :meth:`reset`.
        :raises ValueError: for a matrix that is not a rotation, NaN/inf, wrong shapes, or a
            ``relative_to`` different from the episode's earlier estimates.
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
        if self._mode is not None and relative_to != self._mode:
            raise ValueError(
                f"relative_to={relative_to!r}, but this episode's estimates are relative to {self._mode!r}"
            )
        if center is not None:
            center = validate_vector(center, "center").copy()
        if rotation_covariance is not None:
            if rotation_std is not None:
                raise ValueError("give rotation_std or rotation_covariance, not both")
            covariance = _as_covariance(rotation_covariance, 3, np.eye(3), "rotation_covariance")
            if np.min(np.linalg.eigvalsh(covariance)) <= 0:
                raise ValueError("rotation_covariance must be positive definite")
        else:
            if rotation_std is None:
                rotation_std = self.rotation_noise
            elif not validate_real(rotation_std, "rotation_std (or None)", " of rad") > 0:
                raise ValueError(f"rotation_std must be a positive std in rad, got {rotation_std!r}")
            covariance = float(rotation_std) ** 2 * np.eye(3)
        self._mode = relative_to
        self._step += 1
        measurement = _Measurement(self._step, rot, observed_points, center, covariance)
        if not self.ready:
            return self._hold_back(measurement)
        deviation = _angle_deg(self._expected_rotation(), rot)
        if self.gate_deg is not None and deviation > self._gate():
            self._coast_filters()
            self.n_rejected += 1
            self._rejected_run.append(measurement)
            reason = f"estimate rejected: {deviation:.1f} deg from the predicted rotation"
            if self._try_relock():
                reason += f"; {self.consensus} rejected estimates agreed, re-locked onto them"
            return UpdateOutcome("rejected", deviation, reason)
        self._fuse(measurement)
        self._rejected_run.clear()
        self._confirmations += 1
        return UpdateOutcome("accepted", deviation)

    def coast(self) -> None:
        """Advance one control step on the filters' own prediction (a pose estimate failed).

        Before the spin is accepted it only records that this step had no estimate (the time base of
        later estimates).

        :raises RuntimeError: before :meth:`reset`.
        """
        self._require_reset()
        self._step += 1
        if self.ready:
            self._coast_filters()
        self.n_coasts += 1
        self.consecutive_coasts += 1

    # ------------------------------------------------------- gate and consensus
    def _gate(self) -> float:
        """The gate (deg) for this step's estimate: ``gate_deg``, widened by ``gate_rate_sigmas``."""
        if self.gate_rate_sigmas is None:
            return self.gate_deg
        elapsed = (self._step - self._last_fused_step) * self.dt
        sigma = float(np.sqrt(np.trace(self.spin_filter.covariance) / 3.0)) * elapsed
        return self.gate_deg + float(np.degrees(self.gate_rate_sigmas * sigma))

    def _expected_rotation(self) -> np.ndarray:
        """What the next estimate should be: the absolute orientation or the step rotation."""
        step = self.spin_filter.rotation_over(self.dt)
        return step @ self._fused if self._mode == "reset" else step

    def _rate_from(self, measurement: _Measurement, anchor: tuple[int, np.ndarray] | None) -> np.ndarray:
        """Angular velocity (rad/s) implied by one estimate: from the anchor (step, orientation) for
        absolute estimates, from the step rotation itself for ``"previous"``."""
        if self._mode == "previous":
            return log_map(measurement.rotation) / self.dt
        step0, orientation0 = anchor
        return log_map(measurement.rotation @ orientation0.T) / ((measurement.step - step0) * self.dt)

    def _agrees(self, measurement: _Measurement, omega: np.ndarray, anchor) -> bool:
        if self._mode == "previous":
            expected = exp_map(omega * self.dt)
        else:
            step0, orientation0 = anchor
            expected = exp_map(omega * (measurement.step - step0) * self.dt) @ orientation0
        return _angle_deg(expected, measurement.rotation) <= self.consensus_deg

    def _find_consensus(
        self, candidates: list[_Measurement], anchors: list[tuple[int, np.ndarray] | None]
    ) -> tuple[list[_Measurement], np.ndarray, tuple[int, np.ndarray] | None] | None:
        """The largest set of ``candidates`` (at least ``consensus``) agreeing with one constant-rate
        motion from one of ``anchors``: ``(supporters, angular velocity, anchor)``, or ``None``."""
        best = None
        for anchor in anchors:
            for seed in candidates:
                if anchor is not None and seed.step <= anchor[0]:
                    continue
                omega = self._rate_from(seed, anchor)
                if np.linalg.norm(omega) * self.dt > self.max_step:
                    # Faster than the predictor may assume: a flip seen as a rate (a half turn per step
                    # repeats itself every other step and would gather aliased support).
                    continue
                support = [m for m in candidates if self._agrees(m, omega, anchor)]
                if len(support) < self.consensus:
                    continue
                # The supporters' fitted rate is a better fit than the seed's alone, and every supporter
                # must agree with it too: a seed that is itself off can gather support the fit then
                # shows to be its own error (measured: a registration 14.9 deg off, the seed of a
                # consensus of two, agreed with a good one 7.4 deg from its rate and 11 deg from the fit).
                omega = self._consensus_rate(support, anchor)
                if not all(self._agrees(m, omega, anchor) for m in support):
                    continue
                if best is None or len(support) > len(best[0]):
                    best = (support, omega, anchor)
        return best

    def _consensus_rate(
        self, support: list[_Measurement], anchor: tuple[int, np.ndarray] | None
    ) -> np.ndarray:
        """The constant angular velocity (rad/s) that best explains ``support`` from ``anchor``: the
        least-squares fit of ``log(R_i R_0^T) = omega k_i dt + e_i``, each estimate weighted by its
        covariance ``cov(e_i)`` (for step rotations ``k_i = 1``).

        An unweighted mean let one registration 14.9 deg off across the spin axis, along a direction its
        view hardly pinned (rotation information 7 against 177 and 236), tilt the locked rate by 3.7 deg
        per step and lose the episode (measured: tracking experiment, seed 41004 at 3 rad/s, 0.071 m);
        weighted, the estimates that do pin that direction set it, and a later estimate, whose error is
        spread over more steps, counts for more."""
        information = np.zeros((3, 3))
        weighted = np.zeros(3)
        for measurement in support:
            if _is_anchor(measurement, anchor):
                continue
            elapsed = self.dt if anchor is None else (measurement.step - anchor[0]) * self.dt
            weight = elapsed**2 * np.linalg.inv(measurement.rotation_covariance)
            information += weight
            weighted += weight @ self._rate_from(measurement, anchor)
        return np.linalg.solve(information, weighted)

    def _anchors(self, measurements: list[_Measurement]) -> list[tuple[int, np.ndarray] | None]:
        """Where a constant-rate motion may start: the reset's identity for absolute estimates, and each
        estimate itself once there are enough of them (the rest may then be after a wrong lock, or
        beyond half a turn, where the rotation from the reset is ambiguous); ``None`` for step rotations."""
        if self._mode == "previous":
            return [None]
        anchors: list[tuple[int, np.ndarray] | None] = []
        if self.n_updates == 0:
            anchors.append((self._reference_step or 0, np.eye(3)))
        if self.relock_after is not None and len(measurements) >= self.relock_after:
            anchors += [(m.step, m.rotation) for m in measurements]
        return anchors

    def _hold_back(self, measurement: _Measurement) -> UpdateOutcome:
        self._pending.append(measurement)
        del self._pending[: -self._window]  # bounded work per step if the estimates never agree
        found = self._find_consensus(self._pending, self._anchors(self._pending))
        if found is None:
            return UpdateOutcome("pending")
        pending, self._pending = self._pending, []
        self._lock(*found)
        accepted = len(found[0])
        self.n_rejected += len(pending) - accepted
        status: UpdateStatus = "accepted" if any(measurement is m for m in found[0]) else "rejected"
        reason = "" if status == "accepted" else "estimate outvoted by the consensus of the first estimates"
        deviation = 0.0 if status == "accepted" else float("nan")
        return UpdateOutcome(status, deviation, reason, (accepted, len(pending) - accepted))

    def _try_relock(self) -> bool:
        """Re-lock onto the rejected run if ``consensus`` of its estimates agree among themselves."""
        if self.relock_after is None or len(self._rejected_run) < self.relock_after:
            return False
        run = self._rejected_run[-self.relock_after :]
        found = self._find_consensus(run, self._anchors(run))
        if found is None or not self._relock_plausible(*found):
            return False
        self._lock(*found)
        self._rejected_run = []
        self._confirmations = 0
        self.n_relocks += 1
        return True

    def _relock_plausible(
        self, support: list[_Measurement], omega: np.ndarray, anchor: tuple[int, np.ndarray] | None
    ) -> bool:
        """Whether a re-lock on ``omega`` from ``anchor`` stays within ``relock_max_deg`` of the coasted
        orientation now and within half of the spin rate (always, without ``relock_max_deg``)."""
        if self.relock_max_deg is None:
            return True
        rate = self.spin_filter.spin_rate
        # An unconfirmed lock (fewer than relock_after estimates through the gate since it) may have
        # the wrong rate: the first estimates of a view that hardly constrains the rotation agree on
        # almost no motion (measured: a 1 rad/s episode locked at 0.13 rad/s and refused every re-lock
        # onto the true rate). Its rate may change; its orientation stays limited (a symmetric copy).
        confirmed = self._confirmations >= self.relock_after
        if confirmed and abs(float(np.linalg.norm(omega)) - rate) > 0.5 * rate:
            self.n_relocks_refused += 1
            return False
        if anchor is None:  # step rotations: the orientation is not re-locked, only the rate
            return True
        step0, orientation0 = anchor
        relocked = exp_map(omega * (self._step - step0) * self.dt) @ orientation0
        if _angle_deg(relocked, self._fused) > self.relock_max_deg:
            self.n_relocks_refused += 1
            return False
        return True

    def _lock(
        self, support: list[_Measurement], omega: np.ndarray, anchor: tuple[int, np.ndarray] | None
    ) -> None:
        """Rebuild the filters on the agreeing estimates ``support``: from one step before the first
        of them (on the consensus motion ``omega`` from ``anchor``) to now, fusing ``support`` and
        coasting every other step."""
        if self._reference_step is not None and anchor is not None:
            # The estimates are rotations from the reference step: carried back to the reset on the
            # consensus rate, every one of them (and the anchor) is a rotation from the reset.
            carried = exp_map(omega * self._reference_step * self.dt)
            self._reference_orientation = carried
            self._reference_step = None
            anchor = (anchor[0], anchor[1] @ carried)
            for measurement in support:
                measurement.rotation = measurement.rotation @ carried
        first = min(m.step for m in support)
        if anchor is None:
            # Step rotations: the orientation before the first supporter is the composed one (the
            # reset's identity before the spin is accepted, the coasted one after), carried to that
            # step on the consensus rate.
            known_step = self._step if self.ready else 0
            orientation = exp_map(omega * (first - 1 - known_step) * self.dt) @ self._orientation
        else:
            step0, orientation0 = anchor
            orientation = exp_map(omega * (first - 1 - step0) * self.dt) @ orientation0
        by_step = {m.step: m for m in support}
        self._clear_filters()
        self._orientation = orientation
        self._fused = orientation.copy()
        self._fused_cov = np.full((3, 3), np.inf)  # the first supporter is taken as it is
        for step in range(first, self._step + 1):
            if step in by_step:
                self._fuse(by_step[step])
            else:
                self._coast_filters()
        self.consecutive_coasts = 0

    def _fuse(self, measurement: _Measurement) -> None:
        """Fuse one estimate that passed the gate (the pre-gate update of the paper's chain)."""
        rot = measurement.rotation
        self._last_fused_step = measurement.step
        if measurement.center is not None:
            self._move_center(measurement.center)
        if self._mode == "reset":
            previous = self._fused
            self._fuse_orientation(rot, measurement.rotation_covariance)
            # The step rotation between two absolute estimates: consecutive errors cancel when summed,
            # so the spin filter's running mean does not drift either. Filtered, the step between the
            # filtered orientations: a poor estimate's jump would otherwise pull the spin rate.
            rot, self._orientation = self._fused @ previous.T, rot
        else:
            self._orientation = rot @ self._orientation
            self._fused = self._orientation
        self.spin_filter.update(rot)
        if measurement.observed is not None:
            self._observed = measurement.observed - self._center
        else:
            # Dead reckoning: the designated points turned about the (current estimate of the) centre.
            self._observed = (self._points0 - self._center) @ self._fused.T

        if self.method == "ekf":
            self._update_ekf(self._observed)
        else:
            self._update_spin(self._observed)
        self.n_updates += 1
        self.consecutive_coasts = 0

    @property
    def filters_orientation(self) -> bool:
        """Whether the orientation is filtered (``orientation_noise`` or ``orientation_noise_share``)."""
        return self.orientation_noise is not None or self.orientation_noise_share is not None

    def _orientation_step_noise(self) -> float:
        """Standard deviation (rad) of one step's departure from the constant-spin motion."""
        noise = self.orientation_noise or 0.0
        if self.orientation_noise_share is not None:
            noise += self.orientation_noise_share * self.spin_filter.spin_rate * self.dt
        if self.orientation_rate_uncertainty:
            noise += float(np.sqrt(np.trace(self.spin_filter.covariance) / 3.0)) * self.dt
        return noise

    def _fuse_orientation(self, rotation: np.ndarray, covariance: np.ndarray) -> None:
        """One step of the orientation filter (``orientation_noise``): predict on the spin filter's rate
        (before it takes this estimate), then fuse ``rotation`` with covariance ``covariance`` (rad^2,
        world frame, left perturbation). With an isotropic covariance ``std^2 I`` this is the scalar
        filter; an anisotropic one (a registration that barely pins one direction) moves the orientation
        little along its weak direction."""
        if not self.filters_orientation:
            self._fused = rotation
            return
        step = self.spin_filter.rotation_over(self.dt)
        predicted = step @ self._fused
        if not np.all(np.isfinite(self._fused_cov)):
            self._fused = rotation
            self._fused_cov = covariance.copy()
            return
        prior = self._predicted_covariance(step)
        gain = np.linalg.solve((prior + covariance).T, prior.T).T  # prior @ inv(prior + covariance)
        self._fused = exp_map(gain @ log_map(rotation @ predicted.T)) @ predicted
        posterior = (np.eye(3) - gain) @ prior
        self._fused_cov = (posterior + posterior.T) / 2.0

    def _predicted_covariance(self, step: np.ndarray) -> np.ndarray:
        """The fused orientation's covariance carried over one ``step`` of the spin (a left error turns
        with the motion: ``exp(e) R -> exp(S e) S R``) plus the step's departure from it."""
        return step @ self._fused_cov @ step.T + self._orientation_step_noise() ** 2 * np.eye(3)

    def _coast_filters(self) -> None:
        """Advance the spin filter, the orientation and every point filter one step on the prediction."""
        self.spin_filter.coast()
        step = self.spin_filter.rotation_over(self.dt)
        self._orientation = step @ self._orientation
        if self._mode == "reset":
            self._fused = step @ self._fused
            if self.filters_orientation and np.all(np.isfinite(self._fused_cov)):
                self._fused_cov = self._predicted_covariance(step)
        else:
            self._fused = self._orientation
        self._observed = self._observed @ step.T
        for filt in self._filters:
            if isinstance(filt, _TurnEKF):
                filt.step(self.spin_filter.spin_rate)
            else:
                filt.F = step
                filt.predict()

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
            the filtered current positions. Any horizon up to :data:`MAX_HORIZON_STEPS` takes the same
            time: the ``"ekf"`` method iterates Eq. 18 in closed form (:meth:`_TurnEKF.motion_steps`).
        :raises RuntimeError: before the first :meth:`update`.
        :raises ValueError: for a horizon outside ``[0, MAX_HORIZON_STEPS]``.
        """
        self._require_ready("predict")
        steps = self.horizon_steps if horizon_steps is None else self._check_horizon(horizon_steps)
        if self.method == "ekf":
            e1, e2, normal = self._basis
            rate = self.spin_filter.spin_rate
            out = np.empty((len(self._filters), 3))
            for i, filt in enumerate(self._filters):
                state = _TurnEKF.motion_steps(filt.x, rate, self.dt, steps) if steps else filt.x
                out[i] = state[0, 0] * e1 + state[1, 0] * e2 + self._axial[i] * normal
        else:
            ahead = exp_map(self.spin_filter.angular_velocity * steps * self.dt)
            out = np.stack([filt.x[:, 0] for filt in self._filters]) @ ahead.T
        return out + self._center

    def predict_duration(self, seconds: float) -> np.ndarray:
        """Predicted target positions ``seconds`` ahead (rounded to whole control steps for ``"ekf"``).

        :raises ValueError: unless ``0 <= seconds <= MAX_HORIZON_STEPS * dt``.
        """
        seconds = validate_real(seconds, "seconds", " of s")
        if not 0 <= seconds <= MAX_HORIZON_STEPS * self.dt:
            raise ValueError(
                f"seconds must lie in [0, {MAX_HORIZON_STEPS * self.dt:g}] (at most MAX_HORIZON_STEPS = "
                f"{MAX_HORIZON_STEPS} control steps of {self.dt:g} s), got {seconds!r}"
            )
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
        """Rotation of the object since :meth:`reset`: the composed step estimates, the last accepted
        absolute estimate, or with ``orientation_noise`` the filtered one."""
        self._require_reset()
        return self._fused.copy()

    def update_center(self, center: np.ndarray) -> None:
        """Use a new estimate of the rotation centre (the filters' states are moved with it)."""
        self._require_reset()
        self._move_center(validate_vector(center, "center"))

    def predicted_orientation(self, steps: int = 1) -> np.ndarray:
        """Rotation since :meth:`reset` predicted ``steps`` control steps after the current one."""
        self._require_ready("predicted_orientation")
        return self.spin_filter.rotation_over(self._check_horizon(steps) * self.dt) @ self._fused

    @property
    def steps(self) -> int:
        """Control steps since :meth:`reset` (one per :meth:`update` or :meth:`coast`)."""
        return self._step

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
                f"TargetPredictor.{what} needs at least one rotation measurement accepted (the first "
                f"{self.consensus} estimates must agree): call update() first"
            )
