"""Policies of CHER: a deterministic actor and fused reward/cost critics.

The reward critics :math:`Q_r(s, a, g)` and the cost critics :math:`Q_c(s, a, g)` are the heads of
one *ensemble* MLP whose layers are batched matrix products over a stacked weight of shape
``(n_heads, in, out)``: all heads run in one forward pass (``torch.baddbmm``) instead of one small
network after the other, which is where a CPU spends its time at batch 256.
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import create_mlp, get_actor_critic_arch
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_cher.cher.observations import (
    BOX_KEY,
    EncodedObservation,
    as_dict_space,
    flat_dim,
    make_image_extractor,
    network_input,
    preprocess_entry,
    split_observation_keys,
)
from sb3_cher.common.normalization import DictObservationNormalizer

#: The paper's networks: 4 fully connected layers of which 3 hidden layers of 256 units.
DEFAULT_NET_ARCH = [256, 256, 256]


class EnsembleLinear(nn.Module):
    """``n_members`` independent linear layers evaluated in one batched matrix product.

    Each member is initialised as ``torch.nn.Linear`` would be (uniform in
    :math:`\\pm 1/\\sqrt{in}`), so an ensemble of one behaves like one ``nn.Linear``.

    :param n_members: number of independent layers
    :param in_features: input size
    :param out_features: output size
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(n_members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: th.Tensor, members: slice | None = None, detach_params: bool = False) -> th.Tensor:
        """Apply the layers.

        :param x: input of shape ``(n, batch, in)`` (``n`` = number of selected members) or
            ``(batch, in)``, which is then shared by all selected members
        :param members: contiguous subset of members to evaluate (a view, no copy); all by default
        :param detach_params: use detached weights: gradients flow to ``x`` only. The actor loss
            needs :math:`\\nabla_a Q` but not the critic's weight gradients, which would be thrown away.
        """
        weight, bias = self.weight, self.bias
        if members is not None:
            weight, bias = weight[members], bias[members]
        if detach_params:
            weight, bias = weight.detach(), bias.detach()
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(weight.shape[0], -1, -1)
        return th.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleQNetwork(nn.Module):
    """Reward and cost Q-functions as the heads of one ensemble MLP.

    Head layout: reward heads ``0 .. n_reward-1``, then cost heads ``n_reward .. n_reward+n_cost-1``.
    :meth:`forward` returns a tensor of shape ``(n_heads, batch, 1)``.

    With ``share_cost_trunk=False`` every head is a separate network (the paper's separate
    parameters :math:`\\phi` and :math:`\\eta`), evaluated together. With ``share_cost_trunk=True``
    each reward network gets a second output, its cost head: the cost critic then shares the hidden
    layers of the reward critic and costs almost nothing extra (as many cost heads as reward heads).

    :param input_dim: size of the (normalised, flattened) observation
    :param action_dim: size of the action
    :param n_reward_critics: number of reward heads (2 for TD3's clipped double Q, 1 for DDPG)
    :param n_cost_critics: number of cost heads (0 when no cost critic is needed)
    :param net_arch: hidden layer sizes
    :param activation_fn: activation between layers
    :param ortho_init: orthogonal initialisation (as in the paper's Algorithm 1) instead of
        PyTorch's default uniform initialisation
    :param share_cost_trunk: cost heads as second outputs of the reward networks
    :param image_extractor: encoder of the image entries (see :mod:`sb3_cher.cher.observations`),
        whose features are appended to the flat input (``input_dim`` excludes them); shared by the heads
    """

    def __init__(
        self,
        input_dim: int,
        action_dim: int,
        n_reward_critics: int,
        n_cost_critics: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        ortho_init: bool = False,
        share_cost_trunk: bool = False,
        image_extractor: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.image_extractor = image_extractor
        if image_extractor is not None:
            input_dim += int(image_extractor.features_dim)
        if n_reward_critics < 1:
            raise ValueError(f"n_critics (reward critics) must be >= 1, got {n_reward_critics}")
        if n_cost_critics < 0:
            raise ValueError(f"n_cost_critics must be >= 0, got {n_cost_critics}")
        if len(net_arch) == 0:
            raise ValueError("the critic net_arch must have at least one hidden layer")
        self.share_cost_trunk = share_cost_trunk and n_cost_critics > 0
        if self.share_cost_trunk and n_cost_critics != n_reward_critics:
            raise ValueError(
                "share_cost_trunk=True gives every reward critic one cost head: n_cost_critics must equal "
                f"n_critics ({n_reward_critics}), got {n_cost_critics}"
            )
        self.n_reward_critics = n_reward_critics
        self.n_cost_critics = n_cost_critics
        self.n_heads = n_reward_critics + n_cost_critics
        # separate networks: one member per head; shared trunk: one member per reward critic, 2 outputs
        self.n_members = n_reward_critics if self.share_cost_trunk else self.n_heads
        sizes = [input_dim + action_dim, *net_arch, 2 if self.share_cost_trunk else 1]
        self.layers = nn.ModuleList(
            EnsembleLinear(self.n_members, i, o) for i, o in zip(sizes[:-1], sizes[1:])
        )
        self.activation = activation_fn()
        if ortho_init:
            for index, layer in enumerate(self.layers):
                gain = 1.0 if index == len(self.layers) - 1 else math.sqrt(2.0)
                with th.no_grad():
                    for member in range(self.n_members):
                        # the stored weight is (in, out): initialise an (out, in) matrix as nn.Linear has
                        matrix = th.empty(layer.out_features, layer.in_features)
                        nn.init.orthogonal_(matrix, gain=gain)
                        layer.weight[member].copy_(matrix.T)
                    layer.bias.zero_()

    def forward(
        self,
        features: th.Tensor | EncodedObservation,
        actions: th.Tensor,
        heads: slice | None = None,
        detach_params: bool = False,
    ) -> th.Tensor:
        """Evaluate the selected heads (all by default) in one pass: shape ``(n_selected, batch, 1)``.

        :param detach_params: no gradients for the critic's weights (image encoder included): the
            actor loss needs the gradient with respect to the actions only
        """
        x = th.cat([network_input(features, self.image_extractor, no_grad=detach_params), actions], dim=1)
        last = len(self.layers) - 1
        # a contiguous range of heads is a contiguous range of members, unless the trunk is shared
        members = None if self.share_cost_trunk else heads
        for index, layer in enumerate(self.layers):
            x = layer(x, members, detach_params)
            if index != last:
                x = self.activation(x)
        if self.share_cost_trunk:
            # (members, batch, [reward, cost]) -> (reward heads then cost heads, batch, 1)
            x = th.cat([x[..., :1], x[..., 1:]], dim=0)
            if heads is not None:
                x = x[heads]
        return x

    @property
    def actor_heads(self) -> slice:
        """The heads the actor loss needs, contiguous: the last reward head, then all cost heads."""
        return slice(self.n_reward_critics - 1, self.n_heads)


class DeterministicActor(nn.Module):
    """Deterministic policy :math:`\\mu(s, g)` with a ``tanh`` output in :math:`[-1, 1]`.

    :param input_dim: size of the (normalised, flattened) observation
    :param action_dim: size of the action
    :param net_arch: hidden layer sizes
    :param activation_fn: activation between layers
    :param ortho_init: orthogonal initialisation instead of PyTorch's default
    :param image_extractor: encoder of the image entries, trained with the actor (``input_dim``
        excludes its features)
    """

    def __init__(
        self,
        input_dim: int,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        ortho_init: bool = False,
        image_extractor: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.image_extractor = image_extractor
        if image_extractor is not None:
            input_dim += int(image_extractor.features_dim)
        self.mu = nn.Sequential(
            *create_mlp(input_dim, action_dim, net_arch, activation_fn, squash_output=True)
        )
        if ortho_init:
            linears = [module for module in self.mu if isinstance(module, nn.Linear)]
            for index, linear in enumerate(linears):
                gain = 1.0 if index == len(linears) - 1 else math.sqrt(2.0)
                nn.init.orthogonal_(linear.weight, gain=gain)
                nn.init.zeros_(linear.bias)

    def forward(self, features: th.Tensor | EncodedObservation) -> th.Tensor:
        return self.mu(network_input(features, self.image_extractor))


class CHERPolicy(BasePolicy):
    """Actor, fused reward/cost critics and their target networks, with observation normalisation.

    The policy of :class:`~sb3_cher.cher.cost_td3.CostTD3`, :class:`~sb3_cher.cher.cost_ddpg.CostDDPG`
    and :class:`~sb3_cher.cher.cher.CHER` (``"MlpPolicy"`` and ``"MultiInputPolicy"`` both name it).
    Observations are read as :mod:`sb3_cher.cher.observations` describes: float vectors normalised
    (running mean/std, clipped), discrete and binary entries flattened, images encoded by a NatureCNN
    in each network. The normaliser lives in the policy as torch buffers: it is saved with the
    policy and applied in :meth:`predict`.

    :param observation_space: a ``Box`` or a ``Dict`` of ``Box`` / ``MultiBinary`` / ``Discrete`` /
        ``MultiDiscrete`` entries
    :param action_space: ``Box`` action space
    :param lr_schedule: learning-rate schedule (actor and critics)
    :param net_arch: hidden layers, a list (shared by actor and critics) or ``dict(pi=[...], qf=[...])``;
        default ``[256, 256, 256]`` (the paper's 4 fully connected layers)
    :param activation_fn: activation function (ReLU as in the paper)
    :param n_critics: number of reward critics (2: TD3's clipped double Q; 1: DDPG)
    :param n_cost_critics: number of cost critics; with 2, the maximum of the two (a pessimistic
        estimate) is used; 0 disables the cost critic
    :param normalize_observations: normalise the float vector entries with running statistics
    :param normalization_clip: clip range of the normalised values (OpenAI HER: 5)
    :param ortho_init: orthogonal initialisation (the paper's Algorithm 1)
    :param share_cost_trunk: give each reward critic a second output as its cost head (default;
        ``n_cost_critics`` then follows ``n_critics``): an update then costs no more than SB3's
        TD3 update, and on the dual arm it learned as well as separate cost networks (see
        ``docs/algorithms/cher.md``). ``False``: separate cost networks, the paper's design
    :param optimizer_class: optimiser of actor and critics
    :param optimizer_kwargs: extra optimiser arguments (besides the learning rate); Adam and AdamW
        default to ``fused=True``
    """

    actor: DeterministicActor
    actor_target: DeterministicActor
    critic: EnsembleQNetwork
    critic_target: EnsembleQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        n_critics: int = 2,
        n_cost_critics: int = 1,
        normalize_observations: bool = True,
        normalization_clip: float = 5.0,
        ortho_init: bool = False,
        share_cost_trunk: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"CHER policies need a Box action space, got {action_space}")
        self.input_keys = split_observation_keys(as_dict_space(observation_space))
        optimizer_kwargs = dict(optimizer_kwargs or {})
        if optimizer_class in (th.optim.Adam, th.optim.AdamW):
            # the fused (single-kernel) Adam step is about 3x faster than the default per-tensor
            # loop on a CPU (measured: 2.2 ms vs 6.3 ms for the paper's critics), same arithmetic
            optimizer_kwargs.setdefault("fused", True)
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        if net_arch is None:
            net_arch = list(DEFAULT_NET_ARCH)
        self.net_arch = net_arch
        self.actor_arch, self.critic_arch = get_actor_critic_arch(net_arch)
        self.activation_fn = activation_fn
        self.n_critics = n_critics
        self.n_cost_critics = n_cost_critics
        self.normalize_observations = normalize_observations
        self.normalization_clip = normalization_clip
        self.ortho_init = ortho_init
        self.share_cost_trunk = share_cost_trunk
        if share_cost_trunk and n_cost_critics > 0:
            self.n_cost_critics = n_critics
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        dict_space = as_dict_space(self.observation_space)
        self.vector_keys, self.flat_keys, self.image_keys = self.input_keys
        self.obs_normalizer = DictObservationNormalizer(
            spaces.Dict({key: dict_space.spaces[key] for key in self.vector_keys}),
            normalize=self.normalize_observations,
            clip=self.normalization_clip,
        )
        input_dim = self.obs_normalizer.output_dim + sum(
            flat_dim(dict_space.spaces[key]) for key in self.flat_keys
        )
        action_dim = get_action_dim(self.action_space)

        def actor() -> DeterministicActor:
            return DeterministicActor(
                input_dim=input_dim,
                action_dim=action_dim,
                net_arch=self.actor_arch,
                activation_fn=self.activation_fn,
                ortho_init=self.ortho_init,
                image_extractor=make_image_extractor(dict_space, self.image_keys),
            )

        def critic() -> EnsembleQNetwork:
            return EnsembleQNetwork(
                input_dim=input_dim,
                action_dim=action_dim,
                n_reward_critics=self.n_critics,
                n_cost_critics=self.n_cost_critics,
                net_arch=self.critic_arch,
                activation_fn=self.activation_fn,
                ortho_init=self.ortho_init,
                share_cost_trunk=self.share_cost_trunk,
                image_extractor=make_image_extractor(dict_space, self.image_keys),
            )

        self.actor = actor()
        self.actor_target = actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic = critic()
        self.critic_target = critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        # reward and cost heads share one optimiser: Adam is element-wise, so this equals one
        # optimiser per critic with the same learning rate
        self.actor.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.critic.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        # target networks are never trained
        self.actor_target.train(False)
        self.critic_target.train(False)
        for parameter in [*self.actor_target.parameters(), *self.critic_target.parameters()]:
            parameter.requires_grad_(False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                n_critics=self.n_critics,
                n_cost_critics=self.n_cost_critics,
                normalize_observations=self.normalize_observations,
                normalization_clip=self.normalization_clip,
                ortho_init=self.ortho_init,
                share_cost_trunk=self.share_cost_trunk,
                lr_schedule=self._dummy_schedule,  # not needed to load the policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
            )
        )
        return data

    @staticmethod
    def as_dict(observation: Any) -> dict[str, Any]:
        """An observation as a ``Dict`` observation (a ``Box`` one under :data:`BOX_KEY`)."""
        return observation if isinstance(observation, dict) else {BOX_KEY: observation}

    def normalize_obs(self, observation: PyTorchObs) -> th.Tensor | EncodedObservation:
        """The input of actor and critics: the normalised vector entries and flattened discrete
        entries in one tensor, with the image entries beside it when there are any."""
        observation = self.as_dict(observation)
        dict_space = as_dict_space(self.observation_space)
        parts = [self.obs_normalizer(observation)] if self.vector_keys else []
        parts += [
            preprocess_entry(observation[key], dict_space.spaces[key]).reshape(observation[key].shape[0], -1)
            for key in self.flat_keys
        ]
        flat = th.cat(parts, dim=1) if parts else None
        if not self.image_keys:
            assert flat is not None
            return flat
        images = {key: preprocess_entry(observation[key], dict_space.spaces[key]) for key in self.image_keys}
        if flat is None:
            flat = th.zeros(next(iter(images.values())).shape[0], 0, device=self.device)
        return EncodedObservation(flat, images)

    def forward(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # the policy is deterministic: ``deterministic`` is ignored (exploration noise is added by CHER)
        return self.actor(self.normalize_obs(observation))

    def set_training_mode(self, mode: bool) -> None:
        """Put actor and critic in training or evaluation mode (targets stay in evaluation mode)."""
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode


#: SB3's names: the same policy reads ``Box`` and ``Dict`` observations.
CostTD3Policy = CHERPolicy
MlpPolicy = CHERPolicy
MultiInputPolicy = CHERPolicy
