"""Replay buffers that store a per-step cost next to the reward (plain, ``Dict`` and hindsight)."""

from __future__ import annotations

import copy
import math
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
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


MISSING_COST_MESSAGE = (
    "The environment returned no info['cost'], but the chosen cost method needs a per-step cost: add "
    "info['cost'] (a float) to the step info, or use cost_method='none' without reward_plus_cost"
)


def costs_from_infos(infos: list[dict[str, Any]], n_envs: int, require_cost: bool) -> np.ndarray:
    """The per-env costs of one step, read from ``info["cost"]``.

    :param require_cost: refuse a missing cost (else it counts as 0)
    :raises ValueError: for a missing cost when required, and for a cost that is not a finite number
        (a NaN cost would poison the critics' and the actor's weights without a word)
    """
    costs = np.zeros(n_envs, dtype=np.float32)
    for env_idx, info in enumerate(infos):
        cost = info.get("cost")
        if cost is None:
            if require_cost:
                raise ValueError(MISSING_COST_MESSAGE)
            continue
        try:
            value = float(cost)
        except (TypeError, ValueError):
            raise ValueError(f"info['cost'] of env {env_idx} must be a number, got {cost!r}") from None
        if not math.isfinite(value):
            raise ValueError(
                f"info['cost'] of env {env_idx} is {value}: the cost must be a finite number (a NaN or "
                "infinite cost would poison the critics' and the actor's weights)"
            )
        costs[env_idx] = value
    return costs


class CostReplayBufferSamples(NamedTuple):
    """A minibatch of transitions with their costs (SB3's ``ReplayBufferSamples`` plus ``costs``)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    costs: th.Tensor
    discounts: th.Tensor | None = None


class CostStoringBuffer:
    """What the cost buffers share: a ``costs`` array filled from ``info["cost"]`` in :meth:`add`.

    :param require_cost: raise a ``ValueError`` when a transition comes without ``info["cost"]``;
        when false, a missing cost is stored as 0
    """

    costs: np.ndarray
    require_cost: bool


class _CostSampling(CostStoringBuffer):
    """Uniform sampling of a plain / ``Dict`` buffer with the stored costs (SB3's ``_get_samples``
    draws the env indices inside, so the costs of the same transitions cannot be gathered after it)."""

    def _init_costs(self, require_cost: bool) -> None:
        if self.optimize_memory_usage:  # type: ignore[attr-defined]
            raise ValueError(f"{type(self).__name__} does not support optimize_memory_usage=True")
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)  # type: ignore[attr-defined]
        self.require_cost = require_cost

    def add(
        self,
        obs: Any,
        next_obs: Any,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store ``info["cost"]`` of each env, then the transition as the SB3 buffer does."""
        self.costs[self.pos] = costs_from_infos(infos, self.n_envs, self.require_cost)  # type: ignore[attr-defined]
        super().add(obs, next_obs, action, reward, done, infos)  # type: ignore[misc]

    def _take(self, storage: Any, batch_inds: np.ndarray, env_indices: np.ndarray) -> Any:
        if isinstance(storage, dict):
            return {key: value[batch_inds, env_indices] for key, value in storage.items()}
        return storage[batch_inds, env_indices]

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> Any:
        buffer: Any = self
        env_indices = np.random.randint(0, high=buffer.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        obs = buffer._normalize_obs(self._take(buffer.observations, batch_inds, env_indices), env)
        next_obs = buffer._normalize_obs(self._take(buffer.next_observations, batch_inds, env_indices), env)
        dones = buffer.dones[batch_inds, env_indices] * (1 - buffer.timeouts[batch_inds, env_indices])
        rewards = buffer._normalize_reward(buffer.rewards[batch_inds, env_indices].reshape(-1, 1), env)

        def torch(value: Any) -> Any:
            if isinstance(value, dict):
                return {key: buffer.to_torch(item) for key, item in value.items()}
            return buffer.to_torch(value)

        fields = (
            torch(obs),
            buffer.to_torch(buffer.actions[batch_inds, env_indices]),
            torch(next_obs),
            buffer.to_torch(dones.reshape(-1, 1)),
            buffer.to_torch(np.asarray(rewards, dtype=np.float32)),
            buffer.to_torch(self.costs[batch_inds, env_indices].reshape(-1, 1)),
        )
        if isinstance(obs, dict):
            return CostDictReplayBufferSamples(*fields)
        return CostReplayBufferSamples(*fields)


class CostReplayBuffer(_CostSampling, ReplayBuffer):
    """SB3's ``ReplayBuffer`` that also stores ``info["cost"]``; samples are
    :class:`CostReplayBufferSamples`. Arguments as ``ReplayBuffer``'s, plus ``require_cost``
    (see :class:`CostStoringBuffer`)."""

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        require_cost: bool = True,
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self._init_costs(require_cost)


class CostDictReplayBuffer(_CostSampling, DictReplayBuffer):
    """SB3's ``DictReplayBuffer`` that also stores ``info["cost"]``; samples are
    :class:`CostDictReplayBufferSamples`. Arguments as ``DictReplayBuffer``'s, plus ``require_cost``."""

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        require_cost: bool = True,
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self._init_costs(require_cost)


class CostHerReplayBuffer(CostStoringBuffer, HerReplayBuffer):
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
        if use_env_compute_cost and env is not None:
            self._check_env_compute_cost()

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
        costs = costs_from_infos(infos, self.n_envs, self.require_cost)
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

    def _check_env_compute_cost(self) -> None:
        """Refuse at construction what would fail deep in ``train()``: an env without
        ``compute_cost``, or one whose ``compute_cost`` reads infos the buffer does not store."""
        self._uses_env_compute_cost()
        if self.copy_info_dict:
            return
        assert self.env is not None
        achieved = self.observation_space.spaces["achieved_goal"].sample()[None]
        desired = self.observation_space.spaces["desired_goal"].sample()[None]
        try:
            # what sample() passes without copy_info_dict: one empty info per relabelled transition
            self.env.env_method("compute_cost", achieved, desired, [{}], indices=[0])
        except (KeyError, IndexError, TypeError, ValueError) as err:
            raise ValueError(
                "use_env_compute_cost=True: the env's compute_cost fails on the empty infos the buffer "
                f"passes without copy_info_dict ({type(err).__name__}: {err}); pass "
                "replay_buffer_kwargs=dict(use_env_compute_cost=True, copy_info_dict=True) if it reads "
                "the infos"
            ) from None

    def set_env(self, env: VecEnv) -> None:
        """Set the environment after loading (see ``HerReplayBuffer.set_env``)."""
        super().set_env(env)
        self._env_has_compute_cost = None
