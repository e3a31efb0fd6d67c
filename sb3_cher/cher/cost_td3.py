"""CostTD3: TD3 with cost critic(s) and a penalty or a Lagrange multiplier on the cost."""

from __future__ import annotations

import io
import math
import numbers
import pathlib
import warnings
from collections import deque
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.td3.td3 import TD3
from torch.nn import functional as F

from sb3_cher.cher.buffers import (
    CostDictReplayBuffer,
    CostDictReplayBufferSamples,
    CostReplayBuffer,
    CostStoringBuffer,
)
from sb3_cher.cher.collapse import CollapseMonitor, goal_distance, goal_progress
from sb3_cher.cher.lagrange import LagrangeMultiplier
from sb3_cher.cher.observations import EncodedObservation
from sb3_cher.cher.policies import CHERPolicy, MlpPolicy, MultiInputPolicy
from sb3_cher.cher.save_util import (
    check_saved_model,
    space_mismatch,
    with_critic_layout,
    with_defaults_of_the_time,
)

SelfCostTD3 = TypeVar("SelfCostTD3", bound="CostTD3")

COST_METHODS = ("penalty", "lagrangian", "none")
MULTIPLIER_UPDATES = ("qc", "episodic", "pid")
#: The options of the Lagrange multiplier (``lagrangian_kwargs``) and their defaults.
LAGRANGIAN_DEFAULTS: dict[str, Any] = dict(
    update="episodic",
    learning_rate=0.01,
    initial_value=0.0,
    upper_bound=None,
    optimizer_class=th.optim.Adam,
    pid_kp=0.1,
    pid_ki=0.01,
    pid_kd=0.01,
    pid_ema_alpha=0.9,
    greedy_every=None,
)
#: Keys of final errors logged as ``rollout/<key>_final`` when the env's infos report them.
FINAL_ERROR_KEYS = ("e1", "e2")
#: What to look at when the collapse is detected, per cost method.
COLLAPSE_CAUSES = {
    "penalty": "action_l2 and penalty_coef (and penalty_ramp_success, penalty_warm_start)",
    "lagrangian": (
        "action_l2, cost_limit and lagrangian_kwargs (initial_value, learning_rate, upper_bound), "
        "penalty_ramp_success"
    ),
    "none": "action_l2 (and reward_cost_coef with reward_plus_cost)",
}
#: Attributes added after models were first saved, with the behaviour files saved before them had:
#: loading such a file restores it (the stored hyperparameters win over a later default).
ATTRIBUTES_OF_OLDER_FILES: dict[str, Any] = {"penalty_ramp_success": None, "penalty_warm_start": None}


class CriticTargets(NamedTuple):
    """TD targets of all critic heads, stacked as the fused critic returns them: ``(n_heads, batch, 1)``."""

    targets: th.Tensor


