"""CostDDPG: DDPG with cost critic(s), derived from CostTD3 as SB3 derives DDPG from TD3."""

from __future__ import annotations

from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_cher.cher.cost_td3 import CostTD3
from sb3_cher.cher.policies import CHERPolicy

SelfCostDDPG = TypeVar("SelfCostDDPG", bound="CostDDPG")

#: What removes TD3's tricks: one reward critic, the actor updated at every critic update, no target
#: policy smoothing (CostDDPG's settings, and CHER's with ``mode="ddpg"``).
DDPG_SETTINGS: dict[str, Any] = dict(n_critics=1, policy_delay=1, target_policy_noise=0.0)


class CostDDPG(CostTD3):
    """DDPG with cost critic(s): :class:`~sb3_cher.cher.cost_td3.CostTD3` without TD3's tricks.

    As Stable-Baselines3 treats DDPG as a special case of TD3: one reward critic (``n_critics=1``
    unless ``policy_kwargs`` says otherwise), ``policy_delay=1`` and no target policy smoothing.
    The cost critic(s), the cost methods and every other argument are CostTD3's.
    """

    def __init__(
        self,
        policy: str | type[CHERPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        cost_method: str = "penalty",
        penalty_coef: float = 0.5,
        cost_limit: float | None = None,
        cost_gamma: float | None = None,
        episode_length: int | None = None,
        reward_plus_cost: bool = False,
        reward_cost_coef: float = 1.0,
        lagrangian_kwargs: dict[str, Any] | None = None,
        normalize_actor_loss: bool = False,
        penalty_ramp_success: float | None = None,
        penalty_warm_start: tuple[float, float] | list[float] | None = None,
        action_l2: float = 0.0,
        clip_reward_q: bool | tuple[float, float] | list[float] = False,
        random_exploration: float = 0.0,
        collapse_window: int | None = 100,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        policy_kwargs = dict(policy_kwargs or {})
        # use only one reward critic
        policy_kwargs.setdefault("n_critics", DDPG_SETTINGS["n_critics"])
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            # remove TD3's delayed actor and target smoothing to obtain DDPG
            policy_delay=DDPG_SETTINGS["policy_delay"],
            target_policy_noise=DDPG_SETTINGS["target_policy_noise"],
            cost_method=cost_method,
            penalty_coef=penalty_coef,
            cost_limit=cost_limit,
            cost_gamma=cost_gamma,
            episode_length=episode_length,
            reward_plus_cost=reward_plus_cost,
            reward_cost_coef=reward_cost_coef,
            lagrangian_kwargs=lagrangian_kwargs,
            normalize_actor_loss=normalize_actor_loss,
            penalty_ramp_success=penalty_ramp_success,
            penalty_warm_start=penalty_warm_start,
            action_l2=action_l2,
            clip_reward_q=clip_reward_q,
            random_exploration=random_exploration,
            collapse_window=collapse_window,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def learn(
        self: SelfCostDDPG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "CostDDPG",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCostDDPG:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
