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
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from sb3_cher.perception.kernels import (
    alignment_starts_kernel,
    network_pair_kernel,
    point_pair_features_kernel,
    refine_alignment_kernel,
)
from sb3_cher.perception.rotations import project_to_so3

#: What the classification head can read (:attr:`PointNetConfig.classifier_input`).
CLASSIFIER_INPUTS = ("latent", "pooled")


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
    :param refine_iterations: learned alignment iterations after the first estimate
        (:func:`refine_alignment`; 0: the first estimate is the output). Needs ``correspondence``.
    :param refine_hypotheses: starting poses the iterations run from at inference (the first estimate,
        the correspondence branch's own estimate, the identity; the best-scoring result is the output).
    :param refine_extra_iterations: iterations appended at inference (not trained): copies of the last
        trained one with its distance weight ``beta`` times ``refine_extra_beta_factor``, a sharper,
        more local matching that closes the last degree on single pairs (RPM-Net likewise runs more
        iterations at test time than in training). Off by default: in the tracking loop the sharper
        matching made the network's global estimates settle on symmetric copies of the satellite
        (``docs/modules/perception.md``).
    :param refine_extra_beta_factor: see ``refine_extra_iterations``.
    :param classifier_input: what the classification head reads: ``"latent"`` (``P_c``, the paper's) or
        ``"pooled"`` (:data:`CLASSIFIER_INPUTS`: the global features of both clouds, each pooled by max
        and by mean over the points: the encoder's last layer and, with ``correspondence``, the
        invariant branch's hidden layer). ``P_c`` is trained for the rotation; the pooled features carry
        more of the shape (measured in ``sb3_cher/pretrained/pose_estimator.md``). Either way the head
        reads the rotation path without changing it.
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
    refine_iterations: int = 0
    refine_hypotheses: int = 3
    refine_extra_iterations: int = 0
    refine_extra_beta_factor: float = 4.0
    classifier_input: str = "latent"

    def __post_init__(self) -> None:
        if self.classifier_input not in CLASSIFIER_INPUTS:
            raise ValueError(
                f"classifier_input must be one of {CLASSIFIER_INPUTS}, got {self.classifier_input!r}"
            )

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

    def pooled(self, cloud: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(max-pooled, mean-pooled)`` global features ``(B, out_channels)`` each, from one pass of the
        per-point layers (the max is :meth:`forward`'s, bit for bit)."""
        points = self.layers(cloud)
        return points.amax(dim=1), points.mean(dim=1)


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

    def forward(self, cloud: torch.Tensor, with_mean: bool = False) -> tuple[torch.Tensor, ...]:
        """:return: ``(unit descriptors (B, N, D), invariant global feature (B, hidden))``, the global
        feature max-pooled over the points; with ``with_mean``, also its mean-pooled twin (B, hidden)."""
        pair, point = invariant_point_features(cloud, self.neighbors)
        local = self.local(pair).amax(dim=2)  # (B, N, C): max over the neighbours
        hidden = self.point(torch.cat([local, point], dim=2))
        context = hidden.amax(dim=1, keepdim=True)
        descriptor = self.out(torch.cat([hidden, context.expand_as(hidden)], dim=2))
        out = (nn.functional.normalize(descriptor, dim=-1), context.squeeze(1))
        return (*out, hidden.mean(dim=1)) if with_mean else out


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


def weighted_procrustes(
    source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rigid transform ``(R (B, 3, 3), t (B, 3))`` minimising ``sum_i w_i |R s_i + t - t_i|^2``.

    :param source: ``(B, N, 3)`` points.
    :param target: ``(B, N, 3)`` their (soft) matches.
    :param weights: ``(B, N)`` non-negative weights, summing to 1 over the points.
    """
    w = weights.unsqueeze(-1)
    source_mean = (w * source).sum(1, keepdim=True)
    target_mean = (w * target).sum(1, keepdim=True)
    covariance = torch.einsum("bni,bnj->bij", w * (target - target_mean), source - source_mean)
    rotation = project_to_so3(covariance)
    translation = target_mean.squeeze(1) - torch.einsum("bij,bj->bi", rotation, source_mean.squeeze(1))
    return rotation, translation


def refine_alignment(
    cloud_a: torch.Tensor,
    cloud_b: torch.Tensor,
    similarity: torch.Tensor,
    point_logits: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    log_alpha: torch.Tensor,
    log_beta: torch.Tensor,
    log_gamma: torch.Tensor,
    slack: torch.Tensor,
) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
    """Learned iterative alignment: soft correspondences from descriptors *and* the current pose.

    Iteration ``k`` moves cloud a by the current ``(R, t)`` and matches each point ``i`` of it over the
    points ``j`` of b and one slack entry (no match: points of a that b does not show, the normal case
    between two partial views) with logits

    ``alpha_k <d_i, d_j> - beta_k |R a_i + t - b_j|^2 + gamma_k <R n_i, n_j>``, slack logit ``slack_k``;

    the matched points and each point's matched mass (times its learned weight) give the next pose by
    weighted Procrustes. ``similarity`` (descriptor products ``<d_i, d_j>``) is rotation invariant, so it
    is computed once; growing ``beta_k`` turn the early global matching into a local, ICP-like one (as
    RPM-Net's annealed matching does). The pose fed to the next iteration is detached (gradients flow
    through each iteration's own matching, not through the chain of poses).

    :param similarity: ``(B, N, M)`` products of unit descriptors.
    :param point_logits: ``(B, N)`` learned per-point weights (log scale).
    :param rotation: ``(B, 3, 3)`` starting rotations; ``translation``: ``(B, 3)``.
    :param log_alpha: ``(K,)``; ``log_beta``, ``log_gamma``, ``slack``: the same, per iteration.
    :return: ``(rotations per iteration, translations per iteration, inlier mass (B,) of the last)``.
    """
    points_a, normals_a = cloud_a[..., :3], cloud_a[..., 3:6]
    points_b, normals_b = cloud_b[..., :3], cloud_b[..., 3:6]
    rotations, translations = [], []
    mass = torch.ones(cloud_a.shape[:2], dtype=cloud_a.dtype, device=cloud_a.device)
    for k in range(log_beta.shape[0]):
        moved = torch.einsum("bij,bnj->bni", rotation, points_a) + translation.unsqueeze(1)
        turned = torch.einsum("bij,bnj->bni", rotation, normals_a)
        distance = torch.cdist(moved, points_b).square()
        logits = (
            log_alpha[k].exp() * similarity
            - log_beta[k].exp() * distance
            + log_gamma[k].exp() * (turned @ normals_b.transpose(1, 2))
        )
        logits = torch.cat([logits, slack[k].expand(*logits.shape[:2], 1)], dim=2)
        assignment = torch.softmax(logits, dim=2)
        mass = 1.0 - assignment[..., -1]  # (B, N): how much of point i found a match
        matched = assignment[..., :-1] @ points_b / mass.clamp_min(1e-6).unsqueeze(-1)
        weights = mass * torch.softmax(point_logits, dim=1)
        weights = weights / weights.sum(1, keepdim=True).clamp_min(1e-9)
        rotation, translation = weighted_procrustes(points_a, matched, weights)
        rotations.append(rotation)
        translations.append(translation)
        rotation, translation = rotation.detach(), translation.detach()
    return rotations, translations, mass.mean(dim=1)


def _run_shared(fn: Callable[[torch.Tensor], Any], cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> Any:
    """Run a weight-shared stage on both clouds: one pass when their sizes agree, else one each.

    Returns ``(out_a, out_b)``, or for a stage returning a tuple, the tuple of ``(a, b)`` pairs.
    """
    if cloud_a.shape[1] == cloud_b.shape[1]:
        out = fn(torch.cat([cloud_a, cloud_b], dim=0))
        if isinstance(out, tuple):
            return tuple(o.chunk(2, dim=0) for o in out)
        return out.chunk(2, dim=0)
    out_a, out_b = fn(cloud_a), fn(cloud_b)
    if isinstance(out_a, tuple):
        return tuple(zip(out_a, out_b))
    return out_a, out_b


def refine_from_starts(
    cloud_a: torch.Tensor,
    cloud_b: torch.Tensor,
    matching: tuple[torch.Tensor, torch.Tensor],
    starts: torch.Tensor,
    parameters: tuple[torch.Tensor, ...],
) -> tuple[list[torch.Tensor], torch.Tensor]:
    """:func:`refine_alignment` from each of ``H`` starting rotations ``starts`` ``(B, H, 3, 3)``, all
    ``B * H`` runs in one batch: ``(rotations per iteration, each (B, H, 3, 3); inlier mass (B, H))``."""
    similarity, point_logits = matching
    batch, count = starts.shape[:2]

    def tile(x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(1).expand(batch, count, *x.shape[1:]).reshape(batch * count, *x.shape[1:])

    rotations, _, mass = refine_alignment(
        tile(cloud_a), tile(cloud_b), tile(similarity), tile(point_logits),
        starts.reshape(batch * count, 3, 3), starts.new_zeros(batch * count, 3), *parameters,
    )  # fmt: skip
    return [r.reshape(batch, count, 3, 3) for r in rotations], mass.reshape(batch, count)


def _starts(head: torch.Tensor, covariance: torch.Tensor, count: int, project=None) -> torch.Tensor:
    """The first ``count`` of (first estimate, correspondence branch alone, identity): ``(B, H, 3, 3)``."""
    project = project or project_to_so3
    first = project(head + covariance)
    candidates = [first, project(covariance), torch.eye(3, dtype=head.dtype).expand_as(first)]
    return torch.stack(candidates[:count], dim=1)


def _best_refined(iterates: list[torch.Tensor], mass: torch.Tensor) -> torch.Tensor:
    """The last iterate of the starting pose whose alignment matched the most of cloud a: ``(B, 3, 3)``."""
    best = mass.argmax(dim=1)
    return iterates[-1][torch.arange(len(best)), best]


def _ranked_refined(iterates: list[torch.Tensor], mass: torch.Tensor) -> torch.Tensor:
    """All last iterates ``(B, H, 3, 3)``, best-matching first."""
    order = mass.argsort(dim=1, descending=True)
    return iterates[-1][torch.arange(len(order))[:, None], order]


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
        if cfg.refine_iterations > 0:
            if not cfg.correspondence:
                raise ValueError(
                    "refine_iterations > 0 needs the correspondence branch (correspondence=True)"
                )
            k = int(cfg.refine_iterations)
            # Match distances in normalised units (RMS radius 1): beta from 2 (global, descriptors lead)
            # to 2 * 4^(K-1) (a 0.1 offset then costs several logits: local, ICP-like).
            self.refine_log_alpha = nn.Parameter(torch.full((k,), math.log(10.0)))
            self.refine_log_beta = nn.Parameter(torch.log(2.0 * 4.0 ** torch.arange(k, dtype=torch.float32)))
            self.refine_log_gamma = nn.Parameter(torch.zeros(k))
            self.refine_slack = nn.Parameter(torch.zeros(k))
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
            # "pooled": max and mean of the encoder's (and the invariant branch's) features, both clouds.
            class_in = latent_size if cfg.classifier_input == "latent" else 2 * latent_in
            self.classifier = nn.Sequential(
                _mlp([class_in, cfg.head_hidden]),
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

    def _matrices(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, class_input: bool = False) -> tuple:
        """``(M_head (B, 3, 3), M_corr (B, 3, 3) or None, P_c (B, latent), matching)`` where ``matching``
        is ``(descriptor products (B, N, M), point weight logits (B, N))`` (``None`` without the
        correspondence branch), what the refinement iterations reuse; with ``class_input``, a fifth
        entry: what the classification head reads (``P_c``, or the pooled global features,
        :attr:`PointNetConfig.classifier_input`). The first four are the same either way, bit for bit."""
        self._check(cloud_a, cloud_b)
        pooled = class_input and self.config.classifier_input == "pooled"
        means: list[torch.Tensor] = []
        if pooled:
            (feature_a, feature_b), (mean_a, mean_b) = _run_shared(self.encoder.pooled, cloud_a, cloud_b)
            means += [mean_a, mean_b]
        else:
            feature_a, feature_b = _run_shared(self.encoder, cloud_a, cloud_b)
        parts = [feature_a, feature_b]
        covariance = matching = None
        if self.descriptor is not None:
            if pooled:
                descriptors, contexts, context_means = _run_shared(
                    lambda cloud: self.descriptor(cloud, with_mean=True), cloud_a, cloud_b
                )
                means += list(context_means)
            else:
                descriptors, contexts = _run_shared(self.descriptor, cloud_a, cloud_b)
            (descriptor_a, descriptor_b), (context_a, context_b) = descriptors, contexts
            parts += [context_a, context_b]
            weight_logits = self.match_weight(descriptor_a).squeeze(-1)
            covariance = soft_correspondence_covariance(
                cloud_a, cloud_b, descriptor_a, descriptor_b, self.match_log_scale, weight_logits
            )
            # Kept for the refinement iterations (invariant: computed once per pair).
            matching = (torch.einsum("bnd,bmd->bnm", descriptor_a, descriptor_b), weight_logits)
        latent = self.latent(torch.cat(parts, dim=1))
        out = (self.rotation_head(latent).reshape(-1, 3, 3), covariance, latent, matching)
        if not class_input:
            return out
        return (*out, torch.cat(parts + means, dim=1) if pooled else latent)

    def class_features(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> torch.Tensor:
        """What the classification head reads, ``(B, features)``: ``P_c`` or the pooled global features
        (:attr:`PointNetConfig.classifier_input`)."""
        return self._matrices(cloud_a, cloud_b, class_input=True)[4]

    def _refine(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, matching: tuple, starts: torch.Tensor,
        inference: bool = False,
    ) -> tuple[list[torch.Tensor], torch.Tensor]:  # fmt: skip
        """Refinement iterations from each of ``H`` starting rotations ``(B, H, 3, 3)`` (batched as
        ``B * H`` pairs): ``(rotations per iteration, each (B, H, 3, 3); inlier mass (B, H))``; with
        ``inference``, the extra iterations too."""
        parameters = self.refinement_parameters(inference)
        return refine_from_starts(cloud_a, cloud_b, matching, starts, parameters)

    def refinement_parameters(
        self, inference: bool = False, extra_beta_factors: Sequence[float] | None = None
    ) -> tuple[torch.Tensor, ...]:
        """``(log_alpha, log_beta, log_gamma, slack)`` of the refinement iterations; with ``inference``,
        followed by extra iterations: copies of the last trained one whose distance weight ``beta`` is
        multiplied by each of ``extra_beta_factors`` in turn, or, when that is ``None``, the config's
        ``refine_extra_iterations`` copies at ``refine_extra_beta_factor`` (see :class:`PointNetConfig`)."""
        trained = (self.refine_log_alpha, self.refine_log_beta, self.refine_log_gamma, self.refine_slack)
        if not inference:
            return trained
        if extra_beta_factors is None:
            extra_beta_factors = [self.config.refine_extra_beta_factor] * self.config.refine_extra_iterations
        count = len(extra_beta_factors)
        if count == 0:
            return trained
        log_alpha, log_beta, log_gamma, slack = trained
        factors = torch.tensor([float(f) for f in extra_beta_factors], dtype=log_beta.dtype)
        sharper = log_beta[-1:] + torch.log(factors)
        return tuple(
            torch.cat([p, tail])
            for p, tail in zip(
                trained,
                (
                    log_alpha[-1:].expand(count),
                    sharper,
                    log_gamma[-1:].expand(count),
                    slack[-1:].expand(count),
                ),
            )
        )

    def iterates(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, starts: int = 1
    ) -> tuple[torch.Tensor, list[torch.Tensor], torch.Tensor, torch.Tensor | None]:
        """Everything training needs: ``(first estimate (B, 3, 3), refinement iterates (each
        (B, H, 3, 3), from the first ``starts`` starting poses of :meth:`_starts`), inlier mass (B, H),
        class logits or None)``. Without refinement the list is empty."""
        classify = self.classifier is not None
        head, covariance, latent, matching, *features = self._matrices(cloud_a, cloud_b, classify)
        first = project_to_so3(head if covariance is None else head + covariance)
        logits = self.classifier(features[0]) if classify else None
        if self.config.refine_iterations == 0 or covariance is None:
            return first, [], first.new_ones(first.shape[0], 1), logits
        iterates, mass = self._refine(cloud_a, cloud_b, matching, _starts(head, covariance, starts))
        return first, iterates, mass, logits

    def forward(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """:param cloud_a: ``(B, N, C)`` centred, normalised clouds of frame a.
        :param cloud_b: ``(B, M, C)`` clouds of frame b.
        :return: ``(rotation (B, 3, 3) taking a to b, class logits (B, K) or None, P_c (B, latent))``.
        """
        classify = self.classifier is not None
        head, covariance, latent, matching, *features = self._matrices(cloud_a, cloud_b, classify)
        rotation = project_to_so3(head if covariance is None else head + covariance)
        if self.config.refine_iterations > 0 and covariance is not None:
            starts = _starts(head, covariance, self.config.refine_hypotheses)
            rotation = _best_refined(*self._refine(cloud_a, cloud_b, matching, starts, inference=True))
        logits = self.classifier(features[0]) if classify else None
        return rotation, logits, latent

    def hypotheses(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> torch.Tensor:
        """Candidate rotations ``(B, H, 3, 3)`` for a refinement stage: the network's output first, then
        (with the correspondence branch) the correspondence branch's Procrustes rotation on its own.

        Measured on an intermediate checkpoint (750 steps, unseen objects, uniform SO(3) rotations): the
        combined output erred by 64 deg (median), the correspondence branch alone by 21 deg; on the cube
        the combined output erred by 5.7 deg, the branch alone by 132 deg. Neither is best everywhere, so
        the hybrid refines both and keeps the better fit.
        """
        head, covariance, _, matching = self._matrices(cloud_a, cloud_b)
        if covariance is None:
            return project_to_so3(head).unsqueeze(1)
        if self.config.refine_iterations > 0:
            starts = _starts(head, covariance, self.config.refine_hypotheses)
            return _ranked_refined(*self._refine(cloud_a, cloud_b, matching, starts, inference=True))
        return torch.stack([project_to_so3(head + covariance), project_to_so3(covariance)], dim=1)


# ---------------------------------------------------------------------------- inference-only twin
Layer = tuple[torch.Tensor, torch.Tensor, bool]


def _fold_layers(module: nn.Module) -> list[Layer]:
    """Flatten ``Linear [+ BatchNorm1d] [+ ReLU]`` blocks (nested ``Sequential`` included) into
    ``(weight, bias, relu)`` triples with the batch norm (eval statistics) folded into the linear map:
    ``W' = s W``, ``b' = s (b - mu) + beta`` with ``s = gamma / sqrt(var + eps)``. Dropout is skipped (it
    is the identity in eval mode)."""
    flat: list[nn.Module] = []

    def visit(m: nn.Module) -> None:
        if isinstance(m, nn.Sequential):
            for child in m:
                visit(child)
        else:
            flat.append(m)

    visit(module)
    layers: list[Layer] = []
    for m in flat:
        if isinstance(m, nn.Linear):
            bias = m.bias if m.bias is not None else torch.zeros(m.out_features)
            layers.append((m.weight.detach().clone(), bias.detach().clone(), False))
        elif isinstance(m, nn.BatchNorm1d):
            if not layers:
                raise ValueError("batch norm without a preceding linear layer")
            weight, bias, relu = layers[-1]
            scale = (m.weight if m.affine else torch.ones_like(m.running_var)) / torch.sqrt(
                m.running_var + m.eps
            )
            shift = (m.bias if m.affine else torch.zeros_like(m.running_mean)) - scale * m.running_mean
            layers[-1] = ((scale[:, None] * weight).detach(), (scale * bias + shift).detach(), relu)
        elif isinstance(m, nn.ReLU):
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, True)
        elif isinstance(m, nn.Dropout):
            continue
        else:
            raise ValueError(f"cannot fold layer {type(m).__name__}")
    return layers


def _transposed(layers: list[Layer]) -> list[Layer]:
    """``(W^T, b, relu)`` triples, ``W^T`` contiguous, for :func:`_apply`."""
    return [(weight.t().contiguous(), bias, relu) for weight, bias, relu in layers]


def _apply(layers: list[Layer], x: torch.Tensor) -> torch.Tensor:
    """``x (..., C)`` through ``(W^T, b, relu)`` layers (:func:`_transposed`), as one ``addmm`` per layer
    on the rows of ``x``. A contiguous ``W^T`` and 2-D operands were measured 7 % faster over the twin's
    features at batch 1 than ``linear`` with ``W`` (15-35 % on the 128-wide layers); the results differ
    from it by float32 round-off only (7e-7 on the descriptor products)."""
    shape = x.shape
    x = x.reshape(-1, shape[-1])
    for weight_t, bias, relu in layers:
        x = torch.addmm(bias, x, weight_t)
        if relu:
            x = x.relu_()
    return x.reshape(*shape[:-1], x.shape[-1])


def _invariant_point_features_fast(cloud: torch.Tensor, neighbors: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`invariant_point_features` for inference, compiled
    (:func:`sb3_cher.perception.kernels.point_pair_features_kernel`): one loop per point finds its
    neighbours and writes their features, instead of a distance matrix, a partition and a dozen tensor
    operations. Same values up to float32 round-off and the order of the (max-pooled, hence unordered)
    neighbours."""
    pair, point = point_pair_features_kernel(np.ascontiguousarray(cloud.numpy(), dtype=np.float32), neighbors)
    return torch.from_numpy(pair), torch.from_numpy(point)


def _project_so3_inference(matrices: torch.Tensor) -> torch.Tensor:
    """Forward pass of :func:`~sb3_cher.perception.rotations.project_to_so3` without autograd
    bookkeeping: ``U diag(1, 1, det(U V^T)) V^T``."""
    u, _, vh = torch.linalg.svd(matrices)
    sign = torch.sign(torch.det(u @ vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    u = torch.cat([u[..., :2], u[..., 2:] * sign[..., None, None]], dim=-1)
    return u @ vh


class InferenceRotationNet:
    """Inference-only twin of a :class:`RelativeRotationNet` in eval mode, for fast CPU prediction.

    Every batch norm is folded into the linear layer before it, modules are replaced by plain tensor
    functions (no ``nn.Module`` call overhead, no autograd), the descriptor's ``[hidden, context]`` layer
    is split so the per-cloud context is multiplied once rather than once per point, the descriptor
    products are computed once, and with alignment iterations their starting poses and the iterations
    run compiled per pair (:meth:`_refined`); without them both candidate rotations are projected onto
    SO(3) by one batched SVD. Outputs equal the source network's (eval mode) to float32 round-off; the
    source is not modified and later changes to it are not seen.

    :param model: the trained network (its eval-mode batch-norm statistics are used whatever its mode).
    :param extra_beta_factors: alignment iterations appended at inference, one per factor (see
        :meth:`RelativeRotationNet.refinement_parameters`); ``None``: the model config's
        ``refine_extra_iterations``.
    """

    def __init__(self, model: RelativeRotationNet, extra_beta_factors: Sequence[float] | None = None) -> None:
        cfg = model.config
        self.config = cfg
        self.encoder = _transposed(_fold_layers(model.encoder.layers))
        self.descriptor: dict | None = None
        if model.descriptor is not None:
            d = model.descriptor
            out = _fold_layers(d.out)
            first_w, first_b, first_relu = out[0]
            hidden = d.global_channels
            self.descriptor = {
                "neighbors": d.neighbors,
                "local": _transposed(_fold_layers(d.local)),
                "point": _transposed(_fold_layers(d.point)),
                # out[0] acts on [hidden, context]: split its weight into the two halves (transposed).
                "out_hidden": (first_w[:, :hidden].t().contiguous(), first_b, first_relu),
                "out_context": first_w[:, hidden:].t().contiguous(),
                "out_rest": _transposed(out[1:]),
                "log_scale": model.match_log_scale.detach().clone(),
                "weight": (
                    model.match_weight.weight.detach().clone(),
                    model.match_weight.bias.detach().clone(),
                ),
            }
        self.refinement: tuple[np.ndarray, ...] | None = None
        #: ``exp(log_scale)`` of the descriptor matching, as :meth:`_refined` computes it.
        self._match_scale = (
            float(self.descriptor["log_scale"].exp()) if self.descriptor is not None else float("nan")
        )
        if cfg.refine_iterations > 0:
            log_alpha, log_beta, log_gamma, slack = (
                p.detach().double().numpy().copy()
                for p in model.refinement_parameters(inference=True, extra_beta_factors=extra_beta_factors)
            )
            self.refinement = (np.exp(log_alpha), np.exp(log_beta), np.exp(log_gamma), slack)
        self.latent = _transposed(_fold_layers(model.latent))
        self.rotation_head = _transposed(_fold_layers(model.rotation_head))
        self.classifier = (
            _transposed(_fold_layers(model.classifier)) if model.classifier is not None else None
        )
        self._packed = self._pack_for_one_pair()

    def _pack_for_one_pair(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The folded layers as :func:`~sb3_cher.perception.kernels.network_pair_kernel` takes them:
        ``(flat float32 weights, layer table, group ends)``; ``None`` where that kernel does not apply
        (no correspondence branch or no alignment iterations, or an encoder whose last layer has a
        ReLU, which would not commute with its max-pool's bias as the kernel assumes)."""
        d = self.descriptor
        if d is None or self.refinement is None or self.encoder[-1][2]:
            return None
        chunks: list[np.ndarray] = []
        rows: list[list[int]] = []
        size = 0

        def add(weight_t: torch.Tensor, bias: torch.Tensor | None, relu: bool) -> None:
            nonlocal size
            w = weight_t.detach().to(torch.float32).contiguous().numpy().ravel()
            chunks.append(w)
            row = [size, int(weight_t.shape[0]), int(weight_t.shape[1]), -1, int(relu)]
            size += w.size
            if bias is not None:
                b = bias.detach().to(torch.float32).contiguous().numpy().ravel()
                chunks.append(b)
                row[3] = size
                size += b.size
            rows.append(row)

        ends = []
        for group in (self.encoder, d["local"], d["point"]):
            for weight_t, bias, relu in group:
                add(weight_t, bias, relu)
            ends.append(len(rows))
        weight_t, bias, relu = d["out_hidden"]
        add(weight_t, bias, relu)
        add(d["out_context"], None, False)
        for weight_t, bias, relu in d["out_rest"]:
            add(weight_t, bias, relu)
        ends.append(len(rows))
        for group in (self.latent, self.rotation_head):
            for weight_t, bias, relu in group:
                add(weight_t, bias, relu)
            ends.append(len(rows))
        match_weight, match_bias = d["weight"]
        add(match_weight.t(), match_bias, False)
        return np.concatenate(chunks), np.array(rows, dtype=np.int64), np.array(ends, dtype=np.int64)

    @property
    def has_one_pair_kernel(self) -> bool:
        """Whether :meth:`rotation_one_pair` applies to this network (see :meth:`_pack_for_one_pair`)."""
        return self._packed is not None

    def rotation_one_pair(
        self, cloud_a: np.ndarray, cloud_b: np.ndarray, starts: int | None = None
    ) -> np.ndarray:
        """:meth:`__call__`'s rotation for one pair of centred ``(N, 6)`` / ``(M, 6)`` clouds, float64
        ``(3, 3)``: the features in one compiled call
        (:func:`~sb3_cher.perception.kernels.network_pair_kernel`) instead of the tensor path, whose few
        dozen operations cost more in dispatch than in arithmetic at batch 1; then the same starting
        poses and alignment iterations. The products run in BLAS (numpy's) instead of torch's, so the
        result equals the tensor path's to float32 round-off.

        :raises ValueError: if the network has no one-pair kernel (see :meth:`_pack_for_one_pair`) or the
            clouds do not have the network's channels."""
        if self._packed is None:
            raise ValueError(
                "this network has no one-pair kernel (it needs correspondences and alignment iterations)"
            )
        channels = self.config.in_channels
        a = np.ascontiguousarray(cloud_a, dtype=np.float32)
        b = np.ascontiguousarray(cloud_b, dtype=np.float32)
        if a.ndim != 2 or b.ndim != 2 or a.shape[1] != channels or b.shape[1] != channels:
            raise ValueError(f"need (N, {channels}) and (M, {channels}) clouds, got {a.shape} and {b.shape}")
        count = self._start_count(starts)
        head, similarity, logits = network_pair_kernel(a, b, *self._packed, self.descriptor["neighbors"])
        points_a = np.ascontiguousarray(a[:, :3], dtype=np.float64)
        points_b = np.ascontiguousarray(b[:, :3], dtype=np.float64)
        poses = alignment_starts_kernel(
            points_a, points_b, similarity, self._match_scale, logits, head.astype(np.float64), count
        )
        rotations, mass = refine_alignment_kernel(
            points_a, np.ascontiguousarray(a[:, 3:6], dtype=np.float64),
            points_b, np.ascontiguousarray(b[:, 3:6], dtype=np.float64),
            similarity, logits, poses, *self.refinement,
        )  # fmt: skip
        return rotations[int(np.argmax(mass))]

    def _encode(self, cloud: torch.Tensor, with_mean: bool = False):
        """The encoder's max-pooled global feature; with ``with_mean``, ``(max-pooled, mean-pooled)``."""
        weight, bias, relu = self.encoder[-1]
        hidden = _apply(self.encoder[:-1], cloud)
        if relu:
            points = _apply(self.encoder[-1:], hidden)
            return (points.amax(dim=1), points.mean(dim=1)) if with_mean else points.amax(dim=1)
        # Without a ReLU the bias commutes with the max-pool (and the mean): add it once per cloud.
        points = torch.matmul(hidden, weight)  # weight is W^T (_transposed)
        if with_mean:
            return points.amax(dim=1) + bias, points.mean(dim=1) + bias
        return points.amax(dim=1) + bias

    def _describe(self, cloud: torch.Tensor, with_mean: bool = False) -> tuple[torch.Tensor, ...]:
        """``(unit descriptors, max-pooled hidden feature)``, as :class:`InvariantDescriptor`; with
        ``with_mean``, also the mean-pooled hidden feature."""
        d = self.descriptor
        assert d is not None
        pair, point = _invariant_point_features_fast(cloud, d["neighbors"])
        # The last local layer's bias and ReLU commute with the max over the neighbours (both are
        # monotonic per channel): add and rectify once per point after pooling, not once per neighbour.
        *first, (weight, bias, relu) = d["local"]
        features = _apply(first, pair)
        rows = torch.mm(features.reshape(-1, features.shape[-1]), weight)  # weight is W^T
        local = rows.view(*features.shape[:-1], weight.shape[1]).amax(dim=2) + bias
        if relu:
            local = local.relu_()
        hidden = _apply(d["point"], torch.cat([local, point], dim=2))
        context = hidden.amax(dim=1)  # (B, hidden)
        weight, bias, relu = d["out_hidden"]
        # Linear on [hidden, context]: hidden W_h^T + (context W_c^T + b), the second once per cloud.
        batch, count, channels = hidden.shape
        x = torch.mm(hidden.reshape(-1, channels), weight).view(batch, count, -1)
        x = x.add_(torch.addmm(bias, context, d["out_context"]).unsqueeze(1))
        if relu:
            x = x.relu_()
        descriptor = _apply(d["out_rest"], x)
        # Unit length (the module's normalize; its 1e-12 floor is never reached by a trained descriptor).
        descriptor = descriptor * torch.rsqrt(
            (descriptor * descriptor).sum(-1, keepdim=True).clamp_min(1e-24)
        )
        out = (descriptor, context)
        return (*out, hidden.mean(dim=1)) if with_mean else out

    def _features(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, class_input: bool = False) -> tuple:
        """``(M_head (B, 3, 3), P_c (B, latent), matching)`` where ``matching`` is ``(descriptor
        products (B, N, M), point weight logits (B, N))``, or ``None`` without the correspondence
        branch; with ``class_input``, a fourth entry: what the classification head reads (as
        :meth:`RelativeRotationNet._matrices`)."""
        channels = self.config.in_channels
        if cloud_a.shape[0] != cloud_b.shape[0]:
            raise ValueError(f"batch sizes differ: {cloud_a.shape[0]} vs {cloud_b.shape[0]}")
        if cloud_a.shape[-1] != channels or cloud_b.shape[-1] != channels:
            raise ValueError(
                f"clouds must have {channels} channels, got {cloud_a.shape[-1]} and {cloud_b.shape[-1]}"
            )
        pooled = class_input and self.config.classifier_input == "pooled"
        means: list[torch.Tensor] = []
        if pooled:
            (feature_a, feature_b), (mean_a, mean_b) = _run_shared(
                lambda cloud: self._encode(cloud, with_mean=True), cloud_a, cloud_b
            )
            means += [mean_a, mean_b]
        else:
            feature_a, feature_b = _run_shared(self._encode, cloud_a, cloud_b)
        parts = [feature_a, feature_b]
        matching = None
        if self.descriptor is not None:
            if pooled:
                (descriptor_a, descriptor_b), (context_a, context_b), context_means = _run_shared(
                    lambda cloud: self._describe(cloud, with_mean=True), cloud_a, cloud_b
                )
                means += list(context_means)
            else:
                (descriptor_a, descriptor_b), (context_a, context_b) = _run_shared(
                    self._describe, cloud_a, cloud_b
                )
            parts += [context_a, context_b]
            weight, bias = self.descriptor["weight"]
            weight_logits = nn.functional.linear(descriptor_a, weight, bias).squeeze(-1)
            # One product of the descriptors serves the first estimate and the iterations (bmm, not
            # einsum: torch's einsum costs tens of microseconds of planning per call at batch 1).
            matching = (torch.bmm(descriptor_a, descriptor_b.transpose(1, 2)), weight_logits)
        latent = _apply(self.latent, torch.cat(parts, dim=1))
        out = (_apply(self.rotation_head, latent).reshape(-1, 3, 3), latent, matching)
        if not class_input:
            return out
        return (*out, torch.cat(parts + means, dim=1) if pooled else latent)

    def _matrices(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, class_input: bool = False):
        """``(M_head, M_corr or None, P_c, matching[, class input])``, as
        :meth:`RelativeRotationNet._matrices`."""
        head, latent, matching, *features = self._features(cloud_a, cloud_b, class_input)
        covariance = None
        if matching is not None:
            similarity, weight_logits = matching
            matches = torch.softmax(similarity * self.descriptor["log_scale"].exp(), dim=2) @ cloud_b[..., :3]
            weights = torch.softmax(weight_logits, dim=1).unsqueeze(-1)
            source = cloud_a[..., :3]
            source_mean = (weights * source).sum(1, keepdim=True)
            matched_mean = (weights * matches).sum(1, keepdim=True)
            covariance = torch.bmm((weights * (matches - matched_mean)).transpose(1, 2), source - source_mean)
        return (head, covariance, latent, matching, *features)

    def _start_count(self, starts: int | None) -> int:
        """Starting poses of the alignment iterations: ``starts``, or the config's ``refine_hypotheses``
        when ``None`` (at most 3: the first estimate, the correspondence branch's own, the identity)."""
        if starts is None:
            return min(self.config.refine_hypotheses, 3)
        if isinstance(starts, bool) or not isinstance(starts, int) or not 1 <= starts <= 3:
            raise ValueError(f"starts must be 1, 2 or 3 starting poses (or None), got {starts!r}")
        return starts

    def _refined(self, cloud_a, cloud_b, head, matching, starts=None) -> tuple[np.ndarray, np.ndarray]:
        """The alignment iterations from the first ``starts`` starting poses (:meth:`_start_count`),
        compiled, one pair at a time: the starting poses
        (:func:`~sb3_cher.perception.kernels.alignment_starts_kernel`: the first estimate, the
        correspondence branch's own, the identity) and the iterations from each
        (:func:`~sb3_cher.perception.kernels.refine_alignment_kernel`); at batch 1 the dozens of small
        tensor operations per iteration cost several times the arithmetic. ``(last rotations (B, H, 3,
        3), inlier mass (B, H))``, float64."""
        similarity, point_logits = (x.numpy() for x in matching)
        a, b, head = cloud_a.numpy(), cloud_b.numpy(), head.double().numpy()
        count = self._start_count(starts)
        scale = float(self.descriptor["log_scale"].exp())
        rotations = np.empty((len(a), count, 3, 3))
        mass = np.empty((len(a), count))
        for i in range(len(a)):
            points_a = np.ascontiguousarray(a[i, :, :3], dtype=np.float64)
            points_b = np.ascontiguousarray(b[i, :, :3], dtype=np.float64)
            poses = alignment_starts_kernel(
                points_a, points_b, similarity[i], scale, point_logits[i], head[i], count
            )
            rotations[i], mass[i] = refine_alignment_kernel(
                points_a, np.ascontiguousarray(a[i, :, 3:6], dtype=np.float64),
                points_b, np.ascontiguousarray(b[i, :, 3:6], dtype=np.float64),
                similarity[i], point_logits[i], poses, *self.refinement,
            )  # fmt: skip
        return rotations, mass

    def __call__(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, starts: int | None = None, classify: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Same as :meth:`RelativeRotationNet.forward`: ``(rotation, logits or None, P_c)``.

        :param starts: starting poses of the alignment iterations (1-3, see :meth:`_start_count`);
            ``None``: the config's ``refine_hypotheses``, as the module.
        :param classify: compute the class logits (``False``: ``None``, for callers that want the
            rotation only)."""
        classify = classify and self.classifier is not None
        with torch.inference_mode():
            if self.refinement is not None and self.descriptor is not None:
                head, latent, matching, *features = self._features(cloud_a, cloud_b, classify)
                rotations, mass = self._refined(cloud_a, cloud_b, head, matching, starts)
                best = rotations[np.arange(len(mass)), mass.argmax(axis=1)]
                rotation = torch.from_numpy(best).to(head.dtype)
            else:
                head, covariance, latent, _, *features = self._matrices(cloud_a, cloud_b, classify)
                rotation = _project_so3_inference(head if covariance is None else head + covariance)
            logits = _apply(self.classifier, features[0]) if classify else None
        return rotation, logits, latent

    def class_logits(self, cloud_a: torch.Tensor, cloud_b: torch.Tensor) -> torch.Tensor:
        """Class logits ``(B, classes)`` alone (no alignment iterations), as the module's.

        :raises ValueError: if the network has no classification head."""
        if self.classifier is None:
            raise ValueError("this network has no classification head")
        with torch.inference_mode():
            return _apply(self.classifier, self._features(cloud_a, cloud_b, class_input=True)[3])

    def hypotheses(
        self, cloud_a: torch.Tensor, cloud_b: torch.Tensor, starts: int | None = None
    ) -> torch.Tensor:
        """Same as :meth:`RelativeRotationNet.hypotheses`: ``(B, H, 3, 3)`` (``starts``: as
        :meth:`__call__`)."""
        with torch.inference_mode():
            if self.refinement is not None and self.descriptor is not None:
                head, _, matching = self._features(cloud_a, cloud_b)
                rotations, mass = self._refined(cloud_a, cloud_b, head, matching, starts)
                order = np.argsort(-mass, axis=1, kind="stable")  # best-matching first
                ranked = np.take_along_axis(rotations, order[:, :, None, None], axis=1)
                return torch.from_numpy(ranked).to(head.dtype)
            head, covariance, _, _ = self._matrices(cloud_a, cloud_b)
            if covariance is None:
                return _project_so3_inference(head).unsqueeze(1)
            return _project_so3_inference(torch.stack([head + covariance, covariance], dim=1))
