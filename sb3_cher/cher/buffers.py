"""Hindsight replay buffer that stores a per-step cost next to the reward."""

from __future__ import annotations

import copy
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer


class CostDictReplayBufferSamples(NamedTuple):
    """A minibatch of goal-conditioned transitions with their costs.

    The fields are those of SB3's ``DictReplayBufferSamples`` plus ``costs``; ``discounts`` is kept
    (``None``: one-step returns) because ``TD3.train`` and its descendants read it.
    """

    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    dones: th.Tensor
    rewards: th.Tensor
    costs: th.Tensor
    discounts: th.Tensor | None = None


class CostHerReplayBuffer(HerReplayBuffer):
    """Hindsight Experience Replay buffer that also stores the cost of every transition.

    The cost is read from ``info["cost"]`` when a transition is added. A relabelled (virtual)
    transition keeps its stored cost: the cost of a constrained goal task (e.g. Eq. 8 of the CHER
    paper, which depends only on the satellite base pose) does not depend on the goal. An
    environment whose cost does depend on the goal can define a vectorised
    ``compute_cost(achieved_goal, desired_goal, infos)`` (same signature as ``compute_reward``); with
    ``use_env_compute_cost=True`` the cost of a relabelled transition is recomputed with it (pass
    ``copy_info_dict=True`` as well if it reads the infos).

    Sampling gathers the real and virtual parts of a minibatch in one pass and caches the set of
    sampleable indices between two episode ends, so many gradient steps after a rollout do not
    each rescan the whole buffer.

    :param buffer_size: Max number of elements in the buffer
    :param observation_space: Observation space (a ``Dict`` with ``achieved_goal`` and ``desired_goal``)
    :param action_space: Action space
    :param env: The training environment (needed to recompute rewards of relabelled transitions)
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as in ``HerReplayBuffer``)
    :param handle_timeout_termination: Treat time-limit truncations as non-terminal
    :param n_sampled_goal: Number of virtual transitions per real transition
    :param goal_selection_strategy: ``"future"``, ``"final"`` or ``"episode"``
    :param copy_info_dict: Whether to store the info dicts and pass them to ``compute_reward``
    :param require_cost: Raise a ``ValueError`` when a transition comes without ``info["cost"]``;
        when false, a missing cost is stored as 0
    :param use_env_compute_cost: Recompute the cost of relabelled transitions with the
        environment's ``compute_cost`` (off by default: the stored cost is exact for state-only
        costs, and an env's ``compute_cost`` may need the infos that are not stored by default)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        require_cost: bool = True,
        use_env_compute_cost: bool = False,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict) or not {"achieved_goal", "desired_goal"} <= set(
            observation_space.spaces
        ):
            raise ValueError(
                "CostHerReplayBuffer needs a Dict observation space with 'achieved_goal' and 'desired_goal' "
                f"entries (a goal environment), got {observation_space}"
            )
        if isinstance(goal_selection_strategy, str) and goal_selection_strategy.lower() not in (
            "future",
            "final",
            "episode",
        ):
            raise ValueError(
                "goal_selection_strategy must be 'future', 'final' or 'episode', "
                f"got {goal_selection_strategy!r}"
            )
        if n_sampled_goal < 0:
            raise ValueError(f"n_sampled_goal must be >= 0, got {n_sampled_goal}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            env,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_sampled_goal=n_sampled_goal,
            goal_selection_strategy=goal_selection_strategy,
            copy_info_dict=copy_info_dict,
        )
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.require_cost = require_cost
        self.use_env_compute_cost = use_env_compute_cost
        self._valid_indices: np.ndarray | None = None
        self._env_has_compute_cost: bool | None = None

    # ----------------------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        # derived caches: rebuilt on demand after loading
        state["_valid_indices"] = None
        state["_env_has_compute_cost"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        # buffers pickled before these attributes existed
        self.__dict__.setdefault("_valid_indices", None)
        self.__dict__.setdefault("_env_has_compute_cost", None)

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        costs = np.zeros(self.n_envs, dtype=np.float32)
        for env_idx, info in enumerate(infos):
            cost = info.get("cost")
            if cost is None:
                if self.require_cost:
                    raise ValueError(
                        "The environment returned no info['cost'], but the chosen cost method needs a "
                        "per-step cost: add info['cost'] (a float) to the step info, or use "
                        "cost_method='none' without reward_plus_cost"
                    )
                continue
            costs[env_idx] = float(cost)
        # The sampleable set changes when an episode ends or an old episode is overwritten.
        if np.any(done) or np.any(self.ep_length[self.pos] > 0):
            self._valid_indices = None
        self.costs[self.pos] = costs
        super().add(obs, next_obs, action, reward, done, infos)

    def _compute_episode_length(self, env_idx: int) -> None:
        self._valid_indices = None
        super()._compute_episode_length(env_idx)

    # ----------------------------------------------------------------------------------------------
    def sample(  # type: ignore[override]
        self, batch_size: int, env: VecNormalize | None = None
    ) -> CostDictReplayBufferSamples:
        """Sample a minibatch: a share ``n_sampled_goal / (n_sampled_goal + 1)`` of it is relabelled.

        :param batch_size: Number of transitions to sample
        :param env: Associated ``VecNormalize`` to normalise observations/rewards when sampling
        :return: the minibatch, with costs
        """
        if self._valid_indices is None:
            self._valid_indices = np.flatnonzero(self.ep_length > 0)
        if self._valid_indices.size == 0:
            raise RuntimeError(
                "Unable to sample before the end of the first episode. We recommend choosing a value "
                "for learning_starts that is greater than the maximum number of timesteps in the environment."
            )
        # the global NumPy generator, as SB3's buffers: CHER(seed=...) seeds it
        sampled_indices = np.random.choice(self._valid_indices, size=batch_size, replace=True)  # noqa: NPY002
        batch_indices, env_indices = np.unravel_index(sampled_indices, self.ep_length.shape)
        # the first n_virtual transitions are relabelled, the rest are real
        n_virtual = int(self.her_ratio * batch_size)

        obs = {key: value[batch_indices, env_indices] for key, value in self.observations.items()}
        next_obs = {key: value[batch_indices, env_indices] for key, value in self.next_observations.items()}
        rewards = self.rewards[batch_indices, env_indices].copy()
        costs = self.costs[batch_indices, env_indices].copy()

        if n_virtual > 0:
            virtual_batch, virtual_env = batch_indices[:n_virtual], env_indices[:n_virtual]
            new_goals = self._sample_goals(virtual_batch, virtual_env)
            obs["desired_goal"][:n_virtual] = new_goals
            # the desired goal of the next observation must be the same as the previous one
            next_obs["desired_goal"][:n_virtual] = new_goals
            if self.copy_info_dict:
                infos = copy.deepcopy(self.infos[virtual_batch, virtual_env])
            else:
                infos = [{} for _ in range(n_virtual)]
            assert self.env is not None, (
                "You must initialize CostHerReplayBuffer with a VecEnv so it can compute rewards for "
                "virtual transitions (after loading, call set_env())"
            )
            # r_t depends on s_{t+1}: use the next achieved goal (as SB3's HerReplayBuffer)
            rewards[:n_virtual] = self.env.env_method(
                "compute_reward", next_obs["achieved_goal"][:n_virtual], new_goals, infos, indices=[0]
            )[0]
            if self._uses_env_compute_cost():
                costs[:n_virtual] = self.env.env_method(
                    "compute_cost", next_obs["achieved_goal"][:n_virtual], new_goals, infos, indices=[0]
                )[0]

        obs_ = self._normalize_obs(obs, env)
        next_obs_ = self._normalize_obs(next_obs, env)
        assert isinstance(obs_, dict) and isinstance(next_obs_, dict)
        dones = self.dones[batch_indices, env_indices] * (1 - self.timeouts[batch_indices, env_indices])
        return CostDictReplayBufferSamples(
            observations={key: self.to_torch(value, copy=False) for key, value in obs_.items()},
            actions=self.to_torch(self.actions[batch_indices, env_indices], copy=False),
            next_observations={key: self.to_torch(value, copy=False) for key, value in next_obs_.items()},
            dones=self.to_torch(dones.reshape(-1, 1), copy=False),
            rewards=self.to_torch(
                np.asarray(self._normalize_reward(rewards.reshape(-1, 1), env), dtype=np.float32), copy=False
            ),
            costs=self.to_torch(costs.reshape(-1, 1), copy=False),
        )

    def _uses_env_compute_cost(self) -> bool:
        if not self.use_env_compute_cost or self.env is None:
            return False
        if self._env_has_compute_cost is None:
            self._env_has_compute_cost = bool(self.env.has_attr("compute_cost"))
            if not self._env_has_compute_cost:
                raise ValueError(
                    "use_env_compute_cost=True but the environment has no compute_cost(achieved_goal, "
                    "desired_goal, infos) method"
                )
        return self._env_has_compute_cost

    def set_env(self, env: VecEnv) -> None:
        """Set the environment after loading (see ``HerReplayBuffer.set_env``)."""
        super().set_env(env)
        self._env_has_compute_cost = None
