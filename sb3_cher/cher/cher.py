"""CHER: Constrained Hindsight Experience Replay (penalty and Lagrangian), CostTD3/CostDDPG with HER."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_cher.cher.buffers import CostHerReplayBuffer
from sb3_cher.cher.cost_ddpg import DDPG_SETTINGS
from sb3_cher.cher.cost_td3 import (
    COST_METHODS,
    FINAL_ERROR_KEYS,
    MULTIPLIER_UPDATES,
    CostTD3,
    _check_choice,
    _non_negative,
)
from sb3_cher.cher.policies import CHERPolicy
from sb3_cher.cher.save_util import check_saved_model, saved_policy_kwargs

__all__ = [
    "CHER",
    "COST_METHODS",
    "DEPRECATED_LAGRANGIAN_ARGUMENTS",
    "FINAL_ERROR_KEYS",
    "DEFAULT_PENALTY_WARM_START",
    "MODES",
    "MULTIPLIER_UPDATES",
    "check_saved_model",
    "saved_policy_kwargs",
]

SelfCHER = TypeVar("SelfCHER", bound="CHER")

MODES = ("td3", "ddpg")
#: CHER's ``penalty_warm_start``: CHER-P weighs the cost by at least 1 for the first two thirds of
#: training, then by ``penalty_coef`` (measured in ``docs/algorithms/cher.md``).
DEFAULT_PENALTY_WARM_START = (1.0, 2.0 / 3.0)
#: Keyword arguments of CHER before ``lagrangian_kwargs`` and the key each became (still accepted,
#: with a ``DeprecationWarning``; files saved with them load as before).
DEPRECATED_LAGRANGIAN_ARGUMENTS = {
    "multiplier_update": "update",
    "lagrangian_lr": "learning_rate",
    "lagrangian_init": "initial_value",
    "lagrangian_upper": "upper_bound",
    "lagrangian_optimizer_class": "optimizer_class",
    "pid_kp": "pid_kp",
    "pid_ki": "pid_ki",
    "pid_kd": "pid_kd",
}


class CHER(CostTD3):
    """Constrained Hindsight Experience Replay (CHER): :class:`~sb3_cher.cher.cost_td3.CostTD3`
    (or :class:`~sb3_cher.cher.cost_ddpg.CostDDPG` with ``mode="ddpg"``) on goal environments.

    A goal-conditioned deterministic actor-critic trained on hindsight-relabelled transitions, with a
    cost critic :math:`Q_c(s, a, g)` next to the reward critic :math:`Q_r(s, a, g)` and an actor that
    trades reward for cost (Algorithm 1 of "A Learning System for Motion Planning of Free-Float
    Dual-Arm Space Manipulator towards Non-Cooperative Object"):

    - ``cost_method="penalty"`` (CHER-P, Eqs. 11-12): actor loss
      :math:`-Q_r + \\lambda_p (Q_c - C_s)` with a constant ``penalty_coef`` :math:`\\lambda_p \\ge 0`;
    - ``cost_method="lagrangian"`` (CHER-L, Eqs. 13-15): the same loss with a learned multiplier
      :math:`\\lambda_l \\ge 0` (options in ``lagrangian_kwargs``);
    - ``cost_method="none"``: plain HER; with ``reward_plus_cost=True`` the paper's HER-R+C
      baseline (the cost is folded into the reward, no cost critic).

    What CHER adds to CostTD3: the :class:`~sb3_cher.cher.buffers.CostHerReplayBuffer` (``future``
    strategy, 4 relabelled goals per real transition; relabelled transitions keep their cost),
    observation normalisation on by default (OpenAI HER's running statistics, for the float vector
    entries; binary and discrete entries are flattened, images go through a NatureCNN), and OpenAI
    HER's defaults: ``learning_starts=1000``, ``tau=0.05``, ``gamma=0.98``,
    ``random_exploration=0.3`` and Gaussian exploration noise of std ``noise_std=0.2``; OpenAI HER's
    action L2 penalty (1.0) is off by default (``action_l2=0``, see below). The cost enters the actor's
    loss with the training success rate (``penalty_ramp_success``) and, for CHER-P, at a weight of at
    least 1 for the first two thirds of training (``penalty_warm_start``).

    The environment reports the per-step cost in ``info["cost"]``. The other arguments are
    :class:`~sb3_cher.cher.cost_td3.CostTD3`'s; the ones CHER adds or sets differently:

    :param policy: ``"MultiInputPolicy"`` (or a :class:`~sb3_cher.cher.policies.CHERPolicy` subclass)
    :param env: a goal environment (``Dict`` observations with ``achieved_goal``/``desired_goal``,
        a vectorised ``compute_reward``), or its registered ID
    :param learning_starts: environment steps of uniformly random actions before learning
        (must exceed one episode: HER samples only complete episodes)
    :param batch_size: minibatch size (paper / OpenAI HER: 256)
    :param tau: soft target update coefficient, :math:`1 - \\chi` in Eq. 10-2
    :param gamma: reward discount :math:`\\gamma_r` (0.98 = 1 - 1/50, as OpenAI HER for 50-step episodes)
    :param action_noise: exploration noise; ``None`` uses Gaussian noise of std ``noise_std``
    :param replay_buffer_class: replay buffer; default :class:`CostHerReplayBuffer`
    :param policy_delay: actor and target updates every ``policy_delay`` critic updates
        (``None``: 2 in TD3 mode, 1 in DDPG mode)
    :param target_policy_noise: std of TD3's target policy smoothing noise (``None``: 0.2 / 0 in DDPG mode)
    :param mode: ``"td3"`` (twin reward critics, delayed actor, target smoothing) or ``"ddpg"``
        (the paper's setting, :class:`~sb3_cher.cher.cost_ddpg.CostDDPG`'s: one reward critic,
        ``policy_delay=1``, no target smoothing)
    :param penalty_ramp_success: the training success rate at which the cost term of the actor
        loss reaches its full weight :math:`\\lambda` (:math:`\\lambda_p`, or CHER-L's multiplier;
        below it the actor uses :math:`\\lambda \\hat s / s^*`, see
        :class:`~sb3_cher.cher.cost_td3.CostTD3`); default 0.5: on goal envs whose hazard lies on the
        direct path a cost weighed in before the first successes made CHER-P and CHER-L learn to
        stay away (``docs/algorithms/cher.md``). ``None``: the full weight from the first update
        (the paper's, and the Table 1 configs')
    :param penalty_warm_start: ``(weight, share)``: CHER-P weighs the cost by
        :math:`\\max(w, \\lambda_p)` for the first ``share`` of training, then by ``penalty_coef``
        (see :class:`~sb3_cher.cher.cost_td3.CostTD3`); default :data:`DEFAULT_PENALTY_WARM_START`
        (1 for the first two thirds): at ``penalty_coef`` 0.25 or 0.5 CHER-P kept the straight, costly
        way on goal envs whose way round costs no reward, and learned the way round at 1
        (``docs/algorithms/cher.md``). Only ``cost_method="penalty"`` reads it; a ``penalty_coef``
        of 1 or more is not changed. ``None``: the constant ``penalty_coef`` (the paper's, and the
        Table 1 configs')
    :param action_l2: weight of the action L2 penalty :math:`\\mathbb{E}[\\|\\mu(s)\\|^2]` in the
        actor loss; default 0 (OpenAI HER: 1.0, which the Table 1 configs and the shipped ``cher-p``
        pin): on the constrained goal envs it pulled the actor toward the straight, costly way
        (``docs/algorithms/cher.md``, "Defaults on constrained goal envs")
    :param random_exploration: probability of a uniformly random action after ``learning_starts``
        (OpenAI HER: 0.3)
    :param noise_std: std of the default Gaussian exploration noise (OpenAI HER: 0.2)
    :param policy_kwargs: policy arguments, e.g. ``net_arch``, ``n_cost_critics``,
        ``normalize_observations`` (on by default; see :class:`~sb3_cher.cher.policies.CHERPolicy`)
    :param deprecated_kwargs: the multiplier's options under their former names
        (:data:`DEPRECATED_LAGRANGIAN_ARGUMENTS`), with a ``DeprecationWarning``
    """

    policy: CHERPolicy  # type: ignore[assignment]
    replay_buffer: ReplayBuffer
    default_normalize_observations: ClassVar[bool] = True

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
        lagrangian_kwargs: dict[str, Any] | None = None,
        normalize_actor_loss: bool = False,
        penalty_ramp_success: float | None = 0.5,
        penalty_warm_start: tuple[float, float] | list[float] | None = DEFAULT_PENALTY_WARM_START,
        action_l2: float = 0.0,
        clip_reward_q: bool | tuple[float, float] | list[float] = False,
        random_exploration: float = 0.3,
        noise_std: float = 0.2,
        collapse_window: int | None = 100,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **deprecated_kwargs: Any,
    ) -> None:
        _check_choice("mode", mode, MODES)
        noise_std = _non_negative("noise_std", noise_std)
        lagrangian_kwargs = _with_deprecated_arguments(lagrangian_kwargs, deprecated_kwargs)
        ddpg = mode == "ddpg"
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("n_critics", DDPG_SETTINGS["n_critics"] if ddpg else 2)
        if replay_buffer_class is None:
            replay_buffer_class = CostHerReplayBuffer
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
            policy_delay=(DDPG_SETTINGS["policy_delay"] if ddpg else 2)
            if policy_delay is None
            else policy_delay,
            target_policy_noise=(DDPG_SETTINGS["target_policy_noise"] if ddpg else 0.2)
            if target_policy_noise is None
            else target_policy_noise,
            target_noise_clip=target_noise_clip,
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
            _init_setup_model=False,
        )
        observation_space = getattr(self, "observation_space", None)  # not set when loading without env
        if observation_space is not None and not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                "CHER needs a goal environment with a Dict observation space ('observation', "
                f"'achieved_goal', 'desired_goal'), got {observation_space}; for other envs use CostTD3"
            )
        self.mode = mode
        self.noise_std = noise_std
        if self.action_noise is None and noise_std > 0 and getattr(self, "action_space", None) is not None:
            action_dim = int(np.prod(self.action_space.shape))
            self.action_noise = NormalActionNoise(np.zeros(action_dim), noise_std * np.ones(action_dim))
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._adopt_saved_lagrangian_arguments()
        if (
            self.env is None
            and self.replay_buffer is None
            and issubclass(self.replay_buffer_class, HerReplayBuffer)
        ):
            raise ValueError(
                "CHER with a hindsight replay buffer needs its environment: CHER.load(path, env=env) "
                "(the buffer recomputes rewards of relabelled goals with env.compute_reward)"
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
        super()._setup_model()
        self._warn_vec_normalized_goals()

    def _warn_vec_normalized_goals(self) -> None:
        """VecNormalize's goal statistics are one per key, which hindsight relabelling mixes up."""
        vec_normalize = self._vec_normalize_env
        if vec_normalize is None or not vec_normalize.norm_obs:
            return
        if not issubclass(self.replay_buffer_class, HerReplayBuffer):
            return
        if {"achieved_goal", "desired_goal"} <= set(vec_normalize.norm_obs_keys or []):
            warnings.warn(
                "VecNormalize normalises achieved_goal and desired_goal with separate running statistics, "
                "so the achieved goals hindsight relabelling puts in place of desired goals reach the "
                "networks on another scale. Measured on ConstrainedPointGoal-v0 (plain HER, 20k steps, "
                "seeds 0-4): 0-100 % test success with VecNormalize (0 % in 3 of 5 seeds, with or without "
                "CHER's normaliser) against 100 % in every seed with CHER's normaliser alone, which shares "
                "one set of goal statistics. Use "
                "VecNormalize(norm_obs=False) (zoo: normalize: False) and CHER's normaliser",
                UserWarning,
                stacklevel=3,
            )

    def _adopt_saved_lagrangian_arguments(self) -> None:
        """Files saved before ``lagrangian_kwargs`` hold the multiplier's options as attributes."""
        legacy = {
            name: self.__dict__.pop(name) for name in DEPRECATED_LAGRANGIAN_ARGUMENTS if name in self.__dict__
        }
        if legacy:
            self.lagrangian_kwargs = {
                **self.lagrangian_kwargs,
                **{DEPRECATED_LAGRANGIAN_ARGUMENTS[name]: value for name, value in legacy.items()},
            }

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


def _with_deprecated_arguments(
    lagrangian_kwargs: dict[str, Any] | None, deprecated_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """``lagrangian_kwargs`` with the multiplier's options given under their former names."""
    unknown = sorted(set(deprecated_kwargs) - set(DEPRECATED_LAGRANGIAN_ARGUMENTS))
    if unknown:
        raise TypeError(f"CHER got unexpected keyword argument(s) {unknown}")
    options = dict(lagrangian_kwargs or {})
    for name, value in deprecated_kwargs.items():
        key = DEPRECATED_LAGRANGIAN_ARGUMENTS[name]
        warnings.warn(
            f"CHER({name}=...) is deprecated: pass lagrangian_kwargs=dict({key}=...)",
            DeprecationWarning,
            stacklevel=3,
        )
        if key in options:
            raise ValueError(f"{name} and lagrangian_kwargs[{key!r}] both given: keep lagrangian_kwargs")
        options[key] = value
    return options
