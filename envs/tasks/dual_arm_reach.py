"""Dual-arm reaching task: goal sampling (reachable by construction), Eq. 7 reward, Eq. 8 cost."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_cher.envs.robots.dual_ur5 import DualUR5SpaceRobot
from sb3_cher.envs.validation import goal_pair, integer, non_negative_number, positive_number, real_array

REWARD_TYPES = ("sparse", "dense")
#: The paper's success radius (m): an arm succeeds when its tool tip is this close to its goal (Eq. 7).
#: The one definition of the number: the env's default ``distance_threshold``, the evaluation's and
#: the experiments' success and accuracy tests import it.
SUCCESS_DISTANCE = 0.05


def quaternion_angle(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between unit quaternions (x, y, z, w), over leading dims."""
    dot = np.abs(np.sum(np.asarray(quat_a) * np.asarray(quat_b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def joint_range_array(value: float | Sequence[float], name: str) -> np.ndarray:
    """Validate a joint-offset half-width (rad): a scalar or 12 values in [0, pi]; return it as (12,)."""
    try:
        array = real_array(value, name)
    except ValueError as error:
        raise ValueError(f"{name} must be a number or 12 numbers of rad, got {value!r}") from error
    if array.shape not in ((), (12,)):
        raise ValueError(
            f"{name} must be a scalar or have 12 values (one per joint), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)) or np.any(array < 0) or np.any(array > np.pi):
        raise ValueError(f"{name} must lie in [0, pi] rad, got {value!r}")
    return np.broadcast_to(array, (12,)).copy()


def _info_values(info: Any, key: str, batch_shape: tuple[int, ...]) -> np.ndarray:
    """Read ``key`` from one info dict, a dict of arrays, or an array/list of info dicts, as
    ``batch_shape`` float64 values (one per goal pair, or one value for the whole batch).

    :raises ValueError: when ``info`` is missing, lacks ``key``, holds something other than real
        numbers, or has a number of entries that is neither 1 nor the batch's.
    """
    if info is None:
        raise ValueError(f"info is needed to compute this quantity (it reads info[{key!r}])")
    try:
        if isinstance(info, Mapping):
            raw = info[key]
        else:
            flat = np.asarray(info, dtype=object).reshape(-1)
            if not all(isinstance(item, Mapping) for item in flat):
                raise ValueError(f"info must be a dict or a sequence of info dicts, got {info!r:.200}")
            raw = [item[key] for item in flat]
    except KeyError:
        raise ValueError(
            f"info lacks {key!r}: compute_cost reads info['base_deviation'] and info['step_index'], "
            "which step() writes into every info dict"
        ) from None
    try:
        values = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"info[{key!r}] must hold numbers, got {raw!r:.200}") from error
    batch_size = int(np.prod(batch_shape))
    if values.size == batch_size:
        return values.reshape(batch_shape).copy()
    if values.size == 1:
        return np.full(batch_shape, float(values.reshape(-1)[0]))
    raise ValueError(
        f"info holds {values.size} values of {key!r} for a batch of {batch_size} goal pairs "
        f"(shape {batch_shape}); give one per pair"
    )


class DualArmReach:
    """Each arm must bring its tool tip within ``distance_threshold`` of its own goal.

    Goals are the tool-tip positions of random collision-free joint configurations
    :math:`q_0 + U(-r, r)` computed on the nominal base pose (base at the origin), so every goal is
    reachable. Override :meth:`sample_goal` to change the workspace.

    :param robot: the dual-arm robot.
    :param reward_type: ``"sparse"`` (Eq. 7: 0 if both arms are within the threshold, else -1) or
        ``"dense"`` (:math:`-(e_1 + e_2)` in m).
    :param distance_threshold: per-arm success distance in m.
    :param cost_coef: :math:`\\varkappa` of Eq. 8 (per m or rad of base deviation, per step index).
    :param goal_joint_range: half-width :math:`r` (rad) of the joint offsets of goal configurations,
        a scalar or one value per joint (12,).
    :param nominal_joint_angles: :math:`q_0`, (12,) rad.
    :param max_goal_tries: rejection-sampling attempts for a collision-free goal configuration.
    """

    def __init__(
        self,
        robot: DualUR5SpaceRobot,
        nominal_joint_angles: np.ndarray,
        reward_type: str = "sparse",
        distance_threshold: float = SUCCESS_DISTANCE,
        cost_coef: float = 0.1,
        goal_joint_range: float | Sequence[float] = 0.6,
        max_goal_tries: int = 100,
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        distance_threshold = positive_number(distance_threshold, "distance_threshold", " of m")
        cost_coef = non_negative_number(cost_coef, "cost_coef")
        max_goal_tries = integer(max_goal_tries, "max_goal_tries", minimum=1)
        joint_range = joint_range_array(goal_joint_range, "goal_joint_range")
        self.robot = robot
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        self.cost_coef = float(cost_coef)
        self.goal_joint_range = joint_range
        self.nominal_joint_angles = np.asarray(nominal_joint_angles, dtype=np.float64).copy()
        self.max_goal_tries = int(max_goal_tries)
        self.goal = np.zeros(6)

    # ------------------------------------------------------------------ goals
    def sample_configuration(self, np_random: np.random.Generator, joint_range: np.ndarray) -> np.ndarray:
        """A random collision-free configuration :math:`q_0 + U(-r, r)` within the joint limits.

        Teleports the robot (see :meth:`DualUR5SpaceRobot.tip_positions_at`).

        :raises RuntimeError: when ``max_goal_tries`` draws all collide.
        """
        lower, upper = self.robot.joint_lower_limits, self.robot.joint_upper_limits
        for _ in range(self.max_goal_tries):
            q = np.clip(
                self.nominal_joint_angles + np_random.uniform(-joint_range, joint_range), lower, upper
            )
            _, collides = self.robot.tip_positions_at(q)
            if not collides:
                return q
        raise RuntimeError(f"no collision-free configuration in {self.max_goal_tries} draws")

    def sample_goal(self, np_random: np.random.Generator) -> np.ndarray:
        """Both goals (6,): tool tips of a random collision-free configuration on the nominal base pose."""
        q = self.sample_configuration(np_random, self.goal_joint_range)
        tips, _ = self.robot.tip_positions_at(q)
        return tips.reshape(6)

    def reset(self, np_random: np.random.Generator) -> None:
        """Draw new goals (teleports the robot; the env resets it afterwards)."""
        self.goal = self.sample_goal(np_random)

    # ------------------------------------------------------------------ reward / success
    @staticmethod
    def arm_distances(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-arm distances :math:`e_1, e_2` (m) over leading batch dims of (..., 6) arrays.

        :raises ValueError: on goals that are not finite real (..., 6) arrays of one shape (or one
            of them a single (6,) goal), see :func:`sb3_cher.envs.validation.goal_pair`.
        """
        return DualArmReach.distances_unchecked(*goal_pair(achieved_goal, desired_goal, 6))

    @staticmethod
    def distances_unchecked(achieved: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`arm_distances` of goals known to be finite (..., 6) arrays of one shape (the env's own
        observations, every step), without the checks."""
        delta = np.asarray(achieved, dtype=np.float64) - np.asarray(desired, dtype=np.float64)
        delta = delta.reshape(*delta.shape[:-1], 2, 3)
        distances = np.sqrt((delta * delta).sum(axis=-1))
        return distances[..., 0], distances[..., 1]

    def step_outcome(self, e1: float, e2: float) -> tuple[float, float]:
        """``(reward, success)`` of one step as plain floats, equal to :meth:`reward_from_distances` and
        :meth:`success_from_distances` of the same distances (numpy on scalars costs microseconds)."""
        e1, e2 = float(e1), float(e2)
        success = 1.0 if (e1 <= self.distance_threshold and e2 <= self.distance_threshold) else 0.0
        return (success - 1.0 if self.reward_type == "sparse" else -(e1 + e2)), success

    def success_from_distances(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """1.0 where both per-arm distances are within the threshold, else 0.0."""
        return ((e1 <= self.distance_threshold) & (e2 <= self.distance_threshold)).astype(np.float64)

    def reward_from_distances(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """Eq. 7 (sparse: success - 1) or the dense :math:`-(e_1 + e_2)` from per-arm distances."""
        if self.reward_type == "sparse":
            return self.success_from_distances(e1, e2) - 1.0
        return -(e1 + e2)

    def is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """1.0 where both arms are within the threshold of their own goal, else 0.0."""
        return self.success_from_distances(*self.arm_distances(achieved_goal, desired_goal))

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None
    ) -> np.ndarray:
        """Eq. 7 (sparse: success - 1) or the dense :math:`-(e_1 + e_2)`, over leading batch dims."""
        return self.reward_from_distances(*self.arm_distances(achieved_goal, desired_goal))

    # ------------------------------------------------------------------ cost
    @staticmethod
    def base_deviation(
        base_position: np.ndarray,
        base_orientation: np.ndarray,
        initial_position: np.ndarray,
        initial_orientation: np.ndarray,
    ) -> np.ndarray:
        """:math:`d = \\|p_b - p_b^0\\| + \\angle(q_b, q_b^0)`: metres plus radians of base pose deviation."""
        position_error = np.linalg.norm(np.asarray(base_position) - np.asarray(initial_position), axis=-1)
        return position_error + quaternion_angle(base_orientation, initial_orientation)

    @staticmethod
    def base_deviation_scalar(
        base_position: np.ndarray,
        base_orientation: np.ndarray,
        initial_position: np.ndarray,
        initial_orientation: np.ndarray,
    ) -> float:
        """:meth:`base_deviation` for one pose, in plain floats (it runs every step)."""
        (px, py, pz), (ix, iy, iz) = np.asarray(base_position).tolist(), np.asarray(initial_position).tolist()
        dx, dy, dz = px - ix, py - iy, pz - iz
        qa, qb = np.asarray(base_orientation).tolist(), np.asarray(initial_orientation).tolist()
        dot = abs(sum(a * b for a, b in zip(qa, qb)))
        return math.sqrt(dx * dx + dy * dy + dz * dz) + 2.0 * math.acos(min(1.0, dot))

    def cost_from_deviation(self, deviation: np.ndarray, step_index: np.ndarray) -> np.ndarray:
        """Eq. 8: :math:`c_t = \\varkappa \\, t \\, d_t`."""
        return (
            self.cost_coef
            * np.asarray(step_index, dtype=np.float64)
            * np.asarray(deviation, dtype=np.float64)
        )

    def cost_scalar(self, deviation: float, step_index: int) -> float:
        """:meth:`cost_from_deviation` for one step, in plain floats."""
        return self.cost_coef * float(step_index) * float(deviation)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Batch Eq. 8 cost from ``info["base_deviation"]`` and ``info["step_index"]``.

        The cost depends on the base pose and the time step only, not on the goals, so relabelled
        goals (HER) keep their original cost; the goals fix only the batch shape.

        :param info: one info dict, a dict of arrays, or an array of info dicts (as HER stores them).
        """
        e1, _ = self.arm_distances(achieved_goal, desired_goal)
        batch_shape = np.shape(e1)
        deviation = _info_values(info, "base_deviation", batch_shape)
        step_index = _info_values(info, "step_index", batch_shape)
        # A NaN or negative deviation or step index would come back as a NaN or negative cost.
        if not (np.isfinite(deviation).all() and (deviation >= 0).all()):
            shown = deviation.reshape(-1)[:8]
            raise ValueError(f"info['base_deviation'] must be finite and >= 0 (m plus rad), got {shown}")
        if not (np.isfinite(step_index).all() and (step_index >= 0).all()):
            shown = step_index.reshape(-1)[:8]
            raise ValueError(f"info['step_index'] must be a step count >= 0, got {shown}")
        return self.cost_from_deviation(deviation, step_index)
