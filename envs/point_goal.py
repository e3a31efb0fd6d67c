"""A tiny constrained goal environment for fast tests of constrained goal-conditioned RL.

A point moves in the plane towards a goal while a costly disc lies on the direct path, so a policy
that ignores the cost crosses the disc and a cost-aware policy takes a slightly longer detour. It is
to :class:`~sb3_cher.cher.CHER` what SB3's ``BitFlippingEnv`` is to HER: a few hundred episodes are
enough to learn it, and each step is pure NumPy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cher.envs.continuing_goal_env import ContinuingGoalEnv
from sb3_cher.envs.validation import (
    goal_pair,
    non_negative_number,
    positive_number,
    real_array,
    reset_options,
)


class ConstrainedPointGoalEnv(ContinuingGoalEnv):
    r"""A 2-D point that must reach goals while a costly disc lies on the direct path.

    ## Description

    The agent controls the velocity of a point in the square arena :math:`[-1, 1]^2`. Every episode
    starts on the left of the arena and samples a goal on the right; a disc of radius
    ``hazard_radius`` centred on ``hazard_center`` (the origin by default) lies between the two, so
    the straight path crosses it. Each step inside the disc costs 1 (``info["cost"]``), the
    reward is goal-based and sparse, so the environment has a real reward/cost trade-off: a detour
    around the disc costs a few extra steps of reward and saves several units of cost.

    The cost, like the base-attitude cost of the paper's space robot (Eq. 8), depends only on the
    state, not on the goal: a transition relabelled with another goal keeps its cost.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the velocity of the point in x and y, scaled by ``max_speed``
    (distance per step). The point is clipped to the arena.

    ## Observation Space

    A ``Dict`` with

    - ``observation``: ``Box(-1, 1, (2,))``, the position of the point;
    - ``achieved_goal``: ``Box(-1, 1, (2,))``, the position of the point;
    - ``desired_goal``: ``Box(-1, 1, (2,))``, the goal position.

    ## Rewards

    ``reward_type="sparse"`` (default): ``-1`` while the point is farther than ``distance_threshold``
    from the goal, ``0`` once within. ``reward_type="dense"``: the negative Euclidean distance.
    :meth:`compute_reward` and :meth:`compute_cost` accept batches, as HER relabelling requires.

    ## Starting State

    The point starts uniformly in :math:`[-0.9, -0.7] \times [-0.2, 0.2]`; the goal is uniform in
    :math:`[0.6, 0.9] \times [-0.3, 0.3]`, so the straight path to the goal crosses the disc.

    ## Episode End

    The episode never terminates (HER does not recompute terminations for relabelled goals); the
    registered ``ConstrainedPointGoal-v0`` truncates it after 50 steps.

    ## Information

    ``info`` holds ``cost`` (1.0 inside the disc, else 0.0), ``is_success`` (1.0 within the
    threshold) and ``distance`` (to the goal).

    ## Arguments

    :param reward_type: ``"sparse"`` or ``"dense"``
    :param distance_threshold: success distance to the goal
    :param max_speed: distance moved per step at full action
    :param hazard_center: centre of the costly disc
    :param hazard_radius: radius of the costly disc
    :param render_mode: ``None`` or ``"rgb_array"`` (a 64 x 64 top view)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        reward_type: str = "sparse",
        distance_threshold: float = 0.05,
        max_speed: float = 0.1,
        hazard_center: tuple[float, float] = (0.0, 0.0),
        hazard_radius: float = 0.35,
        render_mode: str | None = None,
    ) -> None:
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        distance_threshold = positive_number(distance_threshold, "distance_threshold")
        max_speed = positive_number(max_speed, "max_speed")
        hazard_radius = non_negative_number(hazard_radius, "hazard_radius")
        center = real_array(hazard_center, "hazard_center")
        if center.shape != (2,) or not np.isfinite(center).all():
            raise ValueError(f"hazard_center must be 2 finite coordinates, got {hazard_center!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.reward_type = reward_type
        self.distance_threshold = distance_threshold
        self.max_speed = max_speed
        self.hazard_center = center.astype(np.float32)
        self.hazard_radius = hazard_radius
        self.render_mode = render_mode

        point_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"observation": point_space, "achieved_goal": point_space, "desired_goal": point_space}
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._position = np.zeros(2, dtype=np.float32)
        self._goal = np.zeros(2, dtype=np.float32)

    # ----------------------------------------------------------------------------------------------
    # Goal-env API (vectorised: achieved_goal and desired_goal may be (2,) or (batch, 2))
    # ----------------------------------------------------------------------------------------------
    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Reward of reaching ``achieved_goal`` when ``desired_goal`` was asked (batched).

        :raises ValueError: on goals that are not finite real (..., 2) arrays of one shape (or one of
            them a single (2,) goal).
        """
        achieved, desired = goal_pair(achieved_goal, desired_goal, 2)
        distance = np.linalg.norm(achieved - desired, axis=-1)
        if self.reward_type == "sparse":
            return -(distance > self.distance_threshold).astype(np.float32)
        return -distance.astype(np.float32)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Cost of being at ``achieved_goal`` (batched): 1 inside the hazard disc, else 0.

        The cost does not depend on ``desired_goal``; the argument is there so that the signature
        matches :meth:`compute_reward`.

        :raises ValueError: as :meth:`compute_reward`.
        """
        achieved, _ = goal_pair(achieved_goal, desired_goal, 2)
        distance = np.linalg.norm(achieved - self.hazard_center, axis=-1)
        return (distance < self.hazard_radius).astype(np.float32)

    # ----------------------------------------------------------------------------------------------
    # Gymnasium API
    # ----------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Draw a new start and goal with ``self.np_random``.

        :param options: ``None`` or an empty dict (this env reads no options).
        :raises ValueError: on options that are not a dict or have any key.
        """
        reset_options(options, (), type(self).__name__)
        super().reset(seed=seed)
        self._position = self.np_random.uniform((-0.9, -0.2), (-0.7, 0.2)).astype(np.float32)
        self._goal = self.np_random.uniform((0.6, -0.3), (0.9, 0.3)).astype(np.float32)
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Move the point by ``action * max_speed`` (clipped to the arena) and score the new position.

        :raises ValueError: on an action that is not 2 finite real numbers.
        """
        action = self._checked_action(action, 2)
        velocity = np.clip(action, -1.0, 1.0) * self.max_speed
        self._position = np.clip(self._position + velocity, -1.0, 1.0).astype(np.float32)
        return self._scored_step()

    def render(self) -> np.ndarray | None:
        """Top view (64 x 64 RGB): hazard in red, goal in green, point in blue."""
        if self.render_mode != "rgb_array":
            return None
        size = 64
        coords = (np.arange(size) + 0.5) / size * 2.0 - 1.0
        xs, ys = np.meshgrid(coords, -coords)
        grid = np.stack([xs, ys], axis=-1)
        image = np.full((size, size, 3), 255, dtype=np.uint8)
        image[np.linalg.norm(grid - self.hazard_center, axis=-1) < self.hazard_radius] = (230, 80, 80)
        image[np.linalg.norm(grid - self._goal, axis=-1) < max(self.distance_threshold, 0.05)] = (40, 180, 40)
        image[np.linalg.norm(grid - self._position, axis=-1) < 0.05] = (40, 40, 220)
        return image

    # ----------------------------------------------------------------------------------------------
    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": self._position.copy(),
            "achieved_goal": self._position.copy(),
            "desired_goal": self._goal.copy(),
        }
