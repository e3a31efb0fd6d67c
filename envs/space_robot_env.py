"""``SpaceRobotDualArm-v0``: a free-floating dual-arm space manipulator reaching two goals (PyBullet)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium_robotics.core import GoalEnv

from sb3_cher.envs.core.pybullet_sim import PyBulletSim
from sb3_cher.envs.robots.dual_ur5 import NOMINAL_ARM_CONFIGURATION, DualUR5SpaceRobot
from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE, DualArmReach, joint_range_array
from sb3_cher.envs.validation import (
    flag,
    integer,
    positive_number,
    real_number,
    reset_options,
)

#: Observation layout: name -> slice of ``obs["observation"]``.
OBSERVATION_LAYOUT = {
    "joint_angles": slice(0, 12),
    "joint_velocities": slice(12, 24),
    "ee_positions": slice(24, 30),
    "base_position": slice(30, 33),
    "base_quaternion": slice(33, 37),
    "base_linear_velocity": slice(37, 40),
    "base_angular_velocity": slice(40, 43),
}
OBSERVATION_SIZE = 43
#: Most physics steps one ``step`` may take (``physics_freq / control_freq``): 1000 of them took 0.16 s
#: here (2-core machine shared with other jobs, 2026-12-15), so a lower control rate makes each step a
#: wait of seconds (``control_freq=1e-3`` at 240 Hz would be 240 000 physics steps).
MAX_SUBSTEPS = 1000


class SpaceRobotDualArmEnv(GoalEnv):
    """Two UR5 arms on a free-floating 400 kg cube satellite must each reach their own goal.

    ## Description

    The free-floating dual-arm space manipulator (FFDASM) of "A Learning System for Motion Planning
    of Free-Float Dual-Arm Space Manipulator towards Non-Cooperative Object" (Module I, Eqs. 2-9),
    simulated with PyBullet in zero gravity. The base (a 0.9452 m cube of 400 kg) is a free body:
    every arm motion moves and turns it (linear and angular momentum stay at zero). The two arms
    are UR5s (real kinematics, the authors' link masses) mounted on 10 kg plates on the base's
    +y (left arm) and -y (right arm) faces, reaching forward (+x). Physics runs at 240 Hz; one
    ``step`` is one 20 Hz control period (12 physics steps), so ``dt = 0.05`` s.

    ## Action Space

    ``Box(-1, 1, (12,), float32)``: desired joint speeds of the left arm (joints 1-6) then the right
    arm, as fractions of ``action_scale`` times the joint speed limits (2.0942 rad/s joints 1-3,
    3.14 rad/s joints 4-6). PyBullet's implicit velocity motors track them with torques bounded by
    150 N m (joints 1-3) and 28 N m (joints 4-6) (Eq. 6). Speeds are cut so that no joint passes
    +-pi. Non-finite actions or a wrong shape raise ``ValueError``; finite values outside [-1, 1]
    are clipped.

    ## Observation Space

    ``Dict`` with float32 entries, all positions in the world (inertial) frame whose origin is the
    base's initial centre:

    * ``observation`` (43,): joint angles (12, rad) ``[0:12]``, joint speeds (12, rad/s) ``[12:24]``,
      tool-tip positions left then right (6, m) ``[24:30]``, base position (3, m) ``[30:33]``, base
      orientation quaternion x, y, z, w with w >= 0 ``[33:37]``, base linear velocity (3, m/s)
      ``[37:40]`` and angular velocity (3, rad/s) ``[40:43]`` (see ``OBSERVATION_LAYOUT``);
    * ``achieved_goal`` (6,): both tool-tip positions (m);
    * ``desired_goal`` (6,): both goals (m).

    ## Rewards

    ``reward_type="sparse"`` (Eq. 7): 0 when both arms are within ``distance_threshold`` of their
    own goal, else -1. ``reward_type="dense"``: :math:`-(e_1 + e_2)` with :math:`e_i` the distance
    (m) of arm i's tool tip to its goal. ``compute_reward`` is vectorised over leading batch
    dimensions and equals the step reward; ``info["is_success"]`` uses the same per-arm test.

    ## Costs

    Eq. 8: :math:`c_t = \\varkappa \\, t \\, d_t`, with ``t`` the step index (1 for the first step)
    and :math:`d_t = \\|p_b^t - p_b^0\\| + \\theta(q_b^t, q_b^0)` the base's deviation from its initial
    pose: position error (m) plus attitude error angle (rad). Returned in ``info["cost"]``;
    ``compute_cost(achieved_goal, desired_goal, info)`` recomputes it for batches from
    ``info["base_deviation"]`` and ``info["step_index"]`` (the cost does not depend on the goal).

    ## Starting State

    Base at the origin, at rest, axes aligned with the world; arms at the nominal configuration
    :data:`NOMINAL_ARM_CONFIGURATION` (or, with ``random_start=True``, a random collision-free
    configuration nominal + U(-``start_joint_range``, ``start_joint_range``)). Goals: the tool-tip
    positions of a random collision-free configuration nominal + U(-``goal_joint_range``,
    ``goal_joint_range``) on the nominal base pose, so every goal is reachable.

    ## Episode End

    Never terminates (HER does not recompute dones). Truncates after 100 steps (5 s): the registered
    IDs leave this to gymnasium's ``TimeLimit`` (change it with ``gym.make(id, max_episode_steps=N)``),
    the bare class truncates itself after ``max_episode_steps`` and refuses a further ``step`` until
    ``reset``. Truncates at once if the physics produces a non-finite state (``info["physics_error"]``,
    the last finite observation is returned).

    ## Bad input

    Every argument is checked before the simulator starts: a string, NaN or bool where a number
    belongs, a non-integral pixel count, a flag that is not a bool, more than :data:`MAX_SUBSTEPS`
    physics steps per step, a ``reset`` option this env does not read, goals of mismatched shapes or
    with NaN in ``compute_reward``, and an ``info`` without the deviation and step index (or with NaN or
    negative ones) in ``compute_cost`` raise ``ValueError`` naming the argument; ``step``, ``reset`` and
    ``render`` after ``close`` raise ``RuntimeError``.

    ## Arguments

    :param reward_type: ``"sparse"`` or ``"dense"``.
    :param base_mass: base mass in kg (inertia scaled as a uniform cube).
    :param random_start: random collision-free start configuration instead of the nominal one.
    :param distance_threshold: per-arm success distance in m.
    :param cost_coef: :math:`\\varkappa` of Eq. 8.
    :param max_episode_steps: the env's own truncation (steps), or ``None`` to leave it to a
        ``TimeLimit`` wrapper (what the registered IDs do, so ``gym.make(id, max_episode_steps=N)``
        sets the episode length).
    :param action_scale: fraction of the joint speed limits that action 1.0 commands, in (0, 1].
    :param control_freq: control (``step``) rate in Hz.
    :param physics_freq: physics rate in Hz; must be an integer multiple of ``control_freq``.
    :param goal_joint_range: half-width (rad) of the goal configuration offsets, scalar or (12,).
    :param start_joint_range: half-width (rad) of the random start offsets (``random_start``).
    :param self_collision: simulate contact of the arms with the base and with each other and report it
        in ``info["collision"]``; with False the links pass through each other and it is always False.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param render_width: image width in pixels.
    :param render_height: image height in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    #: Keys ``reset(options=...)`` reads (none here); any other key is refused.
    reset_option_keys: tuple[str, ...] = ()

    def __init__(
        self,
        reward_type: str = "sparse",
        base_mass: float = 400.0,
        random_start: bool = False,
        distance_threshold: float = SUCCESS_DISTANCE,
        cost_coef: float = 0.1,
        max_episode_steps: int | None = 100,
        action_scale: float = 0.3,
        control_freq: float = 20.0,
        physics_freq: float = 240.0,
        goal_joint_range: float | Sequence[float] = 0.6,
        start_joint_range: float | Sequence[float] = 0.6,
        self_collision: bool = True,
        render_mode: str | None = None,
        render_width: int = 480,
        render_height: int = 360,
    ) -> None:
        self._init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        action_scale = real_number(action_scale, "action_scale")
        if not 0 < action_scale <= 1:
            raise ValueError(f"action_scale must be in (0, 1], got {action_scale!r}")
        if max_episode_steps is not None:
            max_episode_steps = integer(max_episode_steps, "max_episode_steps (or None)", minimum=1)
        control_freq = positive_number(control_freq, "control_freq", " of Hz")
        physics_freq = positive_number(physics_freq, "physics_freq", " of Hz")
        substeps = physics_freq / control_freq
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(
                f"physics_freq ({physics_freq}) must be an integer multiple of control_freq ({control_freq})"
            )
        if round(substeps) > MAX_SUBSTEPS:
            raise ValueError(
                f"physics_freq / control_freq = {round(substeps)} physics steps per step; at most "
                f"{MAX_SUBSTEPS} are allowed (control_freq {control_freq} Hz is too low)"
            )
        base_mass = positive_number(base_mass, "base_mass", " of kg")
        random_start = flag(random_start, "random_start")
        self_collision = flag(self_collision, "self_collision")
        render_width = integer(render_width, "render_width", minimum=1)
        render_height = integer(render_height, "render_height", minimum=1)
        start_range = joint_range_array(start_joint_range, "start_joint_range")

        self.render_mode = render_mode
        self.random_start = bool(random_start)
        self.start_joint_range = start_range
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.action_scale = float(action_scale)
        self.sim = PyBulletSim(physics_freq, int(round(substeps)), render_width, render_height)
        self.robot = DualUR5SpaceRobot(self.sim, base_mass=base_mass, self_collision=self_collision)
        self.nominal_joint_angles = np.tile(NOMINAL_ARM_CONFIGURATION, 2)
        self.task = DualArmReach(
            self.robot,
            self.nominal_joint_angles,
            reward_type=reward_type,
            distance_threshold=distance_threshold,
            cost_coef=cost_coef,
            goal_joint_range=goal_joint_range,
        )
        self._max_speeds = self.action_scale * self.robot.joint_velocity_limits

        self.action_space = spaces.Box(-1.0, 1.0, shape=(12,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, shape=(OBSERVATION_SIZE,), dtype=np.float32),
                "achieved_goal": spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32),
                "desired_goal": spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32),
            }
        )
        self._step_index = 0
        self._initial_base_position = np.zeros(3)
        self._initial_base_orientation = np.array([0.0, 0.0, 0.0, 1.0])
        self._last_obs: dict[str, np.ndarray] | None = None
        self._physics_failed = False
        self._goal_markers: list[int] | None = None
        self._joint_angles = self.nominal_joint_angles.copy()
        self._closed = False

    # ------------------------------------------------------------------ properties
    @property
    def dt(self) -> float:
        """Simulated seconds of one ``step`` (one control period)."""
        return self.sim.dt

    @property
    def bullet_client(self):
        """The PyBullet client (``pybullet_utils.bullet_client.BulletClient``) of this env."""
        return self.sim.bullet_client

    @property
    def robot_id(self) -> int:
        """PyBullet body id of the robot (base link -1 is the satellite)."""
        return self.robot.robot_id

    @property
    def goal(self) -> np.ndarray:
        """Current goals (6,): left arm then right arm, world frame (m)."""
        return self.task.goal

    @property
    def distance_threshold(self) -> float:
        """Per-arm distance (m) of the sparse reward and of ``info["is_success"]``."""
        return self.task.distance_threshold

    def set_distance_threshold(self, value: float) -> None:
        """Change the reward's and the success test's per-arm distance (m), e.g. for a curriculum
        (:class:`sb3_cher.training.ThresholdCurriculumCallback`)."""
        self.task.distance_threshold = positive_number(value, "distance_threshold", " of m")

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the robot (base at the origin, at rest) and sample new goals with ``self.np_random``.

        :param options: ``None`` or a dict with keys of :attr:`reset_option_keys` (none for this env).
        :raises ValueError: on options that are not a dict or have a key this env does not read.
        :raises RuntimeError: after :meth:`close`.
        """
        self._require_open("reset")
        reset_options(options, self.reset_option_keys, type(self).__name__)
        super().reset(seed=seed)
        self.task.reset(self.np_random)
        if self.random_start:
            start = self.task.sample_configuration(self.np_random, self.start_joint_range)
        else:
            start = self.nominal_joint_angles
        self.robot.reset_base()
        self.robot.set_joint_angles(start)
        # stop the motors from replaying the last command of the previous episode
        self.robot.set_joint_velocity_targets(np.zeros(12), self.dt)
        self._initial_base_position, self._initial_base_orientation = self.robot.get_base_pose()
        self._step_index = 0
        self._physics_failed = False
        obs, _ = self._observe()
        self._last_obs = obs
        return obs, {"is_success": float(self.task.is_success(obs["achieved_goal"], obs["desired_goal"]))}

    def step(self, action: np.ndarray):
        """Apply 12 normalised joint-speed commands for one control period ``dt``."""
        self._require_open("step")
        action = self._validate_action(action)
        if self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        if self.max_episode_steps is not None and self._step_index >= self.max_episode_steps:
            raise RuntimeError(
                f"the episode was truncated after max_episode_steps={self.max_episode_steps} steps; "
                "call reset()"
            )
        if self._physics_failed:
            raise RuntimeError("the physics failed in this episode (see info['physics_error']); call reset()")
        self.robot.set_joint_velocity_targets(action * self._max_speeds, self.dt, self._joint_angles)
        self.sim.step()
        self._step_index += 1
        obs, torques = self._observe()
        info: dict[str, Any] = {}
        truncated = self.max_episode_steps is not None and self._step_index >= self.max_episode_steps
        if not (np.isfinite(obs["observation"]).all() and np.isfinite(torques).all()):
            self._physics_failed = True
            info["physics_error"] = "non-finite robot state after stepSimulation"
            obs = self._last_obs
            torques = np.zeros(12)  # the applied torques are unknown: report none rather than NaN
            truncated = True
        self._last_obs = obs
        base_position = obs["observation"][OBSERVATION_LAYOUT["base_position"]]
        base_orientation = obs["observation"][OBSERVATION_LAYOUT["base_quaternion"]]
        deviation = self.task.base_deviation_scalar(
            base_position, base_orientation, self._initial_base_position, self._initial_base_orientation
        )
        # one distance computation serves success, reward and info; compute_reward runs the same code
        # (the observations are finite here, so the step skips compute_reward's checks)
        e1, e2 = self.task.distances_unchecked(obs["achieved_goal"], obs["desired_goal"])
        reward, success = self.task.step_outcome(e1, e2)
        info.update(
            is_success=success,
            e1=float(e1),
            e2=float(e2),
            base_deviation=deviation,
            step_index=self._step_index,
            cost=self.task.cost_scalar(deviation, self._step_index),
            collision=self.robot.in_collision(),
            joint_torques=torques,
        )
        return obs, reward, False, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None):
        """Eq. 7 (sparse) or the dense reward, vectorised over leading batch dims of (..., 6) goals."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any):
        """Eq. 8 cost for batches, from ``info["base_deviation"]`` and ``info["step_index"]``."""
        return self.task.compute_cost(achieved_goal, desired_goal, info)

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None):
        """Always False: reaching the goals does not end the episode."""
        shape = np.shape(achieved_goal)[:-1]
        return False if shape == () else np.zeros(shape, dtype=bool)

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None):
        """Always False: the goals never truncate an episode (the time limit does)."""
        shape = np.shape(achieved_goal)[:-1]
        return False if shape == () else np.zeros(shape, dtype=bool)

    def render(self) -> np.ndarray | None:
        """An RGB image of the base, the arms and the goals (red: left, green: right), TinyRenderer."""
        if self.render_mode != "rgb_array":
            return None
        self._require_open("render")
        if self._goal_markers is None:
            # created lazily, visual only (no collision, no mass), so training never pays for them
            self._goal_markers = [
                self.sim.create_marker(0.03, (0.9, 0.1, 0.1, 1.0)),
                self.sim.create_marker(0.03, (0.1, 0.8, 0.1, 1.0)),
            ]
        for marker, goal in zip(self._goal_markers, self.task.goal.reshape(2, 3)):
            self.sim.set_marker_position(marker, goal)
        return self.sim.render()

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent; the env cannot be used afterwards)."""
        if getattr(self, "sim", None) is not None:
            self.sim.close()
        self._closed = True

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        # A PyBullet client cannot be pickled: pickle the constructor arguments and rebuild.
        return {"init_kwargs": self._init_kwargs}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["init_kwargs"])

    # ------------------------------------------------------------------ helpers
    def _require_open(self, what: str) -> None:
        if getattr(self, "_closed", False):
            raise RuntimeError(f"{what}() on a closed {type(self).__name__}: make a new env")

    def _validate_action(self, action: Any) -> np.ndarray:
        if type(action) is np.ndarray and action.shape == (12,) and action.dtype.kind == "f":
            # the common case (a policy's float array): the checks below without the conversions
            if not np.isfinite(action).all():
                raise ValueError(f"action must be finite, got {action}")
            return np.clip(action.astype(np.float64, copy=False), -1.0, 1.0)
        try:
            array = np.asarray(action)
        except (TypeError, ValueError) as error:  # a ragged list
            raise ValueError(f"action must be 12 numbers, got {action!r}") from error
        if array.dtype.kind not in "iuf":  # a complex action would lose its imaginary part
            raise ValueError(f"action must be 12 numbers of a real dtype, got {array.dtype}: {action!r:.100}")
        action = array.astype(np.float64, copy=False)
        if action.shape != (12,):
            raise ValueError(f"action must have shape (12,), got shape {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action}")
        return np.clip(action, -1.0, 1.0)

    def _observe(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        angles, speeds, torques = self.robot.get_joint_states()
        self._joint_angles = angles
        tips = self.robot.get_ee_positions().reshape(6)
        base_position, base_orientation = self.robot.get_base_pose()
        if base_orientation[3] < 0:  # q and -q are the same rotation; keep w >= 0 for continuity
            base_orientation = -base_orientation
        linear, angular = self.robot.get_base_velocity()
        observation = np.concatenate([angles, speeds, tips, base_position, base_orientation, linear, angular])
        obs = {
            "observation": observation.astype(np.float32),
            "achieved_goal": tips.astype(np.float32),
            "desired_goal": self.task.goal.astype(np.float32),
        }
        return obs, torques