class CostTD3(TD3):
    """TD3 with cost critic(s): maximise the return while keeping the expected cost down.

    Next to TD3's reward critics :math:`Q_r(s, a)` the policy holds cost critics :math:`Q_c(s, a)`,
    trained on the per-step cost the env reports in ``info["cost"]`` (the heads of one fused
    ensemble network, see :class:`~sb3_cher.cher.policies.EnsembleQNetwork`). The actor minimises

    .. math:: -Q_r(s, \\mu(s)) + \\rho\\,\\lambda\\,(Q_c(s, \\mu(s)) - C_s) + \\kappa_a \\|\\mu(s)\\|^2

    (:math:`\\rho = 1` unless ``penalty_ramp_success`` ramps the cost in with the training success rate)

    - ``cost_method="penalty"``: a constant :math:`\\lambda = \\lambda_p` (``penalty_coef``), or a
      larger weight for the first part of training (``penalty_warm_start``);
    - ``cost_method="lagrangian"``: a learned multiplier :math:`\\lambda_l \\ge 0` that grows while
      the cost exceeds ``cost_limit`` (options in ``lagrangian_kwargs``);
    - ``cost_method="none"``: plain TD3 (with ``reward_plus_cost=True`` the cost is folded into the
      reward, :math:`r - \\kappa c`, and there is no cost critic).

    For goal environments use :class:`~sb3_cher.cher.cher.CHER`, this algorithm with hindsight
    relabelling, observation normalisation and OpenAI HER's exploration.

    :param policy: ``"MlpPolicy"`` / ``"MultiInputPolicy"`` (both
        :class:`~sb3_cher.cher.policies.CHERPolicy`) or a subclass
    :param env: the environment or its registered ID; its step infos carry ``info["cost"]``
    :param learning_rate: Adam learning rate of actor and critics
    :param buffer_size: replay buffer size (>= 1)
    :param learning_starts: environment steps before learning
    :param batch_size: minibatch size (>= 1)
    :param tau: soft target update coefficient, in (0, 1]
    :param gamma: reward discount, in [0, 1]
    :param train_freq: update the model every ``train_freq`` steps (or ``(n, "episode")``)
    :param gradient_steps: gradient steps after each rollout (-1: as many as environment steps)
    :param action_noise: exploration noise (``None``: none, as SB3's TD3)
    :param replay_buffer_class: a buffer that stores costs; default
        :class:`~sb3_cher.cher.buffers.CostReplayBuffer` (``Dict`` observations:
        :class:`~sb3_cher.cher.buffers.CostDictReplayBuffer`)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer
    :param optimize_memory_usage: not supported by the cost buffers
    :param policy_delay: actor and target updates every ``policy_delay`` critic updates
    :param target_policy_noise: std of TD3's target policy smoothing noise (0: none)
    :param target_noise_clip: clip of the smoothing noise
    :param cost_method: ``"penalty"``, ``"lagrangian"`` or ``"none"``
    :param penalty_coef: :math:`\\lambda_p \\ge 0` of the penalty method
    :param cost_limit: the cost budget per episode (sum of ``info["cost"]`` over an episode,
        undiscounted). The Q-based terms compare :math:`Q_c` with the discounted threshold
        :math:`C_s = d (1 - \\gamma_c^T) / ((1 - \\gamma_c) T)` (the budget spread evenly over the
        ``T`` steps of an episode); the episodic multiplier signals compare episodic costs with
        :math:`d` directly. Required by ``"lagrangian"``; ``None`` means 0 for ``"penalty"``
        (where :math:`C_s` shifts the loss but not its gradient)
    :param cost_gamma: cost discount :math:`\\gamma_c` in [0, 1) (``None``: same as ``gamma``)
    :param episode_length: ``T`` for the conversion above (``None``: the env's ``max_episode_steps``)
    :param reward_plus_cost: train on :math:`r - \\kappa c` (no cost critic with ``cost_method="none"``)
    :param reward_cost_coef: :math:`\\kappa \\ge 0` of ``reward_plus_cost``
    :param lagrangian_kwargs: options of the multiplier (``cost_method="lagrangian"``), as SB3
        groups ``policy_kwargs``: ``update`` (signal: ``"episodic"``, the mean episodic cost of the
        episodes finished since the last update against ``cost_limit``, once per rollout; ``"qc"``,
        the paper's Eq. 15, the minibatch mean of :math:`Q_c(s, \\mu(s))` against :math:`C_s` at
        every actor update; ``"pid"``, the PID Lagrangian of Stooke et al. 2020 on the episodic
        cost), ``learning_rate`` (step :math:`\\zeta`), ``initial_value``, ``upper_bound``,
        ``optimizer_class`` (``th.optim.SGD`` is Eq. 15 exactly), ``pid_kp``, ``pid_ki``,
        ``pid_kd``, ``pid_ema_alpha``, ``greedy_every`` (``n``: every ``n``-th training episode of
        each env, from ``learning_starts`` on, runs the deterministic policy, without action noise or
        random actions, and the episodic and PID signals average those episodes' costs only, so
        that the cost the exploration causes does not count against the budget, each multiplier
        update then weighted by ``n`` so that the multiplier moves as fast per env step; ``None``:
        every episode counts); defaults in :data:`LAGRANGIAN_DEFAULTS`
    :param normalize_actor_loss: divide the actor loss by :math:`1 + \\lambda` (OmniSafe's
        stabilisation of large multipliers)
    :param penalty_ramp_success: ramp the cost term of the actor loss in with the training success
        rate: the actor weighs the cost by :math:`\\rho \\lambda` (:math:`\\lambda_p` or the
        Lagrange multiplier :math:`\\lambda_l`), :math:`\\rho = \\min(1, \\hat s / s^*)`, where
        :math:`\\hat s` is the success rate (``info["is_success"]``) of the last
        ``stats_window_size`` training episodes and :math:`s^*` this value, in (0, 1]. A policy that
        has never reached a goal then learns to reach as plain HER does before the cost weighs in,
        and one that stops succeeding has the cost term withdrawn until it succeeds again (the
        "never approach" collapse). ``None`` (default here): the full :math:`\\lambda` from the first
        update, the paper's. Envs without ``is_success`` get the full weight. The critics and the
        multiplier's own update are not affected
    :param penalty_warm_start: ``(weight, share)``: with ``cost_method="penalty"`` the actor weighs the
        cost by :math:`\\max(w, \\lambda_p)` during the first ``share`` of training and by
        :math:`\\lambda_p` after it (a :math:`\\lambda_p` of 0 stays 0). Training progress is SB3's,
        as for learning-rate schedules: env steps over the total of the ``learn`` call, counted from
        the start of the run when it continues one (``reset_num_timesteps=False``, as a resumed
        run does). A large weight first makes the
        policy find the way round a hazard that lies on the direct path; the target weight then
        keeps it where the way round costs no reward (``docs/algorithms/cher.md``). ``None``
        (default here): the constant :math:`\\lambda_p`. A tuple or a list (as YAML gives),
        :math:`w \\ge 0`, ``share`` in (0, 1)
    :param action_l2: weight :math:`\\kappa_a` of the action L2 penalty in the actor loss
    :param clip_reward_q: clip reward targets to :math:`[-1/(1-\\gamma), 0]` (``True``, for sparse
        -1/0 rewards) or to a given ``(low, high)`` (a tuple or a list, as YAML gives)
    :param random_exploration: probability of a uniformly random action after ``learning_starts``
    :param collapse_window: episodes of the "never approach" check (see
        :class:`~sb3_cher.cher.collapse.CollapseMonitor`; ``None`` disables it): a warning names
        the arguments to look at when success stays 0 while actions and cost fall toward 0
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: TensorBoard log folder
    :param policy_kwargs: policy arguments, e.g. ``net_arch``, ``n_cost_critics``,
        ``normalize_observations`` (off by default here, as in SB3's TD3)
    :param verbose: 0 none, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks at construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: CHERPolicy  # type: ignore[assignment]
    replay_buffer: ReplayBuffer
    #: ``policy_kwargs["normalize_observations"]`` when not given
    default_normalize_observations: ClassVar[bool] = False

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
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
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
        _check_choice("cost_method", cost_method, COST_METHODS)
        penalty_coef = _non_negative("penalty_coef", penalty_coef)
        reward_cost_coef = _non_negative("reward_cost_coef", reward_cost_coef)
        action_l2 = _non_negative("action_l2", action_l2)
        penalty_ramp_success = _penalty_ramp_argument(penalty_ramp_success)
        penalty_warm_start = _penalty_warm_start_argument(penalty_warm_start)
        if cost_limit is not None:
            cost_limit = _non_negative("cost_limit", cost_limit)
        if cost_method == "lagrangian" and cost_limit is None:
            raise ValueError("cost_method='lagrangian' needs a cost_limit (the cost budget per episode)")
        _check_algorithm_numbers(tau, gamma, batch_size, buffer_size, learning_starts)
        random_exploration = _number("random_exploration", random_exploration)
        if not 0.0 <= random_exploration <= 1.0:
            raise ValueError(f"random_exploration must be a probability in [0, 1], got {random_exploration}")
        if cost_gamma is not None and not 0.0 <= _number("cost_gamma", cost_gamma) < 1.0:
            raise ValueError(f"cost_gamma must be in [0, 1), got {cost_gamma}")
        if episode_length is not None and episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        clip_reward_q = _clip_bounds_argument(clip_reward_q, reward_plus_cost)
        if clip_reward_q is True and float(gamma) == 1.0:
            raise ValueError(
                "clip_reward_q=True clips to [-1/(1-gamma), 0], unbounded at gamma=1: pass (low, high)"
            )
        if collapse_window is not None:
            CollapseMonitor(collapse_window)  # validates the window
        lagrangian_kwargs = _lagrangian_options(lagrangian_kwargs)

        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("normalize_observations", self.default_normalize_observations)
        needs_cost_critic = cost_method != "none"
        if needs_cost_critic:
            policy_kwargs.setdefault("n_cost_critics", 1)
            if policy_kwargs["n_cost_critics"] < 1:
                raise ValueError(f"cost_method={cost_method!r} needs n_cost_critics >= 1")
        else:
            # plain TD3 / reward plus cost: no cost critic to train
            policy_kwargs["n_cost_critics"] = 0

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
            replay_buffer_kwargs=dict(replay_buffer_kwargs or {}),
            optimize_memory_usage=optimize_memory_usage,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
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
        self.target_policy_noise = _non_negative("target_policy_noise", self.target_policy_noise)
        self.cost_method = cost_method
        self.penalty_coef = penalty_coef
        self.cost_limit = cost_limit
        self.cost_gamma = cost_gamma
        self.episode_length = episode_length
        self.reward_plus_cost = reward_plus_cost
        self.reward_cost_coef = reward_cost_coef
        self.lagrangian_kwargs = lagrangian_kwargs
        self.normalize_actor_loss = normalize_actor_loss
        self.penalty_ramp_success = penalty_ramp_success
        self.penalty_warm_start = penalty_warm_start
        self.action_l2 = action_l2
        self.clip_reward_q = clip_reward_q
        self.random_exploration = random_exploration
        self.collapse_window = collapse_window

        self.lagrange: LagrangeMultiplier | None = None
        self.ep_cost_buffer: deque[float] | None = None
        self.final_error_buffers: dict[str, deque[float]] = {}
        if _init_setup_model:
            self._setup_model()

    # ----------------------------------------------------------------------------------------------
    # Setup
    # ----------------------------------------------------------------------------------------------
    @property
    def uses_cost(self) -> bool:
        """Whether training reads the cost (a cost critic, or the cost folded into the reward)."""
        return self.cost_method != "none" or self.reward_plus_cost

    def _default_replay_buffer_class(self) -> type[ReplayBuffer]:
        if isinstance(self.observation_space, spaces.Dict):
            return CostDictReplayBuffer
        return CostReplayBuffer

    def _setup_model(self) -> None:
        if self.replay_buffer_class is None:
            self.replay_buffer_class = self._default_replay_buffer_class()
        if issubclass(self.replay_buffer_class, CostStoringBuffer):
            self.replay_buffer_kwargs.setdefault("require_cost", self.uses_cost)
        elif self.uses_cost:
            raise ValueError(
                f"cost_method={self.cost_method!r} (or reward_plus_cost) needs a replay buffer that "
                "stores costs: CostReplayBuffer, CostDictReplayBuffer, CostHerReplayBuffer or a subclass, "
                f"got {self.replay_buffer_class.__name__}"
            )
        # a list from YAML or from a saved file's JSON: the (low, high) pair it stands for
        self.clip_reward_q = _clip_bounds_argument(self.clip_reward_q, self.reward_plus_cost)
        self.penalty_warm_start = _penalty_warm_start_argument(self.penalty_warm_start)
        super()._setup_model()  # TD3's chain: buffer, policy, aliases, batch-norm statistics
        if isinstance(self.policy, CHERPolicy):
            # saved explicitly, so a file keeps its critic layout whatever the default becomes
            self.policy_kwargs["share_cost_trunk"] = self.policy.share_cost_trunk
        self._warn_double_normalisation()
        # fused parameter lists for the soft target updates (one foreach call each)
        self._online_params = [*self.actor.parameters(), *self.critic.parameters()]
        self._target_params = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        self._normalizer_pending: list[dict[str, np.ndarray]] = []
        self._ep_cost_running: np.ndarray | None = None
        self._pending_episode_costs: list[float] = []
        # per env: is its current episode one of greedy_every's deterministic ones, and how many
        # episodes it has finished (None until the first step of a run)
        self._greedy_episodes: np.ndarray | None = None
        self._episodes_finished: np.ndarray | None = None
        self._episode_start_distances: dict[int, float | None] = {}
        self.collapse_monitor = (
            None if self.collapse_window is None else CollapseMonitor(self.collapse_window)
        )
        self.lagrange = None
        if self.cost_method == "lagrangian":
            options = dict(self.lagrangian_kwargs)
            update = options.pop("update")
            options.pop("greedy_every", None)
            self.lagrange = LagrangeMultiplier(rule="pid" if update == "pid" else "gradient", **options).to(
                self.device
            )
        self.discounted_cost_limit = self._compute_discounted_cost_limit()

    def _warn_double_normalisation(self) -> None:
        vec_normalize = self._vec_normalize_env
        if vec_normalize is not None and vec_normalize.norm_obs and self.policy.normalize_observations:
            warnings.warn(
                f"{type(self).__name__} normalises observations itself (policy_kwargs normalize_observations="
                "True) and the env is a VecNormalize that normalises them too: its running statistics "
                "would be computed on raw observations and applied to normalised ones. Use one of the "
                "two: drop VecNormalize's norm_obs (zoo: normalize: False) or pass "
                "policy_kwargs=dict(normalize_observations=False)",
                UserWarning,
                stacklevel=3,
            )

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
        if cost_gamma == 1.0:
            return float(self.cost_limit)
        return float(self.cost_limit) * (1.0 - cost_gamma**horizon) / ((1.0 - cost_gamma) * horizon)

    def _env_max_episode_steps(self) -> int | None:
        if self.env is None:
            return None
        try:
            spec = self.env.get_attr("spec", indices=[0])[0]
        except AttributeError:
            return None
        return None if spec is None else spec.max_episode_steps

    # ----------------------------------------------------------------------------------------------
    # Training
    # ----------------------------------------------------------------------------------------------
    @property
    def lagrange_multiplier(self) -> float:
        """The weight of the cost term in the actor loss now: :math:`\\lambda_p` (or the warm-start
        weight :math:`\\max(w, \\lambda_p)` in the first share of training, unless :math:`\\lambda_p = 0`),
        :math:`\\lambda_l` or 0."""
        if self.cost_method == "penalty":
            if self.penalty_warm_start is not None and self.penalty_coef > 0:
                weight, share = self.penalty_warm_start
                if 1.0 - self._current_progress_remaining < share:
                    return max(weight, self.penalty_coef)
            return self.penalty_coef
        if self.cost_method == "lagrangian":
            assert self.lagrange is not None
            return self.lagrange.value
        return 0.0

    @property
    def penalty_ramp(self) -> float:
        """The share :math:`\\rho` of the cost weight :math:`\\lambda` the actor uses now:
        :math:`\\min(1, \\hat s / s^*)`, with :math:`\\hat s` the success rate of the last
        ``stats_window_size`` training episodes and :math:`s^*` = ``penalty_ramp_success``; 1 without
        a ramp or when the env reports no ``is_success``."""
        if self.penalty_ramp_success is None or not self.ep_success_buffer:
            return 1.0
        return min(1.0, float(np.mean(self.ep_success_buffer)) / self.penalty_ramp_success)

    @property
    def multiplier_update(self) -> str:
        """The signal of the Lagrange multiplier (``lagrangian_kwargs["update"]``)."""
        return str(self.lagrangian_kwargs["update"])

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._flush_normalizer()
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        if self.lagrange is not None and self.multiplier_update in ("episodic", "pid"):
            self._update_multiplier_from_episodes()

        reward_losses, cost_losses, actor_losses, qc_means, qr_means, action_sizes = [], [], [], [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data: CostDictReplayBufferSamples = self.replay_buffer.sample(  # type: ignore[assignment]
                batch_size, env=self._vec_normalize_env
            )
            obs = self.policy.normalize_obs(data.observations)
            targets = self._critic_targets(data)
            reward_loss, cost_loss = self._update_critics(obs, data.actions, targets)
            reward_losses.append(reward_loss)
            if cost_loss is not None:
                cost_losses.append(cost_loss)
            if self._n_updates % self.policy_delay == 0:
                actor_loss, qr_mean, qc_mean, action_size = self._update_actor(obs)
                actor_losses.append(actor_loss)
                qr_means.append(qr_mean)
                action_sizes.append(action_size)
                if qc_mean is not None:
                    qc_means.append(qc_mean)
                self._update_targets()

        if self.collapse_monitor is not None:
            for size in action_sizes:
                self.collapse_monitor.add_action_magnitude(float(size))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in (
            ("train/critic_loss", reward_losses),
            ("train/cost_critic_loss", cost_losses),
            ("train/actor_loss", actor_losses),
            ("train/qr_mean", qr_means),
            ("train/qc_mean", qc_means),
            ("train/actor_action_abs_mean", action_sizes),
        ):
            if values:
                self.logger.record(key, th.stack(values).mean().item())
        if self.cost_method != "none":
            self.logger.record("train/lambda", self.lagrange_multiplier)
            if self.penalty_ramp_success is not None:
                self.logger.record("train/penalty_ramp", self.penalty_ramp)

    def _critic_targets(self, data: CostDictReplayBufferSamples) -> CriticTargets:
        """TD targets of every head, from one pass of the target critic: reward heads take TD3's
        clipped double-Q minimum, cost heads the pessimistic maximum of the cost heads."""
        n_reward, n_cost = self.critic.n_reward_critics, self.critic.n_cost_critics
        discounts = data.discounts if data.discounts is not None else self.gamma
        rewards = data.rewards
        if self.reward_plus_cost:
            rewards = rewards - self.reward_cost_coef * data.costs
        with th.no_grad():
            next_obs = self.policy.normalize_obs(data.next_observations)
            next_actions = self.actor_target(next_obs)
            if self.target_policy_noise > 0:
                noise = th.randn_like(next_actions).mul_(self.target_policy_noise)
                noise = noise.clamp_(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (next_actions + noise).clamp_(-1, 1)
            next_q = self.critic_target(next_obs, next_actions)
            not_done = 1 - data.dones
            target_r = rewards + not_done * discounts * next_q[:n_reward].min(dim=0).values
            clip_bounds = self._reward_q_clip_bounds()
            if clip_bounds is not None:
                target_r = target_r.clamp(*clip_bounds)
            targets = [target_r.expand(n_reward, -1, -1)]
            if n_cost > 0:
                cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
                cost_discounts = cost_gamma if data.discounts is None else data.discounts
                target_c = data.costs + not_done * cost_discounts * next_q[n_reward:].max(dim=0).values
                targets.append(target_c.expand(n_cost, -1, -1))
            return CriticTargets(th.cat(targets, dim=0))

    def _update_critics(
        self, obs: th.Tensor | EncodedObservation, actions: th.Tensor, targets: CriticTargets
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """One step on all heads (one forward pass); per-head mean squared TD errors, summed over
        heads as SB3's TD3. Returns the reward and cost parts of the loss."""
        n_reward = self.critic.n_reward_critics
        current_q = self.critic(obs, actions)
        head_losses = F.mse_loss(current_q, targets.targets, reduction="none").mean(dim=(1, 2))
        self.critic.optimizer.zero_grad(set_to_none=True)
        head_losses.sum().backward()
        self.critic.optimizer.step()
        head_losses = head_losses.detach()
        cost_loss = head_losses[n_reward:].sum() if self.critic.n_cost_critics > 0 else None
        return head_losses[:n_reward].sum(), cost_loss

    def _update_actor(
        self, obs: th.Tensor | EncodedObservation
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor]:
        """One actor step on :math:`-Q_r + \\rho \\lambda (Q_c - C_s) + \\kappa_a \\|\\mu\\|^2`
        (:math:`\\rho`: :attr:`penalty_ramp`).

        Only the heads the actor needs are evaluated, with frozen critic weights (gradients flow to
        the actions). Returns the loss, the mean :math:`Q_r`, the mean :math:`Q_c` (``None``
        without a cost critic) and the mean :math:`|\\mu(s)|`.
        """
        actions_pi = self.actor(obs)
        q_pi = self.critic(obs, actions_pi, heads=self.critic.actor_heads, detach_params=True)
        qr_pi = q_pi[0]
        actor_loss = -qr_pi.mean()
        qc_mean = None
        if self.critic.n_cost_critics > 0:
            qc_mean = q_pi[1:].max(dim=0).values.mean()
            weight = self.lagrange_multiplier * self.penalty_ramp
            if weight > 0:
                actor_loss = actor_loss + weight * (qc_mean - self.discounted_cost_limit)
            if self.normalize_actor_loss:
                actor_loss = actor_loss / (1.0 + weight)
            if self.lagrange is not None and self.multiplier_update == "qc":
                self.lagrange.update(float(qc_mean.detach()), self.discounted_cost_limit)
            qc_mean = qc_mean.detach()
        if self.action_l2 > 0:
            actor_loss = actor_loss + self.action_l2 * actions_pi.pow(2).mean()
        self.actor.optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor.optimizer.step()
        return actor_loss.detach(), qr_pi.mean().detach(), qc_mean, actions_pi.detach().abs().mean()

    def _update_targets(self) -> None:
        """Polyak averaging of actor and critic targets in one fused call."""
        with th.no_grad():
            th._foreach_lerp_(self._target_params, self._online_params, self.tau)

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
        # greedy_every's signal reads one episode in n: each of its updates stands for n, so that the
        # multiplier moves as fast per env step as with every episode counted
        self.lagrange.update(signal, float(self.cost_limit), weight=float(self.greedy_every or 1))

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
            # the global NumPy generator, which seed=... seeds (as SB3's action_space.sample)
            random_mask = np.random.random_sample(n_envs) < self.random_exploration  # noqa: NPY002
            if random_mask.any():
                buffer_action = buffer_action.copy()
                buffer_action[random_mask] = np.random.uniform(  # noqa: NPY002
                    -1.0, 1.0, size=(int(random_mask.sum()), buffer_action.shape[1])
                )
                action = self.policy.unscale_action(buffer_action)
        greedy = self._greedy_mask(n_envs)
        if greedy.any():
            # greedy_every's episodes: the deterministic policy, what the budget is meant for
            policy_action, _ = self.predict(self._last_obs, deterministic=True)
            buffer_action = buffer_action.copy()
            buffer_action[greedy] = self.policy.scale_action(np.asarray(policy_action))[greedy]
            action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    @property
    def greedy_every(self) -> int | None:
        """``lagrangian_kwargs["greedy_every"]`` of a Lagrangian run, else ``None``."""
        if self.lagrange is None:
            return None
        return self.lagrangian_kwargs.get("greedy_every")

    def _greedy_mask(self, n_envs: int) -> np.ndarray:
        """Which envs run the deterministic policy in their current episode (``greedy_every``)."""
        if self.greedy_every is None:
            return np.zeros(n_envs, dtype=bool)
        if self._greedy_episodes is None or len(self._greedy_episodes) != n_envs:
            self._greedy_episodes = np.zeros(n_envs, dtype=bool)
            self._episodes_finished = np.zeros(n_envs, dtype=np.int64)
        return self._greedy_episodes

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
        if self.policy.normalize_observations and self.policy.vector_keys:
            original = self._last_original_obs if self._vec_normalize_env is not None else new_obs
            self._normalizer_pending.append(
                {key: np.array(value, copy=True) for key, value in self.policy.as_dict(original).items()}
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
            self._greedy_episodes = self._episodes_finished = None
            # a new run resets the envs: episodes start again
            self._episode_start_distances = {}
        if (
            self.policy.normalize_observations
            and self.policy.vector_keys
            and reset_num_timesteps
            and self._last_obs is not None
        ):
            # the first observations of the run (env.reset) count as well
            first = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
            self._normalizer_pending.append(
                {key: np.array(value, copy=True) for key, value in self.policy.as_dict(first).items()}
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
                self._ep_cost_running[idx] += _finite_cost(cost, idx)
            if idx not in self._episode_start_distances:
                # the observation this step started from: the episode's first one (goal envs)
                self._episode_start_distances[idx] = goal_distance(self._last_obs, idx)
            if dones[idx]:
                episode_cost = None
                if cost is not None:
                    episode_cost = float(self._ep_cost_running[idx])
                    self.ep_cost_buffer.append(episode_cost)
                    if self._close_episode_for_multiplier(idx):
                        self._pending_episode_costs.append(episode_cost)
                self._ep_cost_running[idx] = 0.0
                for key in FINAL_ERROR_KEYS:
                    if key in info:
                        self.final_error_buffers.setdefault(
                            key, deque(maxlen=self._stats_window_size)
                        ).append(float(info[key]))
                progress = goal_progress(
                    self._episode_start_distances.pop(idx, None),
                    goal_distance(info.get("terminal_observation")),
                )
                self._check_collapse(info.get("is_success"), episode_cost, progress)

    def _close_episode_for_multiplier(self, env_index: int) -> bool:
        """The multiplier's bookkeeping at the end of an episode of env ``env_index``: returns whether
        the episode feeds the episodic / PID signal, and (with ``greedy_every``) decides whether the
        env's next episode is a deterministic one."""
        every = self.greedy_every
        if every is None:
            return True
        greedy = self._greedy_mask(len(self._ep_cost_running))
        counts = bool(greedy[env_index])
        assert self._episodes_finished is not None
        self._episodes_finished[env_index] += 1
        greedy[env_index] = (
            self._episodes_finished[env_index] % every == 0 and self.num_timesteps >= self.learning_starts
        )
        return counts

    def _check_collapse(
        self, success: Any, episode_cost: float | None, progress: float | None = None
    ) -> None:
        monitor = self.collapse_monitor
        if monitor is None or not monitor.add_episode(
            None if success is None else float(success), episode_cost, progress
        ):
            return
        message = (
            f"{type(self).__name__} looks collapsed to 'never approach': no success in the last "
            f"{monitor.window} episodes, the episodic cost fell to {monitor.mean_cost:.3g} (peak "
            f"{monitor.peak_cost:.3g}), and the policy stands still (actor's mean |action| "
            f"{monitor.mean_action_magnitude:.3f}, episodes cover {monitor.mean_progress:.2f} of their "
            f"goal distance), for {monitor.window} episodes more. The cost term and the action penalty "
            "outweigh a reward that is never reached: look at "
            f"{COLLAPSE_CAUSES[self.cost_method]} (now action_l2={self.action_l2}, "
            f"lambda={self.lagrange_multiplier:.3g}, cost_limit={self.cost_limit})"
        )
        warnings.warn(message, UserWarning, stacklevel=2)
        self.logger.log(message)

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
        self: SelfCostTD3,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "CostTD3",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCostTD3:
        if (
            not isinstance(total_timesteps, numbers.Integral)
            or isinstance(total_timesteps, bool)
            or total_timesteps < 0
        ):
            raise ValueError(f"total_timesteps must be an int >= 0 (env steps), got {total_timesteps!r}")
        return super().learn(
            total_timesteps=int(total_timesteps),
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfCostTD3],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCostTD3:
        """Load a model saved by :meth:`save` (see ``stable_baselines3`` ``BaseAlgorithm.load``).

        Files saved before the critic layout was recorded (``share_cost_trunk`` missing from their
        ``policy_kwargs``) get it from their critic weights, so they load whatever the default is;
        files saved before an attribute of :data:`ATTRIBUTES_OF_OLDER_FILES` existed get the value
        that reproduces how they were trained (``penalty_ramp_success=None``: no ramp).

        :raises ValueError: when the file is not a complete saved model (see
            :func:`~sb3_cher.cher.save_util.check_saved_model`).
        """
        check_saved_model(path)
        custom_objects = with_critic_layout(path, custom_objects)
        kwargs = with_defaults_of_the_time(path, kwargs, ATTRIBUTES_OF_OLDER_FILES, custom_objects)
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
        previous = getattr(self, "replay_buffer", None)
        super().load_replay_buffer(path, truncate_last_traj=truncate_last_traj)
        mismatch = space_mismatch(
            (self.replay_buffer.observation_space, self.replay_buffer.action_space),
            (self.observation_space, self.action_space),
        )
        if mismatch:
            if previous is None:
                del self.replay_buffer
            else:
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
            "collapse_monitor",
            "_episode_start_distances",
            "_online_params",
            "_target_params",
            "_normalizer_pending",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        if self.lagrange is not None:
            state_dicts += ["lagrange", "lagrange.optimizer"]
        return state_dicts, []


# --------------------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------------------
def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}: expected one of {', '.join(repr(c) for c in choices)}")


def _number(name: str, value: Any) -> float:
    """A real number (Python or NumPy scalar, not a bool) as a finite float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def _non_negative(name: str, value: Any) -> float:
    try:
        number = _number(name, value)
    except ValueError:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}") from None
    if number < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return number


def _int_at_least(name: str, value: Any, low: int) -> None:
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (numbers.Integral, np.integer))
        or value < low
    ):
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


def _check_algorithm_numbers(
    tau: Any, gamma: Any, batch_size: Any, buffer_size: Any, learning_starts: Any
) -> None:
    """The arguments whose bad values gave NaN weights or silent no-ops, refused by name."""
    tau_value = _number("tau", tau)
    if not 0.0 < tau_value <= 1.0:
        raise ValueError(f"tau (soft target update) must be in (0, 1], got {tau!r}")
    gamma_value = _number("gamma", gamma)
    if not 0.0 <= gamma_value <= 1.0:
        raise ValueError(f"gamma (discount) must be in [0, 1], got {gamma!r}")
    _int_at_least("batch_size", batch_size, 1)
    _int_at_least("buffer_size", buffer_size, 1)
    _int_at_least("learning_starts", learning_starts, 0)


def _clip_bounds_argument(value: Any, reward_plus_cost: bool) -> bool | tuple[float, float]:
    """``clip_reward_q`` as a bool or a ``(low, high)`` tuple of floats (lists converted)."""
    if isinstance(value, (bool, np.bool_)):
        if value and reward_plus_cost:
            raise ValueError(
                "clip_reward_q=True clips to the range of sparse -1/0 rewards, which reward_plus_cost "
                "leaves: pass clip_reward_q=(low, high) explicitly"
            )
        return bool(value)
    if isinstance(value, (tuple, list)) and len(value) == 2:
        low, high = (_number("clip_reward_q bound", bound) for bound in value)
        if low < high:
            return (low, high)
    raise ValueError(f"clip_reward_q must be a bool or a (low, high) pair with low < high, got {value!r}")


def _penalty_ramp_argument(value: Any) -> float | None:
    """``penalty_ramp_success``: ``None`` or a success rate in (0, 1]."""
    if value is None:
        return None
    try:
        rate = _number("penalty_ramp_success", value)
    except ValueError:
        rate = math.nan
    if not 0.0 < rate <= 1.0:
        raise ValueError(f"penalty_ramp_success must be None or a success rate in (0, 1], got {value!r}")
    return rate


def _penalty_warm_start_argument(value: Any) -> tuple[float, float] | None:
    """``penalty_warm_start``: ``None`` or a ``(weight >= 0, share in (0, 1))`` pair (lists converted)."""
    if value is None:
        return None
    if isinstance(value, (tuple, list)) and len(value) == 2:
        try:
            weight = _non_negative("penalty_warm_start weight", value[0])
            share = _number("penalty_warm_start share", value[1])
        except ValueError:
            share = math.nan
        if 0.0 < share < 1.0:
            return (weight, share)
    raise ValueError(
        "penalty_warm_start must be None or a (weight, share) pair: weight >= 0, the penalty weight of the "
        f"first share of training, and share in (0, 1), got {value!r}"
    )


def _lagrangian_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """``lagrangian_kwargs`` completed with :data:`LAGRANGIAN_DEFAULTS` and checked."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(LAGRANGIAN_DEFAULTS))
    if unknown:
        raise ValueError(
            f"unknown lagrangian_kwargs key(s) {unknown}; valid keys: {sorted(LAGRANGIAN_DEFAULTS)}"
        )
    options = {**LAGRANGIAN_DEFAULTS, **options}
    _check_choice("lagrangian_kwargs update", options["update"], MULTIPLIER_UPDATES)
    for key in ("learning_rate", "initial_value", "pid_kp", "pid_ki", "pid_kd", "pid_ema_alpha"):
        options[key] = _non_negative(f"lagrangian_kwargs {key}", options[key])
    if not options["learning_rate"] > 0:
        raise ValueError(f"lagrangian_kwargs learning_rate must be > 0, got {options['learning_rate']}")
    if options["upper_bound"] is not None:
        options["upper_bound"] = _number("lagrangian_kwargs upper_bound", options["upper_bound"])
    greedy_every = options["greedy_every"]
    if greedy_every is not None:
        number = _number("lagrangian_kwargs greedy_every", greedy_every)
        if not number.is_integer() or number < 1:
            raise ValueError(
                f"lagrangian_kwargs greedy_every must be an integer >= 1 or None, got {greedy_every!r}"
            )
        if options["update"] == "qc":
            raise ValueError(
                "lagrangian_kwargs greedy_every chooses the episodes of the episodic and PID signals; "
                "the 'qc' signal reads the cost critic, not episodes"
            )
        options["greedy_every"] = int(greedy_every)
    return options


def _finite_cost(cost: Any, env_index: int) -> float:
    value = float(cost)
    if not math.isfinite(value):
        raise ValueError(
            f"info['cost'] of env {env_index} is {value}: the cost must be a finite number (a NaN or "
            "infinite cost would poison the critics' and the actor's weights)"
        )
    return value
