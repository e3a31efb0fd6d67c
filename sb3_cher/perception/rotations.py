"""SO(3) in torch: the SVD projection of the network's output and the geodesic loss (Eq. 16).

Conventions: rotation matrices act on column vectors, ``p_b = R @ p_a``; both functions accept
tensors of shape ``(..., 3, 3)``. The numpy side (validation, exp/log maps, axis and angle of Eq. 17,
sampling) is :mod:`sb3_cher.common.so3`.
"""

from __future__ import annotations

import numpy as np
import torch

# Eq. 16 divides the Frobenius distance by 2 sqrt(2): for two rotations separated by an angle theta,
# ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2), so 2 arcsin(.) recovers theta exactly.
_FROBENIUS_TO_SIN_HALF = 1.0 / (2.0 * np.sqrt(2.0))


class _SpecialProcrustes(torch.autograd.Function):
    """SVD projection onto SO(3) with the closed-form gradient of the polar factor.

    Autograd through ``torch.linalg.svd`` divides by ``s_i^2 - s_j^2`` and returns NaN when singular
    values repeat (e.g. a head that outputs exactly the identity). The projection itself only depends
    on ``1 / (s_i + s_j)``: with ``M = U' S' V^T`` (signs folded so that ``det(U' V^T) = +1``) and
    ``R = U' V^T``, ``dR = U' Omega V^T`` with ``Omega_ij = (X_ij - X_ji) / (s'_i + s'_j)``,
    ``X = U'^T dM V``. The backward pass is the adjoint of that map.
    """

    @staticmethod
    def forward(ctx, matrices: torch.Tensor) -> torch.Tensor:  # noqa: D102
        u, s, vh = torch.linalg.svd(matrices)
        det = torch.det(u @ vh)
        sign = torch.where(det < 0, -torch.ones_like(det), torch.ones_like(det))
        fold = torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=-1)
        u_folded = u * fold.unsqueeze(-2)
        ctx.save_for_backward(u_folded, s * fold, vh)
        return u_folded @ vh

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # noqa: D102
        u_folded, s_folded, vh = ctx.saved_tensors
        v = vh.transpose(-1, -2)
        h = u_folded.transpose(-1, -2) @ grad @ v
        denominator = (s_folded.unsqueeze(-1) + s_folded.unsqueeze(-2)).clamp_min(1e-8)
        k = (h - h.transpose(-1, -2)) / denominator
        return u_folded @ k @ vh


def project_to_so3(matrices: torch.Tensor) -> torch.Tensor:
    """Project arbitrary 3x3 matrices onto the closest rotation (special orthogonalisation).

    ``R = U diag(1, 1, det(U V^T)) V^T`` where ``M = U S V^T`` (Levinson et al. 2020). Differentiable,
    with a gradient that stays finite for repeated singular values (see :class:`_SpecialProcrustes`).

    :param matrices: tensor of shape ``(..., 3, 3)`` or ``(..., 9)`` (row-major).
    :return: rotation matrices of shape ``(..., 3, 3)``.
    """
    if matrices.shape[-1] == 9:
        matrices = matrices.reshape(*matrices.shape[:-1], 3, 3)
    if matrices.shape[-2:] != (3, 3):
        raise ValueError(f"expected (..., 3, 3) or (..., 9) matrices, got shape {tuple(matrices.shape)}")
    return _SpecialProcrustes.apply(matrices)


def geodesic_loss(
    predicted: torch.Tensor, target: torch.Tensor, eps: float = 1e-6, reduction: str = "mean"
) -> torch.Tensor:
    """Geodesic loss of Eq. 16: ``2 arcsin(||R_p - R_e||_F / (2 sqrt 2))``, in radians.

    For true rotations it equals the rotation angle between them. The arcsin argument is clamped to
    ``[0, 1 - eps]`` because d/dx arcsin(x) is infinite at 1 (a 180 deg error); the squared norm is
    floored before the square root because d/dx sqrt(x) is infinite at 0 (a perfect prediction).

    :param predicted: ``(..., 3, 3)`` predicted rotations.
    :param target: ``(..., 3, 3)`` ground-truth rotations.
    :param eps: clamp margin.
    :param reduction: ``"mean"``, ``"sum"`` or ``"none"``.
    :return: the loss (a scalar unless ``reduction="none"``).
    """
    if predicted.shape != target.shape:
        raise ValueError(
            f"shape mismatch: predicted {tuple(predicted.shape)} vs target {tuple(target.shape)}"
        )
    squared = ((predicted - target) ** 2).sum(dim=(-2, -1))
    sin_half = torch.sqrt(squared.clamp_min(eps**2)) * _FROBENIUS_TO_SIN_HALF
    angle = 2.0 * torch.asin(sin_half.clamp(0.0, 1.0 - eps))
    if reduction == "mean":
        return angle.mean()
    if reduction == "sum":
        return angle.sum()
    if reduction == "none":
        return angle
    raise ValueError(f"unknown reduction {reduction!r}; use 'mean', 'sum' or 'none'")
