"""Two-stream (siamese) PointNet for relative rotation and object classification (paper Sec. 5.1).

Paper branch: both clouds pass through one shared 3-layer PointNet (per-point 1x1 convolutions 64-128-512
with batch norm, then max-pooling); an MLP maps the two global features to the latent ``P_c``; a rotation
head regresses 9 numbers, and a classification head predicts the object class from ``P_c``.

Correspondence branch (``PointNetConfig.correspondence``, on by default): a second shared PointNet
describes every point by rotation-invariant point-pair features of its ``k`` nearest neighbours (distances
and angles between normals and offsets, as in PPF-FoldNet) plus its global context; descriptors of the
two clouds are matched by a softmax (soft correspondences, DCP-style), and the matched points give a
weighted cross-covariance ``M_corr = sum_i w_i (b_hat_i - b_bar)(a_i - a_bar)^T``. The network's 3x3
output is ``M_corr + M_head`` projected onto SO(3) by SVD inside the network. Measured on this machine:
the paper branch alone, after 1000 steps, still predicted the identity for every pair (its regression
has to learn the frame dependence ``R -> Q R Q^T`` from data), whereas the correspondence branch is
equivariant by construction, so it learns in a few hundred steps. On objects with rotational symmetry
(the cube) invariant descriptors cannot tell symmetric points apart, ``M_corr`` shrinks, and the paper
branch, which sees absolute orientation, takes over.

The reference (Huang et al. 2021) concatenated the two frames point by point, which presumes the same
points in both frames; here each cloud is encoded on its own, because a LiDAR samples different surface
points in every frame.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from sb3_cher.perception.rotations import project_to_so3


@dataclass
class PointNetConfig:
    """Architecture of :class:`RelativeRotationNet`.

    :param in_channels: per-point channels (6: point + normal).
    :param encoder_channels: widths of the shared per-point layers.
    :param latent_dims: widths of the MLP producing ``P_c`` (the last is ``P_c``'s size).
    :param head_hidden: hidden width of the rotation and classification heads.
    :param num_classes: classes of the classification head (0 disables it).
    :param dropout: dropout before the classifier's last layer.
    :param correspondence: add the soft-correspondence branch (see the module docstring).
    :param neighbors: neighbours per point of the invariant local features.
    :param descriptor_channels: widths of the per-point descriptor layers (the last is the descriptor).
    """

    in_channels: int = 6
    encoder_channels: tuple[int, ...] = (64, 128, 512)
    latent_dims: tuple[int, ...] = (512, 256)
    head_hidden: int = 128
    num_classes: int = 0
    dropout: float = 0.3
    correspondence: bool = True
    neighbors: int = 12
    descriptor_channels: tuple[int, ...] = (32, 128, 64)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> PointNetConfig:
        known = {k: v for k, v in values.items() if k in cls.__dataclass_fields__}
        for key in ("encoder_channels", "latent_dims", "descriptor_channels"):
            if key in known:
                known[key] = tuple(int(v) for v in known[key])
        return cls(**known)


def _mlp(dims: list[int]) -> nn.Sequential:
    """Linear + BatchNorm1d + ReLU blocks (batch norm after every fully connected layer, as the paper)."""
    layers: list[nn.Module] = []
    for fan_in, fan_out in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(fan_in, fan_out), nn.BatchNorm1d(fan_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class PointwiseBatchNorm(nn.BatchNorm1d):
    """Batch norm over the channels of channels-last ``(B, N, C)`` per-point features."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


def _pointwise(dims: list[int], last_activation: bool = True, last_norm: bool = True) -> nn.Sequential:
    """Shared per-point layers (a 1x1 convolution written as ``Linear`` on channels-last points, which the
    CPU runs faster), each followed by batch norm and ReLU."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(dims[:-1], dims[1:])):
        last = i == len(dims) - 2
        layers.append(nn.Linear(fan_in, fan_out))
        if not last or last_norm:
            layers.append(PointwiseBatchNorm(fan_out))
        if not last or last_activation:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class PointNetEncoder(nn.Module):
    """Shared per-point MLP (1x1 conv + batch norm + ReLU) and a symmetric max-pool over points.

    :param in_channels: channels per point.
    :param channels: output width of each layer.
    """

    def __init__(self, in_channels: int = 6, channels: tuple[int, ...] = (64, 128, 512)) -> None:
        super().__init__()
        # PointNet leaves the last layer linear (no ReLU) before pooling.
        self.layers = _pointwise([in_channels, *channels], last_activation=False)
        self.out_channels = channels[-1]

    def forward(self, cloud: torch.Tensor) -> torch.Tensor:
        """:param cloud: ``(B, N, C)``. :return: ``(B, out_channels)`` global feature."""
        return self.layers(cloud).amax(dim=1)


def nearest_neighbors(points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``(B, N, k)`` of the ``k`` nearest other points of each point (unordered).

    On the CPU, numpy's ``argpartition`` is about 4x faster than ``torch.topk`` on 128 x 128 distance
    matrices (measured here); neighbour indices carry no gradient, so leaving torch costs nothing.
    """
    with torch.no_grad():
        distances = torch.cdist(points, points)
        distances.diagonal(dim1=1, dim2=2).fill_(float("inf"))  # a point is not its own neighbour
        if distances.device.type == "cpu":
            return torch.from_numpy(np.argpartition(distances.numpy(), k - 1, axis=2)[..., :k])
        return distances.topk(k, dim=2, largest=False).indices


def invariant_point_features(cloud: torch.Tensor, neighbors: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation-invariant features of every point of centred ``(B, N, 6)`` clouds.

    :return: ``(pair features (B, N, k, 4), point features (B, N, 2))``: for each of the ``k`` nearest
        neighbours ``j`` of point ``i``, the point-pair feature ``(|d|, n_i . d^, n_j . d^, n_i . n_j)``
        with ``d = p_j - p_i``; for the point itself ``(|p_i|, n_i . p_i^)`` (distance to the centroid).
    """
    points, normals = cloud[..., :3], cloud[..., 3:6]
    k = min(neighbors, points.shape[1] - 1)
    index = nearest_neighbors(points, k)
    batch = torch.arange(points.shape[0], device=points.device)[:, None, None]
    offsets = points[batch, index] - points.unsqueeze(2)
    length = offsets.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    direction = offsets / length
    normal_i = normals.unsqueeze(2).expand_as(direction)
    normal_j = normals[batch, index]
    pair = torch.cat(
        [
            length,
            (normal_i * direction).sum(-1, keepdim=True),
            (normal_j * direction).sum(-1, keepdim=True),
            (normal_i * normal_j).sum(-1, keepdim=True),
        ],
        dim=-1,
    )
    radius = points.norm(dim=-1, keepdim=True)
    radial = (normals * points).sum(-1, keepdim=True) / radius.clamp_min(1e-9)
    return pair, torch.cat([radius, radial], dim=-1)


class InvariantDescriptor(nn.Module):
    """Per-point descriptors from invariant features: a PointNet over each point's neighbours (max-pool
    over neighbours), then a per-point MLP on ``[local, point features, global context]``.

    :param neighbors: neighbours per point.
    :param channels: widths; ``channels[0]`` is the local feature, the last the descriptor size.
    """

    def __init__(self, neighbors: int = 12, channels: tuple[int, ...] = (32, 128, 64)) -> None:
        super().__init__()
        self.neighbors = neighbors
        local = channels[0]
        # Linear layers on the last axis (channels-last): on the CPU this is several times faster than
        # 1x1 Conv2d + BatchNorm2d over the (points x neighbours) grid, which dominated the run time.
        self.local = nn.Sequential(
            nn.Linear(4, local // 2),
            nn.ReLU(inplace=True),
            nn.Linear(local // 2, local),
            nn.ReLU(inplace=True),
        )
        hidden = channels[1]
        self.point = _pointwise([local + 2, hidden])
        self.out = nn.Sequential(_pointwise([2 * hidden, hidden]), nn.Linear(hidden, channels[-1]))
        self.global_channels = hidden

    def forward(self, cloud: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:return: ``(unit descriptors (B, N, D), invariant global feature (B, hidden))``."""
        pair, point = invariant_point_features(cloud, self.neighbors)
        local = self.local(pair).amax(dim=2)  # (B, N, C): max over the neighbours
        hidden = self.point(torch.cat([local, point], dim=2))
        context = hidden.amax(dim=1, keepdim=True)
        descriptor = self.out(torch.cat([hidden, context.expand_as(hidden)], dim=2))
        return nn.functional.normalize(descriptor, dim=-1), context.squeeze(1)


def soft_correspondence_covariance(
    cloud_a: torch.Tensor, cloud_b: torch.Tensor, descriptor_a: torch.Tensor, descriptor_b: torch.Tensor,
    log_scale: torch.Tensor, weight_logits: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """Weighted cross-covariance ``sum_i w_i (b_hat_i - b_bar)(a_i - a_bar)^T`` of soft matches.

    ``b_hat_i = sum_j softmax_j(s <d_a_i, d_b_j>) b_j`` is the descriptor-weighted mean of cloud b's
    points for point ``i`` of cloud a; ``w = softmax(weight_logits)`` over the points of a. The SVD
    projection of the result is the weighted Procrustes (Kabsch) rotation taking a to b.
    """
    similarity = torch.einsum("bnd,bmd->bnm", descriptor_a, descriptor_b) * log_scale.exp()
    matched = torch.softmax(similarity, dim=2) @ cloud_b[..., :3]
    weights = torch.softmax(weight_logits, dim=1).unsqueeze(-1)  # (B, N, 1)
    source = cloud_a[..., :3]
    source_mean = (weights * source).sum(1, keepdim=True)
    matched_mean = (weights * matched).sum(1, keepdim=True)
    return torch.einsum("bni,bnj->bij", weights * (matched - matched_mean), source - source_mean)


class RelativeRotationNet(nn.Module):
    """Siamese PointNet: ``(cloud_a, cloud_b) -> (R, logits, P_c)`` with ``R`` in SO(3) taking a to b.

    :param config: architecture.
    """

    def __init__(self, config: PointNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or PointNetConfig()
        cfg = self.config
        self.encoder = PointNetEncoder(cfg.in_channels, cfg.encoder_channels)
        self.descriptor: InvariantDescriptor | None = None
        latent_in = 2 * self.encoder.out_channels
        if cfg.correspondence:
            self.descriptor = InvariantDescriptor(cfg.neighbors, cfg.descriptor_channels)
            self.match_log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
            self.match_weight = nn.Linear(cfg.descriptor_channels[-1], 1)
            latent_in += 2 * self.descriptor.global_channels
        self.latent = _mlp([latent_in, *cfg.latent_dims])
        latent_size = cfg.latent_dims[-1]
        self.rotation_head = nn.Sequential(
            _mlp([latent_size, cfg.head_hidden]), nn.Linear(cfg.head_hidden, 9)
        )
        nn.init.zeros_(self.rotation_head[-1].weight)
        with torch.no_grad():
            # Paper branch alone: start at the identity (most pairs of a tracked object are small turns).
            # With correspondences: start at zero so the geometric estimate leads from the first step.
            start = torch.zeros(9) if cfg.correspondence else torch.eye(3).reshape(9)
            self.rotation_head[-1].bias.copy_(start)
        self.classifier: nn.Module | None = None
        if cfg.num_classes > 0:
            self.classifier = nn.Sequential(
                _mlp([latent_size, cfg.head_hidden]),
                nn.Dropout(cfg.dropout),
                nn.Linear(cfg.head_hidden, cfg.num_classes),
            )

    def _check(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> None:
        if cloud_a.shape[0] != cloud_b.shape[0]:
            raise ValueError(f"batch sizes differ: {cloud_a.shape[0]} vs {cloud_b.shape[0]}")
        if cloud_a.shape[-1] != self.config.in_channels or cloud_b.shape[-1] != self.config.in_channels:
            raise ValueError(
                f"clouds must have {self.config.in_channels} channels, "
                f"got {cloud_a.shape[-1]} and {cloud_b.shape[-1]}"
            )

    def _shared(self, module: nn.Module, cloud_a: torch.Tensor, cloud_b: torch.Tensor):
        """Run a shared module on both clouds (one pass when the sizes agree)."""
        if cloud_a.shape[1] == cloud_b.shape[1]:
            out = module(torch.cat([cloud_a, cloud_b], dim=0))
            if isinstance(out, tuple):
                return tuple(o.chunk(2, dim=0) for o in out)
            return out.chunk(2, dim=0)
        out_a, out_b = module(cloud_a), module(cloud_b)
        if isinstance(out_a, tuple):
            return tuple(zip(out_a, out_b))
        return out_a, out_b

    def _matrices(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """``(M_head (B, 3, 3), M_corr (B, 3, 3) or None, P_c (B, latent))``."""
        self._check(cloud_a, cloud_b)
        feature_a, feature_b = self._shared(self.encoder, cloud_a, cloud_b)
        parts = [feature_a, feature_b]
        covariance = None
        if self.descriptor is not None:
            descriptors, contexts = self._shared(self.descriptor, cloud_a, cloud_b)
            (descriptor_a, descriptor_b), (context_a, context_b) = descriptors, contexts
            parts += [context_a, context_b]
            weight_logits = self.match_weight(descriptor_a).squeeze(-1)
            covariance = soft_correspondence_covariance(
                cloud_a, cloud_b, descriptor_a, descriptor_b, self.match_log_scale, weight_logits
            )
        latent = self.latent(torch.cat(parts, dim=1))
        return self.rotation_head(latent).reshape(-1, 3, 3), covariance, latent

    def forward(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """:param cloud_a: ``(B, N, C)`` centred, normalised clouds of frame a.
        :param cloud_b: ``(B, M, C)`` clouds of frame b.
        :return: ``(rotation (B, 3, 3) taking a to b, class logits (B, K) or None, P_c (B, latent))``.
        """
        head, covariance, latent = self._matrices(cloud_a, cloud_b)
        rotation = project_to_so3(head if covariance is None else head + covariance)
        logits = self.classifier(latent) if self.classifier is not None else None
        return rotation, logits, latent

    def hypotheses(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> torch.Tensor:
        """Candidate rotations ``(B, H, 3, 3)`` for a refinement stage: the network's output first, then
        (with the correspondence branch) the correspondence branch's Procrustes rotation on its own.

        Measured on an intermediate checkpoint (750 steps, unseen objects, uniform SO(3) rotations): the
        combined output erred by 64 deg (median), the correspondence branch alone by 21 deg; on the cube
        the combined output erred by 5.7 deg, the branch alone by 132 deg. Neither is best everywhere, so
        the hybrid refines both and keeps the better fit.
        """
        head, covariance, _ = self._matrices(cloud_a, cloud_b)
        if covariance is None:
            return project_to_so3(head).unsqueeze(1)
        return torch.stack([project_to_so3(head + covariance), project_to_so3(covariance)], dim=1)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
