"""CHER: Constrained Hindsight Experience Replay (penalty and Lagrangian), a TD3/DDPG descendant."""

from __future__ import annotations

import io
import json
import math
import os
import pathlib
import zipfile
from collections import deque
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import json_to_data, load_from_zip_file, open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from stable_baselines3.td3.td3 import TD3
from torch.nn import functional as F

from sb3_cher.cher.buffers import CostDictReplayBufferSamples, CostHerReplayBuffer
from sb3_cher.cher.lagrange import LagrangeMultiplier
from sb3_cher.cher.policies import CHERPolicy, MultiInputPolicy

SelfCHER = TypeVar("SelfCHER", bound="CHER")

COST_METHODS = ("penalty", "lagrangian", "none")
MODES = ("td3", "ddpg")
MULTIPLIER_UPDATES = ("qc", "episodic", "pid")
#: Keys of final errors logged as ``rollout/<key>_final`` when the env's infos report them.
FINAL_ERROR_KEYS = ("e1", "e2")


class CHER(TD3):
    """Constrained Hindsight Experience Replay (CHER).

    A goal-conditioned deterministic actor-critic (TD3, or DDPG with ``mode="ddpg"``) trained on
    hindsight-relabelled transitions, with a cost critic :math:`Q_c(s, a, g)` next to the reward
    critic :math:`Q_r(s, a, g)` and an actor that trades reward for cost (Algorithm 1 of
    "A Learning System for Motion Planning of Free-Float Dual-Arm Space Manipulator towards
    Non-Cooperative Object"):

    - ``cost_method="penalty"`` (CHER-P, Eqs. 11-12): actor loss
      :math:`-Q_r + \\lambda_p (Q_c - C_s)` with a constant ``penalty_coef`` :math:`\\lambda_p \\ge 0`;
    - ``cost_method="lagrangian"`` (CHER-L, Eqs. 13-15): the same loss with a learned multiplier
      :math:`\\lambda_l \\ge 0` (see ``multiplier_update``);
    - ``cost_method="none"``: plain HER; with ``reward_plus_cost=True`` the paper's HER-R+C
      baseline (the cost is folded into the reward, no cost critic).

    The environment reports the per-step cost in ``info["cost"]``; it is stored in the replay
    buffer next to the reward and kept by relabelled transitions.

    :param policy: ``"MultiInputPolicy"`` (or a :class:`~sb3_cher.cher.policies.CHERPolicy` subclass)
    :param env: a goal environment (``Dict`` observations with ``achieved_goal``/``desired_goal``,
        a vectorised ``compute_reward``), or its registered ID
    :param learning_rate: Adam learning rate of actor and critics (OpenAI HER: 1e-3)
    :param buffer_size: replay buffer size
    :param learning_starts: environment steps of uniformly random actions before learning
        (must exceed one episode: HER samples only complete episodes)
    :param batch_size: minibatch size (paper / OpenAI HER: 256)
    :param tau: soft target update coefficient, :math:`1 - \\chi` in Eq. 10-2
    :param gamma: reward discount :math:`\\gamma_r` (0.98 = 1 - 1/50, as OpenAI HER for 50-step episodes)
    :param train_freq: update the model every ``train_freq`` steps (or ``(n, "episode")``)
    :param gradient_steps: gradient steps after each rollout (-1: as many as environment steps)
    :param action_noise: exploration noise; ``None`` uses Gaussian noise of std ``noise_std``
    :param replay_buffer_class: replay buffer; default :class:`CostHerReplayBuffer`
        (``future`` strategy, 4 relabelled goals per real transition)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer
    :param optimize_memory_usage: not supported by hindsight buffers
    :param policy_delay: actor and target updates every ``policy_delay`` critic updates
        (``None``: 2 in TD3 mode, 1 in DDPG mode)
    :param target_policy_noise: std of TD3's target policy smoothing noise (``None``: 0.2 / 0 in DDPG mode)
    :param target_noise_clip: clip of the smoothing noise
    :param mode: ``"td3"`` (twin reward critics, delayed actor, target smoothing) or ``"ddpg"``
        (the paper's setting: one reward critic, ``policy_delay=1``, no target smoothing)
    :param cost_method: ``"penalty"``, ``"lagrangian"`` or ``"none"``
    :param penalty_coef: :math:`\\lambda_p \\ge 0` of the penalty method (paper's best: 0.5)
    :param cost_limit: the cost budget per episode (sum of ``info["cost"]`` over an episode,
        undiscounted). The Q-based terms compare :math:`Q_c` with the discounted threshold
        :math:`C_s = d (1 - \\gamma_c^T) / ((1 - \\gamma_c) T)` (the budget spread evenly over the
        ``T`` steps of an episode); the episodic multiplier signals compare episodic costs with
        :math:`d` directly. Required by ``"lagrangian"``; ``None`` means 0 for ``"penalty"``
        (where :math:`C_s` shifts the loss but not its gradient)
    :param cost_gamma: cost discount :math:`\\gamma_c` (``None``: same as ``gamma``)
    :param episode_length: ``T`` for the conversion above (``None``: the env's ``max_episode_steps``)
    :param reward_plus_cost: train on :math:`r - \\kappa c` (HER-R+C: the paper's
        :math:`R_{new} = R + C` with the cost entering as a penalty, i.e. with a minus sign)
    :param reward_cost_coef: :math:`\\kappa \\ge 0` of ``reward_plus_cost``
    :param lagrangian_lr: step size :math:`\\zeta` of the multiplier
    :param lagrangian_init: initial :math:`\\lambda_l`
    :param lagrangian_upper: upper bound of :math:`\\lambda_l` (``None``: unbounded)
    :param multiplier_update: signal of the multiplier: ``"episodic"`` (default: gradient ascent
        on the mean episodic cost of the episodes finished since the last update, against
        ``cost_limit``; once per rollout), ``"qc"`` (the paper's Eq. 15: gradient ascent on the
        minibatch mean of :math:`Q_c(s, \\mu(s))` against :math:`C_s`, at every actor update), or
        ``"pid"`` (PID Lagrangian of Stooke et al. 2020 on the episodic cost)
    :param lagrangian_optimizer_class: optimiser of the gradient rules (``th.optim.SGD`` is Eq. 15 exactly)
    :param pid_kp: proportional gain of ``"pid"``
    :param pid_ki: integral gain of ``"pid"``
    :param pid_kd: derivative gain of ``"pid"``
    :param normalize_actor_loss: divide the actor loss by :math:`1 + \\lambda` (OmniSafe's
        stabilisation of large multipliers)
    :param action_l2: weight of the action L2 penalty :math:`\\mathbb{E}[\\|\\mu(s)\\|^2]` in the
        actor loss (OpenAI HER: 1.0)
    :param clip_reward_q: clip reward targets to :math:`[-1/(1-\\gamma), 0]` (``True``, for sparse
        -1/0 rewards) or to a given ``(low, high)``
    :param random_exploration: probability of a uniformly random action after ``learning_starts``
        (OpenAI HER: 0.3)
    :param noise_std: std of the default Gaussian exploration noise (OpenAI HER: 0.2)
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: TensorBoard log folder
    :param policy_kwargs: policy arguments, e.g. ``net_arch``, ``n_cost_critics``,
        ``normalize_observations`` (see :class:`~sb3_cher.cher.policies.CHERPolicy`)
    :param verbose: 0 none, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks at construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: CHERPolicy  # type: ignore[assignment]
    replay_buffer: ReplayBuffer

    def __init__(
        self,
        policy: str | type[CHERPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.05,
        gamma: float = 0.98,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        policy_delay: int | None = None,
        target_policy_noise: float | None = None,
        target_noise_clip: float = 0.5,
        mode: str = "td3",
        cost_method: str = "penalty",
        penalty_coef: float = 0.5,
        cost_limit: float | None = None,
        cost_gamma: float | None = None,
        episode_length: int | None = None,
        reward_plus_cost: bool = False,
        reward_cost_coef: float = 1.0,
        lagrangian_lr: float = 0.01,
        lagrangian_init: float = 0.0,
        lagrangian_upper: float | None = None,
        multiplier_update: str = "episodic",
        lagrangian_optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        pid_kp: float = 0.1,
        pid_ki: float = 0.01,
        pid_kd: float = 0.01,
        normalize_actor_loss: bool = False,
        action_l2: float = 1.0,
        clip_reward_q: bool | tuple[float, float] = False,
        random_exploration: float = 0.3,
        noise_std: float = 0.2,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        _check_choice("mode", mode, MODES)
        _check_choice("cost_method", cost_method, COST_METHODS)
        _check_choice("multiplier_update", multiplier_update, MULTIPLIER_UPDATES)
        _check_non_negative("penalty_coef", penalty_coef)
        _check_non_negative("reward_cost_coef", reward_cost_coef)
        _check_non_negative("action_l2", action_l2)
        _check_non_negative("noise_std", noise_std)
        _check_non_negative("lagrangian_init", lagrangian_init)
        if cost_limit is not None:
            _check_non_negative("cost_limit", cost_limit)
        if cost_method == "lagrangian" and cost_limit is None:
            raise ValueError("cost_method='lagrangian' needs a cost_limit (the cost budget per episode)")
        if not lagrangian_lr > 0:
            raise ValueError(f"lagrangian_lr must be > 0, got {lagrangian_lr}")
        if not 0.0 <= random_exploration <= 1.0:
            raise ValueError(f"random_exploration must be a probability in [0, 1], got {random_exploration}")
        if cost_gamma is not None and not 0.0 <= cost_gamma < 1.0:
            raise ValueError(f"cost_gamma must be in [0, 1), got {cost_gamma}")
        if episode_length is not None and episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        if clip_reward_q is True and reward_plus_cost:
            raise ValueError(
                "clip_reward_q=True clips to the range of sparse -1/0 rewards, which reward_plus_cost "
                "leaves: pass clip_reward_q=(low, high) explicitly"
            )
        if isinstance(clip_reward_q, tuple) and not (
            len(clip_reward_q) == 2 and clip_reward_q[0] < clip_reward_q[1]
        ):
            raise ValueError(
                f"clip_reward_q must be a bool or a (low, high) pair with low < high, got {clip_reward_q}"
            )

        ddpg = mode == "ddpg"
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("n_critics", 1 if ddpg else 2)
        needs_cost_critic = cost_method != "none"
        if needs_cost_critic:
            policy_kwargs.setdefault("n_cost_critics", 1)
            if policy_kwargs["n_cost_critics"] < 1:
                raise ValueError(f"cost_method={cost_method!r} needs n_cost_critics >= 1")
        else:
            # plain HER / HER-R+C: no cost critic to train
            policy_kwargs["n_cost_critics"] = 0
        if replay_buffer_class is None:
            replay_buffer_class = CostHerReplayBuffer
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if issubclass(replay_buffer_class, CostHerReplayBuffer):
            replay_buffer_kwargs.setdefault("require_cost", needs_cost_critic or reward_plus_cost)

        super().__init__(
            policy,
            env,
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
            policy_delay=(1 if ddpg else 2) if policy_delay is None else policy_delay,
            target_policy_noise=(0.0 if ddpg else 0.2)
            if target_policy_noise is None
            else target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {self.policy_delay}")
        _check_non_negative("target_policy_noise", self.target_policy_noise)
        observation_space = getattr(self, "observation_space", None)  # not set when loading without env
        if observation_space is not None and not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                "CHER needs a goal environment with a Dict observation space ('observation', "
                f"'achieved_goal', 'desired_goal'), got {observation_space}"
            )
        self.mode = mode
        self.cost_method = cost_method
        self.penalty_coef = float(penalty_coef)
        self.cost_limit = cost_limit
        self.cost_gamma = cost_gamma
        self.episode_length = episode_length
        self.reward_plus_cost = reward_plus_cost
        self.reward_cost_coef = float(reward_cost_coef)
        self.lagrangian_lr = lagrangian_lr
        self.lagrangian_init = lagrangian_init
        self.lagrangian_upper = lagrangian_upper
        self.multiplier_update = multiplier_update
        self.lagrangian_optimizer_class = lagrangian_optimizer_class
        self.pid_kp, self.pid_ki, self.pid_kd = pid_kp, pid_ki, pid_kd
        self.normalize_actor_loss = normalize_actor_loss
        self.action_l2 = float(action_l2)
        self.clip_reward_q = clip_reward_q
        self.random_exploration = float(random_exploration)
        self.noise_std = float(noise_std)
        if self.action_noise is None and noise_std > 0 and getattr(self, "action_space", None) is not None:
            action_dim = int(np.prod(self.action_space.shape))
            self.action_noise = NormalActionNoise(np.zeros(action_dim), noise_std * np.ones(action_dim))

        self.lagrange: LagrangeMultiplier | None = None
        self.ep_cost_buffer: deque[float] | None = None
        self.final_error_buffers: dict[str, deque[float]] = {}
        if _init_setup_model:
            self._setup_model()

    # ----------------------------------------------------------------------------------------------
    # Setup
    # ----------------------------------------------------------------------------------------------
    def _setup_model(self) -> None:
        if (
            self.env is None
            and self.replay_buffer is None
            and issubclass(self.replay_buffer_class, HerReplayBuffer)
        ):
            raise ValueError(
                "CHER with a hindsight replay buffer needs its environment: CHER.load(path, env=env) "
                "(the buffer recomputes rewards of relabelled goals with env.compute_reward)"
            )
        if self.cost_method != "none" or self.reward_plus_cost:
            if not issubclass(self.replay_buffer_class, CostHerReplayBuffer):
                raise ValueError(
                    f"cost_method={self.cost_method!r} (or reward_plus_cost) needs a replay buffer that "
                    "stores costs: CostHerReplayBuffer or a subclass, "
                    f"got {self.replay_buffer_class.__name__}"
                )
        if isinstance(self.observation_space, spaces.Dict) and issubclass(
            self.replay_buffer_class, HerReplayBuffer
        ):
            missing = {"achieved_goal", "desired_goal"} - set(self.observation_space.spaces)
            if missing:
                raise ValueError(
                    "hindsight relabelling needs a goal environment; its observation space lacks "
                    f"{sorted(missing)}"
                )
        OffPolicyAlgorithm._setup_model(self)
        self._create_aliases()
        if isinstance(self.policy, CHERPolicy):
            # saved explicitly, so a file keeps its critic layout whatever the default becomes
            self.policy_kwargs["share_cost_trunk"] = self.policy.share_cost_trunk
        # fused parameter lists for the soft target updates (one foreach call each)
        self._online_params = [*self.actor.parameters(), *self.critic.parameters()]
        self._target_params = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        self._normalizer_pending: list[dict[str, np.ndarray]] = []
        self._ep_cost_running: np.ndarray | None = None
        self._pending_episode_costs: list[float] = []
        self.lagrange = None
        if self.cost_method == "lagrangian":
            self.lagrange = LagrangeMultiplier(
                initial_value=self.lagrangian_init,
                upper_bound=self.lagrangian_upper,
                rule="pid" if self.multiplier_update == "pid" else "gradient",
                learning_rate=self.lagrangian_lr,
                optimizer_class=self.lagrangian_optimizer_class,
                pid_kp=self.pid_kp,
                pid_ki=self.pid_ki,
                pid_kd=self.pid_kd,
            ).to(self.device)
        self.discounted_cost_limit = self._compute_discounted_cost_limit()

    def _compute_discounted_cost_limit(self) -> float:
        """:math:`C_s = d (1 - \\gamma_c^T) / ((1 - \\gamma_c) T)`: the budget spread over ``T`` steps."""
        if self.cost_limit is None or self.cost_limit == 0:
            return 0.0
        horizon = self.episode_length or self._env_max_episode_steps()
        if horizon is None:
            raise ValueError(
                "cannot convert the per-episode cost_limit into the discounted threshold C_s: the env has no "
                "max_episode_steps; pass episode_length=T"
            )
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        return float(self.cost_limit) * (1.0 - cost_gamma**horizon) / ((1.0 - cost_gamma) * horizon)

    def _env_max_episode_steps(self) -> int | None:
        if self.env is None:
            return None
        try:
            spec = self.env.get_attr("spec", indices=[0])[0]
        except AttributeError:
            return None
        return None if spec is None else spec.max_episode_steps

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor  # type: ignore[assignment]
        self.actor_target = self.policy.actor_target  # type: ignore[assignment]
        self.critic = self.policy.critic  # type: ignore[assignment]
        self.critic_target = self.policy.critic_target  # type: ignore[assignment]

    # ----------------------------------------------------------------------------------------------
    # Training
    # ----------------------------------------------------------------------------------------------
    @property
    def lagrange_multiplier(self) -> float:
        """The weight of the cost term in the actor loss: :math:`\\lambda_p`, :math:`\\lambda_l` or 0."""
        if self.cost_method == "penalty":
            return self.penalty_coef
        if self.cost_method == "lagrangian":
            assert self.lagrange is not None
            return self.lagrange.value
        return 0.0

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._flush_normalizer()
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        if self.lagrange is not None and self.multiplier_update in ("episodic", "pid"):
            self._update_multiplier_from_episodes()

        critic = self.critic
        n_reward = critic.n_reward_critics
        n_cost = critic.n_cost_critics
        actor_heads = critic.actor_heads
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        clip_bounds = self._reward_q_clip_bounds()
        qc_signal = self.lagrange is not None and self.multiplier_update == "qc"

        reward_losses, cost_losses, actor_losses, qc_means, qr_means = [], [], [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data: CostDictReplayBufferSamples = self.replay_buffer.sample(  # type: ignore[assignment]
                batch_size, env=self._vec_normalize_env
            )
            discounts = data.discounts if data.discounts is not None else self.gamma
            rewards = data.rewards
            if self.reward_plus_cost:
                rewards = rewards - self.reward_cost_coef * data.costs
            obs = self.policy.normalize_obs(data.observations)
            with th.no_grad():
                next_obs = self.policy.normalize_obs(data.next_observations)
                next_actions = self.actor_target(next_obs)
                if self.target_policy_noise > 0:
                    noise = th.randn_like(next_actions).mul_(self.target_policy_noise)
                    noise = noise.clamp_(-self.target_noise_clip, self.target_noise_clip)
                    next_actions = (next_actions + noise).clamp_(-1, 1)
                # all target heads (reward and cost) in one pass
                next_q = self.critic_target(next_obs, next_actions)
                not_done = 1 - data.dones
                target_r = rewards + not_done * discounts * next_q[:n_reward].min(dim=0).values
                if clip_bounds is not None:
                    target_r = target_r.clamp(*clip_bounds)
                targets = [target_r.expand(n_reward, -1, -1)]
                if n_cost > 0:
                    # pessimistic (max) over the cost heads
                    cost_discounts = cost_gamma if data.discounts is None else data.discounts
                    target_c = data.costs + not_done * cost_discounts * next_q[n_reward:].max(dim=0).values
                    targets.append(target_c.expand(n_cost, -1, -1))
                targets_all = th.cat(targets, dim=0)

            current_q = critic(obs, data.actions)
            # per-head mean squared TD errors, summed over heads (as SB3's TD3)
            head_losses = F.mse_loss(current_q, targets_all, reduction="none").mean(dim=(1, 2))
            reward_loss = head_losses[:n_reward].sum()
            critic_loss = head_losses.sum()
            critic.optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic.optimizer.step()
            reward_losses.append(reward_loss.detach())
            if n_cost > 0:
                cost_losses.append(head_losses[n_reward:].sum().detach())

            if self._n_updates % self.policy_delay == 0:
                actions_pi = self.actor(obs)
                # only the heads the actor needs, with frozen critic weights: gradients flow to the actions
                q_pi = critic(obs, actions_pi, heads=actor_heads, detach_params=True)
                qr_pi = q_pi[0]
                actor_loss = -qr_pi.mean()
                if n_cost > 0:
                    qc_pi = q_pi[1:].max(dim=0).values
                    qc_mean = qc_pi.mean()
                    weight = self.lagrange_multiplier
                    if weight > 0:
                        actor_loss = actor_loss + weight * (qc_mean - self.discounted_cost_limit)
                    if self.normalize_actor_loss:
                        actor_loss = actor_loss / (1.0 + weight)
                    qc_means.append(qc_mean.detach())
                    if qc_signal:
                        assert self.lagrange is not None
                        self.lagrange.update(float(qc_mean.detach()), self.discounted_cost_limit)
                if self.action_l2 > 0:
                    actor_loss = actor_loss + self.action_l2 * actions_pi.pow(2).mean()
                qr_means.append(qr_pi.mean().detach())
                self.actor.optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                self.actor.optimizer.step()
                actor_losses.append(actor_loss.detach())
                with th.no_grad():
                    th._foreach_lerp_(self._target_params, self._online_params, self.tau)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if reward_losses:
            self.logger.record("train/critic_loss", th.stack(reward_losses).mean().item())
        if cost_losses:
            self.logger.record("train/cost_critic_loss", th.stack(cost_losses).mean().item())
        if actor_losses:
            self.logger.record("train/actor_loss", th.stack(actor_losses).mean().item())
        if qr_means:
            self.logger.record("train/qr_mean", th.stack(qr_means).mean().item())
        if qc_means:
            self.logger.record("train/qc_mean", th.stack(qc_means).mean().item())
        if self.cost_method != "none":
            self.logger.record("train/lambda", self.lagrange_multiplier)

    def _reward_q_clip_bounds(self) -> tuple[float, float] | None:
        if self.clip_reward_q is True:
            return (-1.0 / (1.0 - self.gamma), 0.0)
        if isinstance(self.clip_reward_q, tuple):
            return (float(self.clip_reward_q[0]), float(self.clip_reward_q[1]))
        return None

    def _update_multiplier_from_episodes(self) -> None:
        """Episodic / PID signal: the mean cost of the episodes finished since the last update."""
        assert self.lagrange is not None and self.cost_limit is not None
        if not self._pending_episode_costs:
            return
        signal = float(np.mean(self._pending_episode_costs))
        self._pending_episode_costs = []
        self.lagrange.update(signal, float(self.cost_limit))

    def _flush_normalizer(self) -> None:
        """Merge the observations collected since the last update into the running statistics."""
        if not self._normalizer_pending:
            return
        keys = self._normalizer_pending[0].keys()
        batch = {key: np.concatenate([obs[key] for obs in self._normalizer_pending], axis=0) for key in keys}
        self._normalizer_pending = []
        self.policy.obs_normalizer.update(batch)

    # ----------------------------------------------------------------------------------------------
    # Rollouts
    # ----------------------------------------------------------------------------------------------
    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.random_exploration > 0 and self.num_timesteps >= learning_starts:
            # epsilon-random actions (OpenAI HER), drawn in the normalised [-1, 1] action space
            # the global NumPy generator, which CHER(seed=...) seeds (as SB3's action_space.sample)
            random_mask = np.random.random_sample(n_envs) < self.random_exploration  # noqa: NPY002
            if random_mask.any():
                buffer_action = buffer_action.copy()
                buffer_action[random_mask] = np.random.uniform(  # noqa: NPY002
                    -1.0, 1.0, size=(int(random_mask.sum()), buffer_action.shape[1])
                )
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if self.policy.normalize_observations:
            original = self._last_original_obs if self._vec_normalize_env is not None else new_obs
            assert isinstance(original, dict)
            self._normalizer_pending.append(
                {key: np.array(value, copy=True) for key, value in original.items()}
            )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        result = super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if self.ep_cost_buffer is None or reset_num_timesteps:
            self.ep_cost_buffer = deque(maxlen=self._stats_window_size)
            self.final_error_buffers = {
                key: deque(maxlen=self._stats_window_size) for key in FINAL_ERROR_KEYS
            }
        if reset_num_timesteps or self._ep_cost_running is None:
            self._ep_cost_running = None
        if self.policy.normalize_observations and reset_num_timesteps and self._last_obs is not None:
            # the first observations of the run (env.reset) count as well
            first = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
            if isinstance(first, dict):
                self._normalizer_pending.append(
                    {key: np.array(value, copy=True) for key, value in first.items()}
                )
        return result

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        if dones is None or self.ep_cost_buffer is None:
            return
        if self._ep_cost_running is None or len(self._ep_cost_running) != len(infos):
            self._ep_cost_running = np.zeros(len(infos), dtype=np.float64)
        for idx, info in enumerate(infos):
            cost = info.get("cost")
            if cost is not None:
                self._ep_cost_running[idx] += float(cost)
            if dones[idx]:
                if cost is not None:
                    episode_cost = float(self._ep_cost_running[idx])
                    self.ep_cost_buffer.append(episode_cost)
                    self._pending_episode_costs.append(episode_cost)
                self._ep_cost_running[idx] = 0.0
                for key in FINAL_ERROR_KEYS:
                    if key in info:
                        self.final_error_buffers.setdefault(
                            key, deque(maxlen=self._stats_window_size)
                        ).append(float(info[key]))

    def dump_logs(self) -> None:
        if self.ep_cost_buffer:
            self.logger.record("rollout/ep_cost_mean", safe_mean(list(self.ep_cost_buffer)))
        for key, values in self.final_error_buffers.items():
            if values:
                self.logger.record(f"rollout/{key}_final", safe_mean(list(values)))
        super().dump_logs()

    # ----------------------------------------------------------------------------------------------
    # Learn / save
    # ----------------------------------------------------------------------------------------------
    def learn(
        self: SelfCHER,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "CHER",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCHER:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfCHER],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCHER:
        """Load a model saved by :meth:`save` (see ``stable_baselines3`` ``BaseAlgorithm.load``).

        Files saved before the critic layout was recorded (``share_cost_trunk`` missing from their
        ``policy_kwargs``) get it from their critic weights, so they load whatever the default is.

        :raises ValueError: when the file is not a complete saved model (see :func:`check_saved_model`).
        """
        check_saved_model(path)
        custom_objects = _with_critic_layout(path, custom_objects)
        return super().load(  # type: ignore[return-value]
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def load_replay_buffer(
        self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True
    ) -> None:
        """Load a replay buffer saved by ``save_replay_buffer`` (see ``stable_baselines3``).

        :raises ValueError: when the buffer's observations or actions do not have this model's shapes
            (a buffer of another env); the model keeps the buffer it had.
        """
        previous = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj=truncate_last_traj)
        mismatch = _space_mismatch(
            (self.replay_buffer.observation_space, self.replay_buffer.action_space),
            (self.observation_space, self.action_space),
        )
        if mismatch:
            self.replay_buffer = previous
            raise ValueError(f"replay buffer {path} does not fit this model (another env's?): {mismatch}")

    def save(self, *args: Any, **kwargs: Any) -> None:
        # statistics of the latest rollout go into the saved policy as well
        self._flush_normalizer()
        super().save(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "lagrange",
            "_online_params",
            "_target_params",
            "_normalizer_pending",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        if self.lagrange is not None:
            state_dicts += ["lagrange", "lagrange.optimizer"]
        return state_dicts, []


def check_saved_model(path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """Refuse a file that is not a complete model saved by ``save``, naming what is wrong.

    A saved model is a zip archive with a ``data`` entry (JSON: hyperparameters and spaces) and the
    policy's weights (``policy.pth``); without this check a garbage file, a zip without weights or a
    broken ``data`` entry fail deep inside Stable-Baselines3 with ``BadZipFile``, ``KeyError`` or
    ``JSONDecodeError``. A path without ``.zip`` is also tried with it, as ``load`` does.

    :raises ValueError: naming the file and the problem.
    :raises FileNotFoundError: when there is no such file.
    """
    if isinstance(path, io.BufferedIOBase):
        start = path.tell()
        try:
            _check_model_archive(path, "the model stream")
        finally:
            path.seek(start)
        return
    name = str(path)
    if not os.path.isfile(name) and os.path.isfile(name + ".zip"):
        name += ".zip"
    if not os.path.isfile(name):
        raise FileNotFoundError(f"no model file {name}")
    with open(name, "rb") as stream:
        _check_model_archive(stream, name)


def _check_model_archive(stream: Any, name: str) -> None:
    try:
        with zipfile.ZipFile(stream) as archive:
            entries = set(archive.namelist())
            missing = [entry for entry in ("data", "policy.pth") if entry not in entries]
            if missing:
                raise ValueError(
                    f"{name} is not a complete saved model: it lacks {missing} (it has {sorted(entries)})"
                )
            text = archive.read("data")
    except zipfile.BadZipFile:
        raise ValueError(f"{name} is not a saved model (not a zip archive)") from None
    try:
        data = json.loads(text.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{name}: its 'data' entry is not valid JSON ({err})") from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise ValueError(f"{name}: its 'data' entry is not a saved model's (no 'policy_class')")


def _space_shapes(space: spaces.Space) -> Any:
    if isinstance(space, spaces.Dict):
        return {key: sub.shape for key, sub in space.spaces.items()}
    return space.shape


def _space_mismatch(
    found: tuple[spaces.Space, spaces.Space], expected: tuple[spaces.Space, spaces.Space]
) -> str:
    """Describe how the shapes of (observation, action) spaces differ; empty when they agree."""
    problems = []
    for what, have, want in zip(("observations", "actions"), found, expected):
        if _space_shapes(have) != _space_shapes(want):
            problems.append(f"{what} {_space_shapes(have)}, the model's {_space_shapes(want)}")
    return "; ".join(problems)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}: expected one of {', '.join(repr(c) for c in choices)}")


def _check_non_negative(name: str, value: float) -> None:
    if (
        not isinstance(value, (int, float))
        or isinstance(value, bool)
        or not math.isfinite(value)
        or value < 0
    ):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def _with_critic_layout(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None
) -> dict[str, Any] | None:
    """``custom_objects`` with the file's ``policy_kwargs`` (see :func:`saved_policy_kwargs`) if absent."""
    if custom_objects and "policy_kwargs" in custom_objects:
        return custom_objects
    return {**(custom_objects or {}), "policy_kwargs": saved_policy_kwargs(path, custom_objects)}


