"""A wrapper that turns any gymnasium goal environment into a constrained one."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_cher.envs.constrained.costs import StateCost

#: Info key holding the coordinates a cost reads, when they are not the achieved goal.
COST_STATE_KEY = "cost_state"


class ConstrainedGoalWrapper(gym.Wrapper):
    """Add a per-step state cost to a goal env, in ``info["cost"]``, and a vectorised ``compute_cost``.

    The wrapped environment must have the goal-env API that SB3's ``HerReplayBuffer`` expects: a
    ``Dict`` observation space with ``achieved_goal`` and ``desired_goal`` entries and a vectorised
    ``compute_reward(achieved_goal, desired_goal, info)``. Rewards, terminations and truncations
    pass through unchanged; the wrapper only adds the cost of the state reached by each step.

    :meth:`compute_cost` has the signature of ``compute_reward`` and accepts batches, so
    :class:`~sb3_cher.cher.CostHerReplayBuffer` can call it on relabelled transitions
    (``replay_buffer_kwargs=dict(use_env_compute_cost=True)``). A cost of the achieved goal (a
    keep-out region for the end-effector of a reach task) is computed from ``achieved_goal`` alone;
    any other cost (a speed limit on a velocity inside ``observation``) also stores the coordinates
    it reads in ``info["cost_state"]`` and reads them back from the infos, so the buffer must then
    store the infos too (``copy_info_dict=True``). Since the cost depends on the state only,
    the buffer's default (a relabelled transition keeps its stored cost) is exact as well.

    :param env: a goal environment
    :param cost: the state cost, e.g. :class:`~sb3_cher.envs.constrained.costs.KeepOutSphere`
    """

    def __init__(self, env: gym.Env, cost: StateCost) -> None:
        super().__init__(env)
        if not isinstance(cost, StateCost):
            raise TypeError(
                f"cost must be a StateCost (KeepOutSphere, KeepOutBox, SpeedLimit, ...), got {cost!r}"
            )
        observation_space = env.observation_space
        if not isinstance(observation_space, spaces.Dict) or not {"achieved_goal", "desired_goal"} <= set(
            observation_space.spaces
        ):
            raise ValueError(
                "ConstrainedGoalWrapper needs a goal environment: a Dict observation space with "
                f"'achieved_goal' and 'desired_goal' entries, got {observation_space}"
            )
        try:
            env.get_wrapper_attr("compute_reward")
        except AttributeError as error:
            raise ValueError(
                "ConstrainedGoalWrapper needs a goal environment with a vectorised "
                "compute_reward(achieved_goal, desired_goal, info)"
            ) from error
        cost.check_observation_space(observation_space)
        self.cost = cost

    # ----------------------------------------------------------------------------------------------
    def step(self, action: Any) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        if "cost" in info:
            raise ValueError(
                f"the wrapped environment already reports info['cost'] ({info['cost']!r}); "
                "ConstrainedGoalWrapper would overwrite it: wrap an environment without a cost"
            )
        quantity = self.cost.select(observation[self.cost.observation_key])
        info = dict(info)
        info["cost"] = float(self.cost.cost_of(quantity))
        if not self.cost.reads_achieved_goal:
            info[COST_STATE_KEY] = quantity.astype(np.float32)
        return observation, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """The wrapped environment's reward (gymnasium wrappers do not forward attributes)."""
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Cost of the states that reached ``achieved_goal`` (batched, like ``compute_reward``).

        :param achieved_goal: achieved goals, shape ``(goal_dim,)`` or ``(batch, goal_dim)``
        :param desired_goal: desired goals (unused: the cost depends on the state only)
        :param info: the step info (a dict) or a batch of them (a list or array of dicts); read
            only when the cost is not a function of the achieved goal
        :return: the costs, shape ``()`` or ``(batch,)``, float32
        """
        if self.cost.reads_achieved_goal:
            return self.cost(achieved_goal)
        return np.asarray(
            self.cost.cost_of(_cost_states(info, np.shape(achieved_goal)[:-1])), dtype=np.float32
        )


def _cost_states(info: Any, batch_shape: tuple[int, ...]) -> np.ndarray:
    """Gather ``info["cost_state"]`` from one info dict or a batch of them."""
    missing = (
        f"compute_cost needs info['{COST_STATE_KEY}'] (the coordinates the cost reads, stored by "
        "ConstrainedGoalWrapper.step); with CostHerReplayBuffer(use_env_compute_cost=True) pass "
        "copy_info_dict=True so the buffer keeps the infos"
    )
    if isinstance(info, Mapping):
        if COST_STATE_KEY not in info:
            raise ValueError(missing)
        return np.asarray(info[COST_STATE_KEY], dtype=np.float64)
    if isinstance(info, np.ndarray | Sequence) and not isinstance(info, str):
        infos = list(np.asarray(info, dtype=object).reshape(-1))
        if len(infos) != int(np.prod(batch_shape)):
            raise ValueError(
                f"compute_cost got {len(infos)} infos for achieved goals of batch shape {batch_shape}"
            )
        if not all(isinstance(i, Mapping) and COST_STATE_KEY in i for i in infos):
            raise ValueError(missing)
        states = np.stack([np.asarray(i[COST_STATE_KEY], dtype=np.float64) for i in infos])
        return states.reshape(*batch_shape, -1)
    raise ValueError(f"{missing}; got info of type {type(info).__name__}")
