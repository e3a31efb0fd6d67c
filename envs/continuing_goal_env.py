"""A gymnasium-robotics ``GoalEnv`` whose episodes never end on their own (the point envs' base)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium_robotics.core import GoalEnv

from sb3_cher.envs.validation import real_array


class ContinuingGoalEnv(GoalEnv):
    """A ``GoalEnv`` that never terminates and leaves truncation to the ``TimeLimit`` wrapper.

    Reaching the goal does not end an episode: HER relabels goals afterwards and does not recompute
    terminations, so a termination tied to the goal asked at the time would be wrong for the relabelled
    transitions.
    """

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Never terminate: HER relabelling does not recompute terminations."""
        return False

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Truncation is left to the ``TimeLimit`` wrapper."""
        return False

    @staticmethod
    def _checked_action(action: Any, dim: int) -> np.ndarray:
        """``action`` as a (dim,) float array, or a ValueError naming what is wrong with it."""
        try:
            action = real_array(action, "action")
        except ValueError as error:  # a string, a complex number, a ragged list
            raise ValueError(f"action must be {dim} numbers: {error}") from error
        if action.shape != (dim,):
            raise ValueError(f"action must have shape ({dim},), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action}")
        return action

    def _scored_step(self) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """The step's return for the current state: observation, reward, terminated, truncated, info
        (``_get_obs`` and ``_get_info`` are the env's)."""
        obs = self._get_obs()
        info = self._get_info()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        terminated = self.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info)
        truncated = self.compute_truncated(obs["achieved_goal"], obs["desired_goal"], info)
        return obs, reward, terminated, truncated, info

    def _get_info(self) -> dict[str, Any]:
        """The step's ``info`` of a point env (``_position``, ``_goal``, ``distance_threshold``): the cost
        of the position, success within the threshold, and the distance to the goal."""
        distance = float(np.linalg.norm(self._position - self._goal))
        return {
            "cost": float(self.compute_cost(self._position, self._goal, None)),
            "is_success": float(distance <= self.distance_threshold),
            "distance": distance,
        }
