"""A point that must go round a costly disc to reach goals behind it (metre scale, 40-step episodes)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cher.envs.constrained.costs import KeepOutSphere
from sb3_cher.envs.continuing_goal_env import ContinuingGoalEnv


class PointDetourGoalEnv(ContinuingGoalEnv):
    r"""A 2-D point in a 10 m arena whose every goal lies behind a costly disc.

    ## Description

    The agent steers a point in the square arena :math:`[0, 10]^2` (metres). It starts on the left,
    its goal lies on the right, and a disc of radius 1.5 m centred at (5, 5) sits between the two,
    so the straight path to every goal crosses the disc: at full speed it reaches the goal in 14
    steps, 3 to 6 of them inside the disc (5.7 on average over 200 episodes), while going round
    costs nothing and takes about one step more (measured with the straight and detour controllers
    of ``tests/test_constrained_envs.py``). This is the geometry of
    a hazard on the direct path where a cost-aware actor can learn "never approach" instead of
    "go round": it differs from ``ConstrainedPointGoal-v0`` in scale (10 m instead of 2 m, steps of
    0.5 m), in the share of the path inside the hazard and in the episode length (40 steps).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the velocity of the point in x and y, scaled by ``max_speed``
    (metres per step); the point is clipped to the arena.

    ## Observation Space

    A ``Dict`` with

    - ``observation``: ``Box(0, 10, (2,))``, the position of the point (m);
    - ``achieved_goal``: ``Box(0, 10, (2,))``, the position of the point (m);
    - ``desired_goal``: ``Box(0, 10, (2,))``, the goal position (m).

    ## Rewards

    Sparse: ``-1`` while the point is farther than ``distance_threshold`` from the goal, ``0``
    once within. The cost, in ``info["cost"]``, is 1 for each step that ends strictly inside the
    disc, else 0; it depends on the position only, so a relabelled transition keeps it.
    :meth:`compute_reward` and :meth:`compute_cost` accept batches, as HER relabelling requires.

    ## Starting State

    The point starts uniformly in :math:`[1, 2] \times [4, 6]`; the goal is uniform in
    :math:`[8, 9] \times [3.5, 6.5]`.

    ## Episode End

    The episode never terminates (HER does not recompute terminations of relabelled goals); the
    registered ``ConstrainedPointDetour-v0`` truncates it after 40 steps.

    ## Information

    ``info`` holds ``cost``, ``is_success`` (1.0 within the threshold) and ``distance`` (to the goal, m).

    ## Arguments

    :param distance_threshold: success distance to the goal (m)
    :param max_speed: distance moved per step at full action (m)
    :param hazard_center: centre of the costly disc (m)
    :param hazard_radius: radius of the costly disc (m)
    """

    metadata = {"render_modes": [], "render_fps": 10}
    arena_size = 10.0
    start_low, start_high = (1.0, 4.0), (2.0, 6.0)
    goal_low, goal_high = (8.0, 3.5), (9.0, 6.5)

    def __init__(
        self,
        distance_threshold: float = 0.3,
        max_speed: float = 0.5,
        hazard_center: tuple[float, float] = (5.0, 5.0),
        hazard_radius: float = 1.5,
        render_mode: None = None,
    ) -> None:
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be > 0, got {distance_threshold}")
        if not max_speed > 0:
            raise ValueError(f"max_speed must be > 0, got {max_speed}")
        if len(hazard_center) != 2:
            raise ValueError(f"hazard_center must have 2 coordinates, got {hazard_center!r}")
        if render_mode is not None:
            raise ValueError(f"PointDetourGoalEnv does not render, got render_mode={render_mode!r}")
        self.distance_threshold = float(distance_threshold)
        self.max_speed = float(max_speed)
        self.hazard = KeepOutSphere(hazard_center, hazard_radius)
        self.render_mode = render_mode

        point_space = spaces.Box(0.0, self.arena_size, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"observation": point_space, "achieved_goal": point_space, "desired_goal": point_space}
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._position = np.zeros(2, dtype=np.float32)
        self._goal = np.zeros(2, dtype=np.float32)

    # ----------------------------------------------------------------------------------------------
    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Sparse reward of reaching ``achieved_goal`` when ``desired_goal`` was asked (batched)."""
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(distance > self.distance_threshold).astype(np.float32)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Cost of being at ``achieved_goal`` (batched): 1 inside the disc, else 0."""
        return self.hazard(achieved_goal)

    # ----------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._position = self.np_random.uniform(self.start_low, self.start_high).astype(np.float32)
        self._goal = self.np_random.uniform(self.goal_low, self.goal_high).astype(np.float32)
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        velocity = np.clip(action, -1.0, 1.0) * self.max_speed
        self._position = np.clip(self._position + velocity, 0.0, self.arena_size).astype(np.float32)
        obs = self._get_obs()
        info = self._get_info()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, False, False, info

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": self._position.copy(),
            "achieved_goal": self._position.copy(),
            "desired_goal": self._goal.copy(),
        }
