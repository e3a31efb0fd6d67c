"""A gymnasium-robotics ``GoalEnv`` whose episodes never end on their own (the point envs' base)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium_robotics.core import GoalEnv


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
