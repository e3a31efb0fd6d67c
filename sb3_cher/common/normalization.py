"""Running mean / standard deviation normalisation kept as torch buffers.

OpenAI baselines HER normalises observations and goals with running statistics clipped at
:math:`\\pm 5`; it matters for sample efficiency. Keeping the statistics as registered buffers of a
``torch.nn.Module`` makes them part of the policy's ``state_dict``, so they survive
``save``/``load`` and apply inside ``predict()`` without any wrapper.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn


class RunningMeanStd(nn.Module):
    """Running mean and variance of a vector (parallel Welford / Chan et al. update).

    :param shape: shape of one sample
    :param epsilon: initial pseudo-count, avoids a division by zero before the first update
    """

    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor

    def __init__(self, shape: tuple[int, ...], epsilon: float = 1e-4) -> None:
        super().__init__()
        # float64 statistics: millions of float32 updates would otherwise drift
        self.register_buffer("mean", th.zeros(shape, dtype=th.float64))
        self.register_buffer("var", th.ones(shape, dtype=th.float64))
        self.register_buffer("count", th.tensor(epsilon, dtype=th.float64))

    @th.no_grad()
    def update(self, batch: np.ndarray | th.Tensor) -> None:
        """Merge a batch of samples (first dimension = samples) into the statistics."""
        batch_t = th.as_tensor(batch, dtype=th.float64, device=self.mean.device)
        batch_t = batch_t.reshape(-1, *self.mean.shape)
        if batch_t.shape[0] == 0:
            return
        batch_mean = batch_t.mean(dim=0)
        batch_var = batch_t.var(dim=0, unbiased=False)
        batch_count = batch_t.shape[0]
        delta = batch_mean - self.mean
        total = self.count + batch_count
        new_mean = self.mean + delta * batch_count / total
        m2 = (
            self.var * self.count
            + batch_var * batch_count
            + delta.square() * self.count * batch_count / total
        )
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)


class DictObservationNormalizer(nn.Module):
    """Normalise and concatenate the entries of a ``Dict`` observation into one flat tensor.

    Each key is normalised as :math:`\\mathrm{clip}((x - \\mu) / \\max(\\sigma, \\epsilon), -c, c)`.
    ``achieved_goal`` and ``desired_goal`` share one set of statistics (both are goals, and HER
    feeds achieved goals in the place of desired ones). The keys are concatenated in sorted order,
    as SB3's ``CombinedExtractor`` does.

    :param observation_space: the ``Dict`` observation space (``Box`` entries only)
    :param normalize: whether to normalise; when ``False`` the module only flattens and concatenates
    :param clip: clipping range :math:`c` of the normalised values (OpenAI HER: 5)
    :param epsilon: lower bound :math:`\\epsilon` of the standard deviation (OpenAI HER: 0.01)
    """

    GOAL_KEYS = ("achieved_goal", "desired_goal")

    def __init__(
        self,
        observation_space: spaces.Dict,
        normalize: bool = True,
        clip: float = 5.0,
        epsilon: float = 1e-2,
    ) -> None:
        super().__init__()
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(
                "DictObservationNormalizer needs a gymnasium.spaces.Dict observation space, "
                f"got {observation_space}"
            )
        if clip <= 0:
            raise ValueError(f"normalization clip must be > 0, got {clip}")
        if epsilon <= 0:
            raise ValueError(f"normalization epsilon must be > 0, got {epsilon}")
        self.keys = sorted(observation_space.spaces.keys())
        self.sizes: list[int] = []
        for key in self.keys:
            subspace = observation_space.spaces[key]
            if not isinstance(subspace, spaces.Box) or len(subspace.shape) != 1:
                raise ValueError(
                    f"observation entry {key!r} must be a 1-D gymnasium.spaces.Box (vector), got {subspace}"
                )
            self.sizes.append(int(subspace.shape[0]))
        self.normalize = normalize
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.stat_name = {key: ("goal" if key in self.GOAL_KEYS else key) for key in self.keys}
        goal_keys = [key for key in self.keys if key in self.GOAL_KEYS]
        goal_sizes = {self.sizes[self.keys.index(key)] for key in goal_keys}
        if len(goal_sizes) > 1:
            # goals of different sizes cannot share statistics
            self.stat_name = {key: key for key in self.keys}
        self.stats = nn.ModuleDict()
        for key, size in zip(self.keys, self.sizes):
            name = self.stat_name[key]
            if name not in self.stats:
                self.stats[name] = RunningMeanStd((size,))
        self.output_dim = int(sum(self.sizes))

    @th.no_grad()
    def update(self, observations: Mapping[str, np.ndarray | th.Tensor]) -> None:
        """Update the statistics with a batch of (unnormalised) observations."""
        if not self.normalize:
            return
        grouped: dict[str, list[np.ndarray]] = {}
        for key in self.keys:
            value = observations[key]
            value_np = value.detach().cpu().numpy() if isinstance(value, th.Tensor) else np.asarray(value)
            grouped.setdefault(self.stat_name[key], []).append(value_np.reshape(-1, value_np.shape[-1]))
        for name, values in grouped.items():
            self.stats[name].update(np.concatenate(values, axis=0))

    def forward(self, observations: Mapping[str, th.Tensor]) -> th.Tensor:
        """Return the normalised, concatenated observation of shape ``(batch, output_dim)``."""
        parts = []
        for key in self.keys:
            value = observations[key].float()
            value = value.reshape(-1, value.shape[-1])
            if self.normalize:
                stats = self.stats[self.stat_name[key]]
                std = stats.var.sqrt().clamp_min(self.epsilon).float()
                value = ((value - stats.mean.float()) / std).clamp(-self.clip, self.clip)
            parts.append(value)
        return th.cat(parts, dim=1)
