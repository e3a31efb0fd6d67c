"""SO(3) helpers: SVD projection, the geodesic loss (Eq. 16), rotation axis and angle (Eq. 17).

Conventions: rotation matrices act on column vectors, ``p_b = R @ p_a``. Batched functions accept
arrays of shape ``(..., 3, 3)``.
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


def _vee_of_skew(matrices: np.ndarray) -> np.ndarray:
    """Return ``vee((R - R^T) / 2)`` = ``sin(theta) * axis`` for rotations."""
    return 0.5 * np.stack(
        [
            matrices[..., 2, 1] - matrices[..., 1, 2],
            matrices[..., 0, 2] - matrices[..., 2, 0],
            matrices[..., 1, 0] - matrices[..., 0, 1],
        ],
        axis=-1,
    )


def rotation_angle(matrices: np.ndarray) -> np.ndarray:
    """Rotation angle in radians of ``(..., 3, 3)`` rotations, accurate near 0 and near pi.

    Eq. 17's ``arccos((tr R - 1) / 2)`` loses precision near 0 and pi (its derivative is infinite);
    ``atan2(sin, cos)`` with ``sin`` from the skew part and ``cos`` from the trace does not.
    """
    matrices = np.asarray(matrices, dtype=np.float64)
    cos = 0.5 * (np.trace(matrices, axis1=-2, axis2=-1) - 1.0)
    sin = np.linalg.norm(_vee_of_skew(matrices), axis=-1)
    return np.arctan2(sin, cos)


def angular_distance(rotation_a: np.ndarray, rotation_b: np.ndarray) -> np.ndarray:
    """Angle in radians of ``R_a^T R_b`` (the geodesic distance on SO(3))."""
    rotation_a = np.asarray(rotation_a, dtype=np.float64)
    rotation_b = np.asarray(rotation_b, dtype=np.float64)
    return rotation_angle(np.swapaxes(rotation_a, -1, -2) @ rotation_b)


def check_rotation(matrix: np.ndarray, name: str = "R", atol: float = 1e-4) -> np.ndarray:
    """Validate a ``(..., 3, 3)`` rotation array and return it as float64.

    :raises ValueError: on a wrong shape, non-finite entries, or a matrix that is not orthonormal
        with determinant +1 within ``atol``.
    """
    array = np.asarray(matrix)
    if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise ValueError(f"{name} must be a real numeric array, got dtype {array.dtype}")
    array = array.astype(np.float64)
    if array.ndim < 2 or array.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3) or (B, 3, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf entries")
    gram = np.swapaxes(array, -1, -2) @ array
    if not np.allclose(gram, np.eye(3), atol=atol) or not np.all(np.linalg.det(array) > 0):
        raise ValueError(f"{name} is not a rotation matrix (R^T R != I or det(R) != +1 within {atol})")
    return array


def rotation_axis_angle(matrix: np.ndarray, atol: float = 1e-4) -> tuple[np.ndarray, np.ndarray | float]:
    """Rotation axis ``n`` and angle ``kappa`` of a rotation (Eq. 17): ``R n = n``, ``kappa`` in [0, pi].

    Robust at both ends: near 0 the axis comes from the skew part ``(R - R^T) / 2 = sin(kappa) [n]_x``
    (normalised, so it stays accurate down to about 1e-8 rad); near pi, where that part vanishes, it
    comes from the symmetric part ``(R + R^T) / 2 - cos(kappa) I = (1 - cos kappa) n n^T`` with the
    sign taken from the skew part when it carries any. For the identity (no axis) it returns
    ``(0, 0, 1)`` and angle 0. At exactly pi, ``n`` and ``-n`` describe the same rotation.

    :param matrix: ``(3, 3)`` or ``(B, 3, 3)`` rotation matrix.
    :param atol: tolerance of the rotation check.
    :return: ``(axis, angle)``: axis ``(3,)`` or ``(B, 3)`` unit vectors, angle a float or ``(B,)``.
    """
    rotations = check_rotation(matrix, atol=atol)
    single = rotations.ndim == 2
    rotations = rotations.reshape(-1, 3, 3)
    angle = rotation_angle(rotations)
    skew = _vee_of_skew(rotations)
    skew_norm = np.linalg.norm(skew, axis=-1)
    axis = np.tile(np.array([0.0, 0.0, 1.0]), (len(rotations), 1))

    # Small and moderate angles: the skew part is well conditioned (sin(kappa) away from 0 at pi).
    use_skew = (angle < np.pi / 2) & (skew_norm > 1e-15)
    axis[use_skew] = skew[use_skew] / skew_norm[use_skew, None]

    # Large angles: symmetric part, column of the largest diagonal entry of (1 - cos) n n^T.
    large = angle >= np.pi / 2
    if np.any(large):
        cos = np.cos(angle[large])
        sym = 0.5 * (rotations[large] + np.swapaxes(rotations[large], -1, -2)) - cos[:, None, None] * np.eye(
            3
        )
        column = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        candidate = sym[np.arange(len(sym)), :, column]
        candidate /= np.linalg.norm(candidate, axis=-1, keepdims=True)
        # n n^T fixes n only up to sign: align with sin(kappa) n from the skew part.
        sign = np.sign(np.einsum("ij,ij->i", candidate, skew[large]))
        sign[sign == 0] = 1.0
        axis[large] = candidate * sign[:, None]
    if single:
        return axis[0], float(angle[0])
    return axis, angle


def axis_angle_to_matrix(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rodrigues' formula: rotation(s) by ``angle`` (radians) about unit ``axis`` ``(3,)`` or ``(B, 3)``."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    single = axis.ndim == 1
    axis = axis.reshape(-1, 3)
    norms = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("rotation axis must be non-zero")
    axis = axis / norms
    angle = np.broadcast_to(angle.reshape(-1), (len(axis),))
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    zero = np.zeros_like(x)
    cross = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(-1, 3, 3)
    sin, cos = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    rotations = np.eye(3) + sin * cross + (1.0 - cos) * (cross @ cross)
    return rotations[0] if single else rotations


def random_rotations(count: int, rng: np.random.Generator) -> np.ndarray:
    """Rotations drawn uniformly (Haar measure) over SO(3), via uniform unit quaternions."""
    quaternions = rng.normal(size=(count, 4))
    quaternions /= np.linalg.norm(quaternions, axis=-1, keepdims=True)
    return quaternion_to_matrix(quaternions)


def random_rotations_with_angle(angles: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rotations by the given angles (radians) about axes drawn uniformly on the sphere."""
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    axes = rng.normal(size=(len(angles), 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    return axis_angle_to_matrix(axes, angles)


def quaternion_to_matrix(quaternions: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in (w, x, y, z) order to rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(quaternions, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(*q.shape[:-1], 3, 3)
