"""``SpaceRobotDualArmTracking-v0``: both arms track target points on a spinning satellite.

The paper's Section 8: a failed satellite spins about an axis the controller does not know; each
control step its scan goes to a :class:`~sb3_cher.tracking.TargetTracker` (pose estimator,
keyframes, spin centre, predictor and gate), and the predicted target positions become the
``desired_goal`` that a goal-conditioned reaching policy (the pretrained CHER policy) follows.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from sb3_cher.common.so3 import log_map
from sb3_cher.envs.sensors.lidar import LidarConfig, LidarSensor, ScanDropout, check_returns
from sb3_cher.envs.space_robot_env import SpaceRobotDualArmEnv
from sb3_cher.envs.tasks.spinning_satellite import SpinningSatellite
from sb3_cher.envs.validation import (
    integer,
    non_negative_number,
    number_in_range,
    positive_number,
    real_array,
    real_number,
)
from sb3_cher.tracking.predictor import PREDICTION_METHODS, TargetPredictor
from sb3_cher.tracking.spinning_object import PAPER_TARGET_RADIUS, SpinningObject
from sb3_cher.tracking.tracker import GroundTruthEstimator, TargetTracker, TrackerStep

ROTATION_SOURCES = ("true", "estimator", "icp")
CENTER_SOURCES = ("true", "estimated")
#: The env's innovation gate (deg). Chosen on the demo's episode (seed 0, 1.77 rad/s, LiDAR views,
#: none of the tracking experiment's seeds): once a turn the LiDAR sees a grasp plate face-on, a
#: nearly planar view after which ICP returned estimates 6-8 deg off; a 30 deg gate let them through
#: and they became keyframes (orientation error 8 deg for the rest of the episode), 5 deg rejects them
#: (1.2-1.9 deg). Good estimates are within about 1 deg of the prediction, flips 180 deg off.
TRACKING_GATE_DEG = 5.0
#: Rejections in a row after which the env's predictor may re-lock (``TargetPredictor(relock_after=)``):
#: with the tight gate, one wrong estimate that got through shifts the prediction enough to reject the
#: good ones after it; measured on the same episode, 10 kept them out for 10 steps, 4 for 4.
TRACKING_RELOCK_AFTER = 4
#: The most a re-lock may move the env's predictor from its coasted orientation (deg;
#: ``TargetPredictor(relock_max_deg=)``): the satellite is nearly symmetric under quarter turns, and a
#: run of well-fitting registrations of a copy 90 deg off re-locked onto it (measured on 2026-12-15:
#: seed 4004 at 2.0 rad/s 0.403 m, seed 5000 at 2.5 rad/s 0.488 m); the re-locks it is there for, after
#: one wrong estimate got through the 5 deg gate, move it a few degrees.
TRACKING_RELOCK_MAX_DEG = 30.0
#: Agreeing first estimates the env's predictor waits for (``TargetPredictor(consensus=)``). At 3 rad/s
#: the satellite turns 8.6 deg per step and registrations against the first scan degrade within a few
#: steps (fit 0.91, 0.74, 0.59 at steps 1-3 of a development episode, seed 200, none of the
#: experiment's): waiting for 3 let a quarter-turn copy win at step 10, 2 locked at step 3 (0.5 deg).
#: A flip among the first estimates is no candidate motion: seen as a rate it is a half turn over the
#: steps since the reset, beyond ``max_step_deg`` (45 deg per step) for the first 4 steps.
TRACKING_CONSENSUS = 2
#: ``"lidar"``: ray-cast partial views from the servicer's LiDAR; ``"full_surface"``: the paper's idealised
#: uniform samples of the whole surface.
SCAN_MODES = ("lidar", "full_surface")
#: Fewer points than this in a scan count as a failed pose estimate (as in ``sb3_cher.perception``).
MIN_CLOUD_POINTS = 16


class SpaceRobotDualArmTrackingEnv(SpaceRobotDualArmEnv):
    """The dual-arm space robot tracking two target points on a spinning satellite.

    ## Description

    :class:`~sb3_cher.envs.space_robot_env.SpaceRobotDualArmEnv` with a failed satellite in front of
    the robot: a cubic bus with two booms ending in grasp plates and an antenna (see
    :meth:`SpinningObject.satellite <sb3_cher.tracking.SpinningObject.satellite>`). It spins at a
    constant rate about a fixed axis through its centre; one target point on each plate (left arm:
    the ``+y`` plate) moves on a circle of radius ``target_radius`` (0.15 m, the paper's) about that
    axis. The satellite is a visual PyBullet body in the robot's client (``render()`` shows it) with
    no collision shape, so it never touches the arms; its collision boxes live only in the LiDAR's
    private ray-casting client.

    The spinning satellite is a task, :attr:`satellite`
    (:class:`~sb3_cher.envs.tasks.spinning_satellite.SpinningSatellite`): it owns the placement,
    each episode's motion and the moving goal (the true target positions). The env keeps the scene
    (the satellite's body, posed every step), the sensor and the reward.

    **Placement.** The reaching policy only knows the goals its reach task samples (tool tips of
    random joint configurations around the nominal one). At construction the task draws
    ``workspace_samples`` such goals with a fixed seed and centres each arm's target circle on that
    arm's mean goal: the satellite's centre is the midpoint of the two circle centres (0.431 m from
    the centre of the base's front face with the default robot), its nominal spin axis the line through
    them (7.9 deg from the ``y`` axis), and the circles lie inside the region where goals were
    trained.

    **Each step**, after the physics: the satellite moves to its pose at the new time; it is scanned
    (``scan``: the LiDAR's partial view, or ``cloud_points`` surface samples with ``cloud_noise``);
    the tracker registers the scan against its keyframes with the ``rotation_source``'s estimator,
    its predictor fuses the rotation since the first scan (or coasts on a dropout or a rejected
    estimate) and predicts the targets ``prediction_horizon`` steps ahead; these become
    ``obs["desired_goal"]``. The target positions designated at ``t = 0``
    are known (the grasp points chosen on the first scan); after that only rotation estimates are
    used, unless ``target_observation_noise`` is set.

    ## Sensor model

    ``scan="lidar"`` (default): a LiDAR (:class:`~sb3_cher.envs.sensors.LidarSensor`) at the centre
    of the base's front face, moving with the free-floating base, its boresight aimed at the
    satellite's nominal centre; a 150 x 100 deg field of view scanned by a uniform ray grid (the
    finest within 800 rays: 34 x 23 rays at 4.55 deg), 3 m range, Gaussian range noise of 0.002 m
    along each ray (``lidar_config`` changes any of these). Each ray returns the first point of the
    satellite it meets: a self-occluded partial view, ``(N, 3)`` world-frame points only (255-379
    per scan, median 284, measured by ``python -m sb3_cher.envs.sensors.measure``); the perception
    side estimates normals with :attr:`sensor_position` as the viewpoint. Fewer than ``min_returns``
    (16) returns is a dropout (:class:`~sb3_cher.envs.sensors.ScanDropout`): the estimate fails and
    the predictor coasts. ``scan="full_surface"``: the paper's idealised clouds, ``cloud_points``
    points uniform over the whole surface with exact normals and noise ``cloud_noise``. See
    ``docs/envs/space_robot_tracking.md``.

    ## Action Space, Observation Space, Costs

    As in ``SpaceRobotDualArm-v0``; only ``desired_goal`` differs: the *predicted* target positions
    (left arm then right arm, m).

    ## Rewards

    Computed against the *true* target positions (the env's ``task.goal`` holds them), so that
    ``info["e1"]``, ``info["e2"]`` and ``info["is_success"]`` measure real tracking error.

    ## Info

    Besides the base env's keys: ``true_targets`` (6,), ``predicted_targets`` (6,),
    ``estimate_failed`` (bool), ``estimate_error`` (the reason, or ``""``), ``num_coasts``,
    ``orientation_error_deg`` (estimated vs true rotation since ``t = 0``), ``spin_rate_true``,
    ``spin_axis_true`` (3,), ``spin_rate_estimate``, ``spin_axis_estimate`` (3,; NaN before the
    first estimate), ``time`` (s), ``sensor_position`` (3,; NaN with ``scan="full_surface"``),
    ``scan_points`` (points in the last scan); what the tracker did this step (``estimate_status``,
    ``estimate_source``, ``estimate_fitness``) and its counts since the reset (``network_calls``,
    ``icp_estimates``, ``network_estimates``, ``rejected_estimates``, ``dropouts``, ``keyframes``,
    ``loop_closures``, ``reanchors``: first scans replaced as the anchor, ``keyframes_refused``: by the
    ``keyframe_model_deg`` check).

    ## Starting State

    The robot as in ``SpaceRobotDualArm-v0``. Each episode the task tilts the spin axis by up to
    ``axis_tilt_deg`` from the nominal one in a random direction, draws the spin direction, the spin
    rate (unless set) and the initial angle: the controller is never told the axis.

    ## Episode End

    Never terminates; truncates after ``max_episode_steps`` (default 200 steps, 10 s).

    ## Arguments

    :param spin_rate: spin rate (rad/s; its sign sets the direction); ``None`` draws
        ``|spin_rate|`` uniformly from ``spin_rate_range`` and a random direction each episode.
        ``reset(options={"spin_rate": w, "axis": n})`` overrides both for one episode.
    :param spin_rate_range: range of drawn spin rates (rad/s); the paper's is 0.5-2.5.
    :param axis_tilt_deg: largest tilt (deg) of the episode's spin axis from the nominal one.
    :param target_radius: radius of the target circles (m).
    :param rotation_source: the pose estimator the env's :class:`~sb3_cher.tracking.TargetTracker`
        registers each scan with (against keyframes, ICP started from the predicted rotation; see
        ``sb3_cher.tracking.tracker``), default ``"icp"``:
        ``"true"``: :class:`~sb3_cher.tracking.tracker.GroundTruthEstimator`, the simulator's rotation
        between the two scans times a random rotation of ``rotation_noise_deg`` degrees (isolates
        prediction and policy from perception);
        ``"estimator"``: ``pose_estimator``, by default the learned
        ``sb3_cher.perception.PoseEstimator.pretrained(method="hybrid")`` (ICP from the prediction,
        the network when that fit is poor), with a network-first twin for re-acquisition;
        ``"icp"``: ``PoseEstimator(method="symmetric_icp")``, symmetric point-to-plane ICP alone.
    :param rotation_noise_deg: noise angle of the ``"true"`` source (deg).
    :param pose_estimator: for ``"estimator"``: any object with
        ``estimate(cloud_a, cloud_b, init=None, viewpoint=None)`` returning ``rotation``,
        ``translation``, ``fitness``, ``source`` and ``network_calls`` (as
        :meth:`sb3_cher.perception.PoseEstimator.estimate`).
    :param estimate_gate_deg: the predictor's innovation gate (``TargetPredictor(gate_deg=...)``): an
        estimate farther than this from the predicted rotation is rejected (the filters coast);
        ``None`` accepts every estimate once the first ones agree. Default
        :data:`TRACKING_GATE_DEG`.
    :param prediction_method: ``"spin"`` (default, the better predictor in
        ``benchmarks/results/prediction_accuracy.md``) or ``"ekf"`` (the paper's Eqs. 18-20).
    :param prediction_horizon: steps ahead the desired goals are predicted (1: the paper's).
    :param predictor_kwargs: extra :class:`~sb3_cher.tracking.TargetPredictor` arguments (noise
        covariances, consensus).
    :param tracker_kwargs: extra :class:`~sb3_cher.tracking.TargetTracker` arguments (keyframe
        spacing and fitness, re-acquisition).
    :param cloud_points: points per scan with ``scan="full_surface"``.
    :param cloud_noise: standard deviation (m) of the point noise with ``scan="full_surface"``.
    :param scan: ``"lidar"`` (the servicer's LiDAR, see *Sensor model*) or ``"full_surface"``.
    :param lidar_config: the LiDAR's :class:`~sb3_cher.envs.sensors.LidarConfig` or a dict of its
        fields (``scan="lidar"`` only; ``None``: the defaults).
    :param frame_drop_probability: probability that a scan is dropped (a failed pose estimate; the
        predictor coasts and ``info["estimate_failed"]`` is set), on top of the LiDAR's own dropouts.
    :param target_observation_noise: if set (m), the predictor also observes the true target
        positions plus this Gaussian noise each step (the paper's Section 7.2 assumption).
    :param center_source: the spin centre given to the predictor: ``"true"`` (the satellite's centre
        of mass, assumed known) or ``"estimated"`` (from the registrations' rigid transforms,
        ``t = (I - R) c``, by :class:`~sb3_cher.tracking.center.TransformCenterEstimator`; a partial
        view's centroid moves with what is visible).
    :param workspace_samples: goals drawn to place the target circles.
    :param max_episode_steps: episode length in steps.
    :param kwargs: arguments of :class:`~sb3_cher.envs.space_robot_env.SpaceRobotDualArmEnv`.
    """

    #: Keys ``reset(options=...)`` reads: this episode's spin rate (rad/s, signed) and axis (3,).
    reset_option_keys: tuple[str, ...] = ("spin_rate", "axis")

    def __init__(
        self,
        spin_rate: float | None = None,
        spin_rate_range: tuple[float, float] = (0.5, 2.5),
        axis_tilt_deg: float = 10.0,
        target_radius: float = PAPER_TARGET_RADIUS,
        rotation_source: str = "icp",
        rotation_noise_deg: float = 0.0,
        pose_estimator: Any = None,
        estimate_gate_deg: float | None = TRACKING_GATE_DEG,
        prediction_method: str = "spin",
        prediction_horizon: int = 1,
        predictor_kwargs: dict[str, Any] | None = None,
        tracker_kwargs: dict[str, Any] | None = None,
        cloud_points: int = 256,
        cloud_noise: float = 0.002,
        scan: str = "lidar",
        lidar_config: LidarConfig | dict[str, Any] | None = None,
        frame_drop_probability: float = 0.0,
        target_observation_noise: float | None = None,
        center_source: str = "estimated",
        workspace_samples: int = 256,
        max_episode_steps: int = 200,
        **kwargs: Any,
    ) -> None:
        init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "__class__", "kwargs")}
        init_kwargs.update(kwargs)
        # Every argument of this class is checked before the simulator and the robot are built.
        if rotation_source not in ROTATION_SOURCES:
            raise ValueError(
                f"unknown rotation_source {rotation_source!r}; valid choices: {ROTATION_SOURCES}"
            )
        if center_source not in CENTER_SOURCES:
            raise ValueError(f"unknown center_source {center_source!r}; valid choices: {CENTER_SOURCES}")
        if prediction_method not in PREDICTION_METHODS:
            raise ValueError(
                f"unknown prediction_method {prediction_method!r}; valid choices: {PREDICTION_METHODS}"
            )
        if scan not in SCAN_MODES:
            raise ValueError(f"unknown scan {scan!r}; valid choices: {SCAN_MODES}")
        if scan != "lidar" and lidar_config is not None:
            raise ValueError(f"lidar_config is used only with scan='lidar', got scan={scan!r}")
        if spin_rate is not None:
            real_number(spin_rate, "spin_rate", " of rad/s")  # its bound needs dt: the task checks it
        spin_range = real_array(spin_rate_range, "spin_rate_range")
        if spin_range.shape != (2,):
            raise ValueError(f"spin_rate_range must be (low, high) in rad/s, got {spin_rate_range!r}")
        real_number(axis_tilt_deg, "axis_tilt_deg", " of deg")
        positive_number(target_radius, "target_radius", " of m")
        rotation_noise_deg = non_negative_number(rotation_noise_deg, "rotation_noise_deg", " of deg")
        if estimate_gate_deg is not None:
            estimate_gate_deg = positive_number(estimate_gate_deg, "estimate_gate_deg (or None)", " of deg")
        prediction_horizon = integer(prediction_horizon, "prediction_horizon", minimum=0)
        for name, value in (("predictor_kwargs", predictor_kwargs), ("tracker_kwargs", tracker_kwargs)):
            if value is not None and not isinstance(value, Mapping):
                raise ValueError(f"{name} must be a dict of keyword arguments or None, got {value!r}")
        cloud_points = integer(cloud_points, "cloud_points", minimum=MIN_CLOUD_POINTS)
        cloud_noise = non_negative_number(cloud_noise, "cloud_noise", " of m")
        frame_drop_probability = number_in_range(frame_drop_probability, "frame_drop_probability", 0, 1)
        if target_observation_noise is not None:
            target_observation_noise = non_negative_number(
                target_observation_noise, "target_observation_noise (or None)", " of m"
            )
        integer(workspace_samples, "workspace_samples", minimum=1)
        if pose_estimator is not None and not callable(getattr(pose_estimator, "estimate", None)):
            raise TypeError(
                "pose_estimator must have an estimate(cloud_a, cloud_b, init=None, viewpoint=None) method"
            )
        super().__init__(max_episode_steps=max_episode_steps, **kwargs)
        self._init_kwargs = init_kwargs  # pickling rebuilds this class with these arguments
        lidar_config = LidarConfig.coerce(lidar_config) if scan == "lidar" else None

        self.rotation_source = rotation_source
        self.rotation_noise = np.deg2rad(float(rotation_noise_deg))
        self.pose_estimator = pose_estimator
        self.estimate_gate_deg = estimate_gate_deg
        self.prediction_method = prediction_method
        self.prediction_horizon = prediction_horizon
        self.tracker_kwargs = dict(tracker_kwargs or {})
        # Predictor arguments given inside tracker_kwargs (as the tracking experiment's --tracker JSON
        # does) join the env's own instead of reaching TargetTracker twice.
        nested = self.tracker_kwargs.pop("predictor_kwargs", None) or {}
        if not isinstance(nested, Mapping):
            raise ValueError(f"tracker_kwargs['predictor_kwargs'] must be a dict, got {nested!r}")
        self.predictor_kwargs = {
            "gate_deg": estimate_gate_deg,
            "relock_after": TRACKING_RELOCK_AFTER,
            "relock_max_deg": TRACKING_RELOCK_MAX_DEG,
            "consensus": TRACKING_CONSENSUS,
            **dict(nested),
            **dict(predictor_kwargs or {}),
        }
        self.cloud_points = int(cloud_points)
        self.cloud_noise = float(cloud_noise)
        self.frame_drop_probability = float(frame_drop_probability)
        self.target_observation_noise = target_observation_noise
        self.center_source = center_source
        # Fail at construction, not at the first step, on bad predictor and tracker settings.
        TargetPredictor(self.dt, self.prediction_horizon, prediction_method, **self.predictor_kwargs)

        # The task: the satellite's placement, its motion each episode and its moving goal.
        self.satellite = SpinningSatellite(
            self.task, self.dt, spin_rate, spin_rate_range, axis_tilt_deg, target_radius, workspace_samples
        )
        self._object_body = self._create_object_body(self.object)
        self.scan_mode = scan
        # The base starts at the origin with the world's axes, so the nominal centre is also its position
        # in the base frame, where the sensor is aimed.
        self.sensor: LidarSensor | None = (
            None if lidar_config is None else LidarSensor(lidar_config, self.object.boxes, self.object_center)
        )
        self._last_scan_returns = 0
        self._prediction_markers: list[int] | None = None
        self._global_estimator: Any = None
        self._local_estimator: Any = None
        self._make_tracker(GroundTruthEstimator())  # validates tracker_kwargs now
        self.tracker: TargetTracker | None = None
        self._last_step: TrackerStep | None = None
        self._predicted = np.zeros(6)

    # ----------------------------------------------------------------- set-up
    @property
    def object(self) -> SpinningObject:
        """The satellite's ground-truth motion in this episode (owned by the task, :attr:`satellite`)."""
        return self.satellite.object

    @property
    def circle_centers(self) -> np.ndarray:
        """(2, 3) centres of the nominal target circles (left arm first), in the trained workspace."""
        return self.satellite.circle_centers

    @property
    def object_center(self) -> np.ndarray:
        """(3,) the satellite's centre (m, world frame)."""
        return self.satellite.object_center

    @property
    def nominal_axis(self) -> np.ndarray:
        """(3,) the spin axis before each episode's tilt."""
        return self.satellite.nominal_axis

    @property
    def spin_rate(self) -> float | None:
        """The fixed spin rate (rad/s, signed), or ``None`` if each episode draws one."""
        return self.satellite.spin_rate

    def _create_object_body(self, obj: SpinningObject) -> int:
        boxes = obj.boxes
        # Silver bus, blue booms and plates, orange antenna: distinct from the robot's golden base.
        colours = (
            [[0.6, 0.6, 0.65, 1.0]] + [[0.25, 0.35, 0.85, 1.0]] * (len(boxes) - 2) + [[0.95, 0.5, 0.1, 1.0]]
        )
        # No collision shape and no mass: the satellite is seen, never touched, and not simulated.
        return self.sim.create_visual_boxes(boxes, colours)

    def _place_object(self, t: float) -> None:
        quat = Rotation.from_matrix(self.object.orientation(t)).as_quat()  # x, y, z, w
        self.sim.set_base_pose(self._object_body, self.object.center.tolist(), quat.tolist())

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the robot, draw the satellite's spin and start a new predictor.

        :param options: optional ``"spin_rate"`` (rad/s, signed) and ``"axis"`` (3,) for this episode.
        """
        obs, info = super().reset(seed=seed, options=options)
        self.satellite.reset(self.np_random, options)
        self._place_object(0.0)
        targets = self.object.target_positions(0.0)
        self.task.goal = self.satellite.goal(0.0)
        estimator = self._pose_estimator()
        if isinstance(estimator, GroundTruthEstimator):
            estimator.bind(self.object.relative_rotation, self.object.center, self.np_random)
        self.tracker = self._make_tracker(estimator)
        first_scan = self._scan(0.0, allow_drop=False)
        self._stamp(first_scan, 0.0)
        self.tracker.reset(first_scan, targets, 0.0, viewpoint=self.sensor_position)
        self._last_step = None
        self._predicted = targets.reshape(6).copy()
        obs["desired_goal"] = self._predicted.astype(np.float32)
        info.update(self._tracking_info(0.0, failed=False, reason=""))
        info.update(self._sensor_info())
        return obs, info

    def step(self, action: np.ndarray):
        """One control step: the arms move, the satellite turns, the targets are re-predicted."""
        t = (self._step_index + 1) * self.dt
        # Rewards, e1, e2 and success of the base env are computed against the true targets at t.
        self.task.goal = self.satellite.goal(t)
        obs, reward, terminated, truncated, info = super().step(action)
        self._place_object(t)
        failed, reason = self._perceive(t)
        obs["desired_goal"] = self._predicted.astype(np.float32)
        info.update(self._tracking_info(t, failed, reason))
        info.update(self._sensor_info())
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------- perception
    def _scan(self, t: float, allow_drop: bool = True) -> np.ndarray:
        """The scan of the satellite at time ``t``: ``(N, 3)`` LiDAR points (``scan="lidar"``) or ``(N, 6)``
        idealised surface samples with exact normals (``scan="full_surface"``), world frame.

        :param allow_drop: apply ``frame_drop_probability`` (the first scan of an episode never drops).
        :raises ScanDropout: if the scan is dropped or has too few points (the estimate fails).
        """
        rng = self.np_random
        if self.sensor is None:
            cloud = self.object.sample_surface(t, self.cloud_points, self.cloud_noise, rng)
        else:
            base_position, base_orientation = self.robot.get_base_pose()
            cloud = self.sensor.cast(
                base_position, base_orientation, self.object.center, self.object.orientation(t), rng
            ).points
        self._last_scan_returns = len(cloud)
        if allow_drop and rng.random() < self.frame_drop_probability:
            kept = MIN_CLOUD_POINTS // 4  # the sensor returned almost nothing
            self._last_scan_returns = min(kept, len(cloud))
            raise ScanDropout(
                f"scan dropped (frame_drop_probability): {self._last_scan_returns} points returned, "
                f"at least {MIN_CLOUD_POINTS} needed",
                self._last_scan_returns,
                MIN_CLOUD_POINTS,
            )
        if self.sensor is not None:
            check_returns(len(cloud), self.sensor.config.min_returns, self.sensor.num_rays)
        return cloud

    @property
    def sensor_position(self) -> np.ndarray | None:
        """(3,) world position of the LiDAR now (the viewpoint of its scans, e.g. to orient estimated
        normals), or ``None`` with ``scan="full_surface"``."""
        if self.sensor is None:
            return None
        return self.sensor.world_pose(*self.robot.get_base_pose())[0]

    def _sensor_info(self) -> dict[str, Any]:
        position = self.sensor_position
        return {
            "sensor_position": np.full(3, np.nan) if position is None else position,
            "scan_points": self._last_scan_returns,
        }

    def _pose_estimator(self) -> Any:
        """The estimator object of ``rotation_source`` (built once; torch only when needed)."""
        if self.rotation_source == "true":
            if not isinstance(self.pose_estimator, GroundTruthEstimator):
                self.pose_estimator = GroundTruthEstimator(np.degrees(self.rotation_noise))
        elif self.pose_estimator is None:
            from sb3_cher.perception.estimator import PoseEstimator

            if self.rotation_source == "estimator":
                # Without the hybrid's polish (POLISH_REFINEMENT): the loop's settings were chosen and
                # its 900 episodes measured without it, and on the development seeds 300-304 it left
                # the means as they were (0.016-0.028 m; 2.0 rad/s 0.020 -> 0.022) and moved the worst
                # seeds by -0.003 to +0.006 m (docs/modules/perception.md, "The polish").
                self.pose_estimator = PoseEstimator.pretrained(method="hybrid", polish_config=None)
                # Re-acquisition asks the network first (the cascade would accept ICP from the
                # identity, which fits a quarter-turn symmetric copy of the satellite as well).
                self._global_estimator = PoseEstimator(
                    method="hybrid", model=self.pose_estimator.model, cascade_fitness=None, polish_config=None
                )
                # Once the spin is accepted, ICP from the prediction (see TargetTracker's local_estimator).
                self._local_estimator = PoseEstimator(method="symmetric_icp")
            else:
                self.pose_estimator = PoseEstimator(method="symmetric_icp")
        return self.pose_estimator

    def _make_tracker(self, estimator: Any) -> TargetTracker:
        kwargs = {
            "global_estimator": self._global_estimator,
            "local_estimator": self._local_estimator,
            **self.tracker_kwargs,
        }
        return TargetTracker(
            estimator,
            self.dt,
            self.prediction_horizon,
            self.prediction_method,
            center=self.object_center if self.center_source == "true" else None,
            predictor_kwargs=self.predictor_kwargs,
            **kwargs,
        )

    def _stamp(self, cloud: np.ndarray, t: float) -> None:
        if isinstance(self.pose_estimator, GroundTruthEstimator):
            self.pose_estimator.stamp(cloud, t)  # the "true" source looks the scan's time up

    @property
    def predictor(self) -> TargetPredictor | None:
        """The tracker's :class:`~sb3_cher.tracking.TargetPredictor` (``None`` before the first reset)."""
        return None if self.tracker is None else self.tracker.predictor

    def _perceive(self, t: float) -> tuple[bool, str]:
        """Scan, and let the tracker turn the scan into predicted targets."""
        dropout = ""
        try:
            cloud = self._scan(t)
        except ScanDropout as error:  # a real sensor failure: the tracker coasts
            cloud, dropout = None, str(error)
        else:
            self._stamp(cloud, t)
        observed = None
        if self.target_observation_noise is not None:
            truth = self.object.target_positions(t)
            observed = truth + self.np_random.normal(scale=self.target_observation_noise, size=truth.shape)
        step = self.tracker.update(cloud, t, viewpoint=self.sensor_position, observed_points=observed)
        self._last_step = step
        self._predicted = step.predicted_targets.reshape(6)
        return step.status in ("rejected", "coasted"), dropout or step.reason

    def _tracking_info(self, t: float, failed: bool, reason: str) -> dict[str, Any]:
        """What the tracker did this step and its counters, with the ground truth for the errors (in
        ``info`` only: none of it reaches the tracker)."""
        predictor = self.predictor
        true_rotation = self.object.relative_rotation(0.0, t)
        ready = predictor.ready
        step = self._last_step
        counters = self.tracker.counters()
        return {
            "estimate_status": "reset" if step is None else step.status,
            "estimate_source": "" if step is None else step.source,
            "estimate_fitness": float("nan") if step is None else step.fitness,
            "network_calls": counters["network_calls"],
            "icp_estimates": counters["icp_estimates"],
            "network_estimates": counters["network_estimates"],
            "rejected_estimates": counters["rejected"],
            "dropouts": counters["dropouts"],
            "keyframes": counters["keyframes"],
            "loop_closures": counters["loop_closures"],
            "reanchors": counters["reanchors"],
            "keyframes_refused": counters["keyframes_refused"],
            "time": t,
            "true_targets": self.object.target_positions(t).reshape(6),
            "predicted_targets": self._predicted.copy(),
            "estimate_failed": failed,
            "estimate_error": reason,
            "num_coasts": predictor.n_coasts,
            "orientation_error_deg": float(
                np.degrees(np.linalg.norm(log_map(predictor.orientation @ true_rotation.T)))
            ),
            "spin_rate_true": abs(self.object.spin_rate),
            "spin_axis_true": self.object.axis * np.sign(self.object.spin_rate or 1.0),
            "spin_rate_estimate": predictor.spin_rate if ready else float("nan"),
            "spin_axis_estimate": (
                predictor.axis if ready and predictor.axis is not None else np.full(3, np.nan)
            ),
        }

    # -------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:
        """RGB image: robot, satellite, true targets (red: left, green: right), predictions (yellow)."""
        if self.render_mode == "rgb_array":
            if self._prediction_markers is None:
                self._prediction_markers = [
                    # half the size of the true targets' markers: a good prediction shows as a
                    # yellow dot inside the red / green one
                    self.sim.create_marker(0.015, (1.0, 0.85, 0.0, 1.0))
                    for _ in range(2)
                ]
            for marker, goal in zip(self._prediction_markers, self._predicted.reshape(2, 3)):
                self.sim.set_marker_position(marker, goal)
        return super().render()

    def close(self) -> None:
        """Disconnect the PyBullet clients: the robot's and the LiDAR's private one."""
        if getattr(self, "sensor", None) is not None:
            self.sensor.close()
        super().close()
