"""Model-based controller for ``SpaceRobotDualArm-v0``: resolved rates on the generalized Jacobian."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sb3_cher.controllers.generalized_jacobian import (
    ClearanceModel,
    FreeFloatingKinematics,
    FreeFloatingTerms,
)
from sb3_cher.envs.core.pybullet_sim import PyBulletSim
from sb3_cher.envs.robots.dual_ur5 import DualUR5SpaceRobot
from sb3_cher.envs.space_robot_env import OBSERVATION_LAYOUT, OBSERVATION_SIZE

JACOBIAN_TYPES = ("generalized", "fixed_base")
_GOAL_SIZE = 6


def damped_least_squares(jacobian: np.ndarray, velocity: np.ndarray, damping: float) -> np.ndarray:
    """Joint speeds :math:`J^T (J J^T + \\lambda^2 I)^{-1} v` that best realise ``velocity``.

    Finite for any Jacobian, singular ones included: its norm is at most :math:`\\|v\\| / (2 \\lambda)`
    (each singular value :math:`\\sigma` is inverted as :math:`\\sigma / (\\sigma^2 + \\lambda^2)`).

    :param jacobian: (m, n) task Jacobian.
    :param velocity: (m,) desired task velocity.
    :param damping: :math:`\\lambda > 0`, in the task's units per joint unit.
    """
    regularised = jacobian @ jacobian.T + damping**2 * np.eye(jacobian.shape[0])
    # J J^T + lambda^2 I is symmetric positive definite: a solve, never an explicit inverse
    return jacobian.T @ np.linalg.solve(regularised, velocity)


class JacobianController:
    """Damped-least-squares resolved-rate control of both tool tips on the free-floating generalized Jacobian.

    Each step it computes the world-frame generalized Jacobian :math:`J^*` (6, 12) of both tool tips
    (Eq. 4, base reaction included; see :mod:`sb3_cher.controllers.generalized_jacobian`) at the observed
    joint angles and base attitude, and commands

    .. math::

        \\dot q = J^{*T} (J^* J^{*T} + \\lambda^2 I)^{-1} \\left( K (g - x_e) - v_{drift} \\right),

    with :math:`g - x_e` both arms' goal errors (m), :math:`K` the gain (1/s), :math:`\\lambda` the
    damping (m) that keeps :math:`\\dot q` bounded near singular configurations, and :math:`v_{drift}`
    the tool-tip velocity caused by any momentum the system already has (zero when it started at
    rest). :math:`\\dot q` is then scaled down as a whole, so that no joint exceeds the env's speed
    bound ``action_scale * joint_velocity_limits`` (the policy's bound) while both tips keep their
    straight-line directions, and normalised to the env's action in [-1, 1].

    **Clearance**: a goal close to the satellite can make the minimum-norm solution fold a wrist onto
    the base (measured: 7 of 1,000 episodes touched it and ended up to 0.049 m short). Each arm link
    from the forearm to wrist 3 that comes within ``clearance`` of the satellite adds one row
    :math:`n^T J^*_p \\dot q = K (c - d)` to the least-squares problem, asking its distance :math:`d`
    (along the normal :math:`n`, at the closest point :math:`p`) to grow back to the clearance
    :math:`c`. Far from the satellite the law is exactly the one above.

    **Model-based**: it uses the simulator's own model of the robot (kinematics, inertia and collision
    shapes, through PyBullet's ``calculateJacobian``, ``calculateMassMatrix`` and ``getClosestPoints``
    on a private copy of the robot built like ``env.unwrapped.robot``) and the full state in the
    observation (joint angles and speeds, tool tips, base attitude and velocity). The learned
    methods have neither the model nor the dynamics, so it is a reference, not a competitor. It
    never steps or reads the env it was built from, so it may drive any env of the same robot (e.g.
    the separate one :func:`sb3_cher.evaluation.evaluate` creates); a base mass changed on the env
    after construction is not seen.

    It has the Stable-Baselines3 ``predict`` interface, so it can stand in for a trained model
    (``sb3-cher eval --model jacobian``).

    :param env: a ``SpaceRobotDualArm`` env (wrappers allowed; ``env.unwrapped`` is used) whose robot
        model, control period and action scaling the controller uses.
    :param gain: :math:`K` in 1/s; ``None`` uses ``0.5 / env.dt``, which removes half of the remaining
        error per control step (fast, and without overshoot since :math:`K \\, dt < 1`).
    :param damping: :math:`\\lambda` in m; bounds the joint speeds near singular configurations.
    :param jacobian: ``"generalized"`` (momentum-aware :math:`J^*`) or ``"fixed_base"`` (:math:`J_m`,
        the arms' Jacobian as if the base were fixed in space: the ablation of the base reaction, for
        the tips' rows; the clearance rows keep the base reaction).
    :param compensate_drift: subtract the tool-tip drift caused by the system's current momentum.
    :param clearance: distance (m) to the satellite below which arm links are pushed away; 0 disables.
    """

    def __init__(
        self,
        env: gym.Env,
        gain: float | None = None,
        damping: float = 0.05,
        jacobian: str = "generalized",
        compensate_drift: bool = True,
        clearance: float = 0.05,
    ) -> None:
        unwrapped = getattr(env, "unwrapped", env)
        required = ("bullet_client", "robot_id", "robot", "dt", "action_scale")
        missing = [name for name in required if not hasattr(unwrapped, name)]
        if missing:
            raise TypeError(
                f"JacobianController needs a SpaceRobotDualArm env; "
                f"{type(unwrapped).__name__} lacks {missing}"
            )
        if jacobian not in JACOBIAN_TYPES:
            raise ValueError(f"jacobian must be one of {JACOBIAN_TYPES}, got {jacobian!r}")
        dt = float(unwrapped.dt)
        if gain is None:
            gain = 0.5 / dt
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"gain must be a positive number of 1/s, got {gain!r}")
        if not (np.isfinite(damping) and damping > 0):
            raise ValueError(f"damping must be a positive number of m, got {damping!r}")
        if not (np.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"clearance must be a non-negative distance in m, got {clearance!r}")
        robot = unwrapped.robot
        self.gain = float(gain)
        self.damping = float(damping)
        self.jacobian = jacobian
        self.compensate_drift = bool(compensate_drift)
        self.dt = dt
        #: joint speed (rad/s) that action 1.0 commands, per joint: the env's (and the policy's) bound
        self.max_joint_speeds = float(unwrapped.action_scale) * np.asarray(
            robot.joint_velocity_limits, dtype=float
        )
        self.clearance = float(clearance)
        # A private copy of the robot model: the clearance queries teleport it, and the controller
        # then never touches (or depends on) the state of the env it was built from.
        self._model = DualUR5SpaceRobot(PyBulletSim(), base_mass=robot.base_mass, self_collision=True)
        self.kinematics = FreeFloatingKinematics(
            self._model.sim,
            self._model.robot_id,
            self._model.arm_joint_indices.reshape(-1),
            self._model.ee_link_indices,
        )
        # forearm to wrist 3 of each arm (the tool-tip link has no collision shape; the shoulder and
        # upper arm sit next to the arm's own base link by construction)
        moving_links = [
            link
            for arm, joints in zip(self._model.arm_link_indices, self._model.arm_joint_indices)
            for link in sorted(arm)
            if link >= joints[2] and link not in self._model.ee_link_indices
        ]
        self.clearance_model = ClearanceModel(
            self.kinematics, moving_links, sorted(self._model.base_link_indices)
        )
        self.observation_space = env.observation_space
        self.action_space = env.action_space

    # ------------------------------------------------------------------ SB3 interface
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Return the normalised joint-speed action for one observation or a batch of them.

        :param observation: the env's observation dict (``observation`` (43,), ``achieved_goal`` (6,),
            ``desired_goal`` (6,)), or a batch of them with one leading dimension (as a ``VecEnv`` gives).
        :param state: unused (no recurrent state), kept for SB3 compatibility.
        :param episode_start: unused.
        :param deterministic: unused: the controller is deterministic.
        :return: ``(action, None)``: float32 actions in [-1, 1], shape (12,) or (n_envs, 12).
        :raises ValueError: for a missing key, a wrong shape or a non-finite value.
        """
        state_vector, achieved, desired = self._validate(observation)
        if state_vector.ndim == 1:
            return self._act(state_vector, achieved, desired), None
        actions = np.stack([self._act(*row) for row in zip(state_vector, achieved, desired)])
        return actions, None

    def close(self) -> None:
        """Disconnect the private PyBullet client of the robot model (idempotent)."""
        self._model.sim.close()

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Shorthand for ``predict(observation)[0]``."""
        return self.predict(observation)[0]

    # ------------------------------------------------------------------ control law
    def terms(self, state_vector: np.ndarray) -> FreeFloatingTerms:
        """Momentum and Jacobian terms at the state in one ``observation["observation"]`` vector (43,)."""
        return self.kinematics.terms(
            state_vector[OBSERVATION_LAYOUT["joint_angles"]],
            state_vector[OBSERVATION_LAYOUT["base_quaternion"]],
        )

    def joint_speeds(
        self, state_vector: np.ndarray, achieved_goal: np.ndarray, desired_goal: np.ndarray
    ) -> np.ndarray:
        """Commanded joint speeds (12,) in rad/s, within the env's bound (the un-normalised action)."""
        terms = self.terms(state_vector)
        if self.jacobian == "generalized":
            jacobian = terms.generalized_jacobian()
        else:
            jacobian = terms.fixed_base_jacobian()
        desired_tip_velocity = self.gain * (desired_goal - achieved_goal)
        if self.compensate_drift:
            momentum = terms.base_momentum(
                state_vector[OBSERVATION_LAYOUT["joint_velocities"]],
                state_vector[OBSERVATION_LAYOUT["base_linear_velocity"]],
                state_vector[OBSERVATION_LAYOUT["base_angular_velocity"]],
            )
            desired_tip_velocity = desired_tip_velocity - terms.drift_velocity(momentum)
        if self.clearance > 0:
            # arm points closer than `clearance` to the satellite: add rows asking their distance
            # to grow back to the clearance, solved together with the tips' motion
            rows, distances = self.clearance_model.constraints(
                state_vector[OBSERVATION_LAYOUT["joint_angles"]], terms.base_reaction, self.clearance
            )
            if len(distances):
                jacobian = np.vstack([jacobian, rows])
                desired_tip_velocity = np.concatenate(
                    [desired_tip_velocity, self.gain * (self.clearance - distances)]
                )
        speeds = damped_least_squares(jacobian, desired_tip_velocity, self.damping)
        # one common scale for all joints: the tips keep their directions and arrive together
        overshoot = np.max(np.abs(speeds) / self.max_joint_speeds)
        if overshoot > 1.0:
            speeds = speeds / overshoot
        return speeds

    def _act(self, state_vector: np.ndarray, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        action = self.joint_speeds(state_vector, achieved, desired) / self.max_joint_speeds
        # the scaling above already bounds it; the clip only absorbs rounding at exactly 1.0
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _validate(observation: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not hasattr(observation, "keys"):
            raise ValueError(
                "observation must be the env's dict with keys 'observation', 'achieved_goal', "
                "'desired_goal', "
                f"got {type(observation).__name__}"
            )
        missing = [key for key in ("observation", "achieved_goal", "desired_goal") if key not in observation]
        if missing:
            raise ValueError(f"observation dict lacks {missing}")
        arrays = []
        for key, size in (
            ("observation", OBSERVATION_SIZE),
            ("achieved_goal", _GOAL_SIZE),
            ("desired_goal", _GOAL_SIZE),
        ):
            try:
                value = np.asarray(observation[key], dtype=np.float64)
            except (TypeError, ValueError) as error:
                raise ValueError(f"observation[{key!r}] must be numeric, got {observation[key]!r}") from error
            if value.ndim not in (1, 2) or value.shape[-1] != size:
                raise ValueError(
                    f"observation[{key!r}] must have shape ({size},) or (n_envs, {size}), got {value.shape}"
                )
            if not np.all(np.isfinite(value)):
                raise ValueError(f"observation[{key!r}] contains NaN or infinite values: {value}")
            arrays.append(value)
        if len({a.shape[:-1] for a in arrays}) != 1:
            raise ValueError(f"observation entries disagree on the batch shape: {[a.shape for a in arrays]}")
        quaternion = arrays[0][..., OBSERVATION_LAYOUT["base_quaternion"]]
        if np.any(np.abs(np.linalg.norm(quaternion, axis=-1) - 1.0) > 1e-3):
            raise ValueError(
                f"the base quaternion in observation[33:37] is not a unit quaternion: {quaternion}"
            )
        return arrays[0], arrays[1], arrays[2]
