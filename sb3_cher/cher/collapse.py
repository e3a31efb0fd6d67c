"""Detect the "never approach" collapse of a cost-constrained goal policy.

With a cost in the actor's objective and an action L2 penalty, a policy that has not yet reached a
goal can settle on standing still: no reward is reached, so no cost is paid, and the run reports
success 0 with cost 0, which looks safe. :class:`CollapseMonitor` watches for the signature: success
stays at 0 and the episodic cost falls toward 0 while the policy stands still: the actor's mean
action magnitude falls toward 0, or (on goal envs) the episodes end as far from their goal as they
started (a policy pushing against a wall stands still with large actions), for a sustained number
of episodes.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np


class CollapseMonitor:
    """Watch episodes and actor updates for the "never approach" collapse.

    The collapse is declared when, over the last ``window`` finished episodes, no episode succeeded,
    the mean episodic cost is at most ``cost_fraction`` of the highest windowed mean seen so far (or
    0 when none was ever paid), and the policy stands still: the actor's mean absolute action (in
    the normalised [-1, 1] action space, over the last ``window`` actor updates) is at most
    ``action_threshold``, or the episodes' mean progress toward their goal (the share of the
    initial goal distance covered, :math:`1 - d_T / d_0`) is at most ``progress_threshold``; and this
    has held for ``window`` more episodes.

    :param window: episodes per window (and episodes the signature must last)
    :param action_threshold: largest mean :math:`|\\mu(s)|` counted as standing still
    :param cost_fraction: share of the peak windowed episodic cost counted as "fallen to 0"
    :param progress_threshold: largest mean goal progress counted as "never approaching"
    """

    def __init__(
        self,
        window: int = 100,
        action_threshold: float = 0.1,
        cost_fraction: float = 0.1,
        progress_threshold: float = 0.1,
    ) -> None:
        if not isinstance(window, int) or isinstance(window, bool) or window < 1:
            raise ValueError(f"collapse window must be an int >= 1 (episodes), got {window!r}")
        if not action_threshold > 0:
            raise ValueError(f"action_threshold must be > 0, got {action_threshold}")
        if not 0 <= cost_fraction < 1:
            raise ValueError(f"cost_fraction must be in [0, 1), got {cost_fraction}")
        if not 0 <= progress_threshold < 1:
            raise ValueError(f"progress_threshold must be in [0, 1), got {progress_threshold}")
        self.window = window
        self.action_threshold = action_threshold
        self.cost_fraction = cost_fraction
        self.progress_threshold = progress_threshold
        self.successes: deque[float] = deque(maxlen=window)
        self.costs: deque[float] = deque(maxlen=window)
        self.progresses: deque[float] = deque(maxlen=window)
        self.action_magnitudes: deque[float] = deque(maxlen=window)
        self.peak_cost = 0.0
        self.episodes_in_collapse = 0
        self.reported = False

    def add_action_magnitude(self, mean_abs_action: float) -> None:
        """Record the mean :math:`|\\mu(s)|` of one actor update's minibatch."""
        if math.isfinite(mean_abs_action):
            self.action_magnitudes.append(float(mean_abs_action))

    def add_episode(self, success: float | None, cost: float | None, progress: float | None = None) -> bool:
        """Record a finished episode; return ``True`` once when the collapse is first declared.

        :param success: the episode's ``is_success`` (``None``: the env does not report it, no check)
        :param cost: its episodic cost (``None``: treated as 0)
        :param progress: the share of its initial goal distance it covered (``None``: unknown)
        """
        if success is None:
            return False
        self.successes.append(float(success))
        self.costs.append(0.0 if cost is None else float(cost))
        if progress is not None and math.isfinite(progress):
            self.progresses.append(float(progress))
        if len(self.successes) < self.window:
            return False
        mean_cost = sum(self.costs) / len(self.costs)
        self.peak_cost = max(self.peak_cost, mean_cost)
        if self.signature_holds(mean_cost):
            self.episodes_in_collapse += 1
        else:
            self.episodes_in_collapse = 0
        if self.episodes_in_collapse >= self.window and not self.reported:
            self.reported = True
            return True
        return False

    def signature_holds(self, mean_cost: float) -> bool:
        """No success, the cost at or below its share of the peak, and the policy standing still."""
        if any(self.successes) or mean_cost > self.cost_fraction * self.peak_cost:
            return False
        still = bool(self.action_magnitudes) and self.mean_action_magnitude <= self.action_threshold
        # the goal progress counts once a whole window of episodes reported it
        never_approaching = (
            len(self.progresses) == self.window and self.mean_progress <= self.progress_threshold
        )
        return still or never_approaching

    @property
    def mean_progress(self) -> float:
        """Mean share of the initial goal distance covered by the window's episodes (nan: unknown)."""
        return sum(self.progresses) / len(self.progresses) if self.progresses else math.nan

    @property
    def mean_action_magnitude(self) -> float:
        return sum(self.action_magnitudes) / max(1, len(self.action_magnitudes))

    @property
    def mean_cost(self) -> float:
        return sum(self.costs) / max(1, len(self.costs))


def goal_distance(observation: Any, index: int | None = None) -> float | None:
    """Distance between ``achieved_goal`` and ``desired_goal`` of a goal observation (``None`` for
    other observations), of env ``index`` of a batched one."""
    if not isinstance(observation, dict) or not {"achieved_goal", "desired_goal"} <= set(observation):
        return None
    achieved = np.asarray(observation["achieved_goal"], dtype=np.float64)
    desired = np.asarray(observation["desired_goal"], dtype=np.float64)
    if index is not None:
        achieved, desired = achieved[index], desired[index]
    return float(np.linalg.norm(achieved - desired))


def goal_progress(start_distance: float | None, final_distance: float | None) -> float | None:
    """The share of the initial goal distance an episode covered, :math:`1 - d_T / d_0`."""
    if start_distance is None or final_distance is None or not start_distance > 0:
        return None
    return 1.0 - final_distance / start_distance