def saved_policy_kwargs(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The ``policy_kwargs`` a saved model loads with.

    Files saved before the critic layout was recorded lack ``share_cost_trunk``: it is read from the
    saved critic. Its last layer has one output per member with separate cost networks and two
    (reward and cost) with cost heads on the reward trunks.
    """
    start = path.tell() if isinstance(path, io.BufferedIOBase) else None
    # the small "data" entry first: the weights are read only for files that lack the layout
    stream = path if start is not None else open_path(path, "r", verbose=0, suffix="zip")
    try:
        with zipfile.ZipFile(stream) as archive:  # type: ignore[arg-type]
            data = json_to_data(archive.read("data").decode(), custom_objects=custom_objects)
    finally:
        if start is None:
            stream.close()  # type: ignore[union-attr]
        else:
            path.seek(start)  # type: ignore[union-attr]
    policy_kwargs = dict(data.get("policy_kwargs") or {})
    if "share_cost_trunk" in policy_kwargs:
        return policy_kwargs
    _, params, _ = load_from_zip_file(path, device="cpu", custom_objects=custom_objects)
    if start is not None:
        path.seek(start)  # type: ignore[union-attr]
    policy_state = (params or {}).get("policy", {})
    last_weights = sorted(
        (key for key in policy_state if key.startswith("critic.layers.") and key.endswith(".weight")),
        key=lambda key: int(key.split(".")[2]),
    )
    if last_weights:
        policy_kwargs["share_cost_trunk"] = policy_state[last_weights[-1]].shape[-1] == 2
    return policy_kwargs
