"""SO(3) in numpy: the one validator and tolerance, exp/log maps, axis-angle (Eq. 17), sampling.

Conventions: rotation matrices act on column vectors, ``p_b = R @ p_a``; a rotation vector is
``kappa * n`` (angle times unit axis). Functions that take rotations accept one ``(3, 3)`` matrix or a
batch ``(..., 3, 3)`` and return results of the matching shape. The torch parts (SVD projection, the
geodesic loss) are in :mod:`sb3_cher.perception.rotations`.

Which implementation, measured: the tracker calls :func:`log_map`, :func:`exp_map` and
:func:`validate_rotation` on single matrices several times per control step, where scipy's ``Rotation``
pays its per-call overhead. Best of 7 ``python -m timeit`` runs per call (one thread; scipy 1.17.1,
numpy 2.4.6) on the 2-core development machine while other jobs ran (load average 9.6, 2026-12-15), so
only the ratios carry over:

============================  ==================  ==================================
operation                     scipy ``Rotation``  this module
============================  ==================  ==================================
log of one matrix             329 us              31 us (plain Python floats)
exp of one rotation vector    59 us               23 us (plain Python floats)
log of 1000 matrices          4.2 ms              1.6 ms (numpy, vectorised)
exp of 1000 rotation vectors  0.17 ms             0.28 ms (scipy, plus the checks)
angle of 1000 matrices        3.1 ms              1.8 ms (numpy, checks included)
validate one matrix           --                  40 us (84 us with numpy's ``det``)
============================  ==================  ==================================

(scipy: ``Rotation.from_matrix(R).as_rotvec()``, ``Rotation.from_rotvec(v).as_matrix()``,
``Rotation.from_matrix(B).magnitude()``.) So single matrices take the plain-Python path, batched exp
maps use scipy's ``Rotation.from_rotvec``, batched logs and angles stay in numpy. Reproduce a row
with, for example::

    SETUP="from scipy.spatial.transform import Rotation; from sb3_cher.common.so3 import log_map
    R = Rotation.random(random_state=1).as_matrix()"
    python -m timeit -r 7 -s "$SETUP" "Rotation.from_matrix(R).as_rotvec()"
    python -m timeit -r 7 -s "$SETUP" "log_map(R)"

One tolerance, :data:`ROTATION_ATOL`, on ``max |R R^T - I|`` and ``|det R - 1|`` decides what counts as a
rotation everywhere (:func:`validate_rotation`). :func:`log_map` and :func:`exp_map` check shapes and
finiteness but not orthonormality: they run inside loops whose inputs were validated once at the
boundary (with the caller's own tolerance, e.g. ``TargetPredictor(rotation_atol=...)``).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.spatial.transform import Rotation

#: Tolerance on ``max |R R^T - I|`` and ``|det R - 1|`` for a matrix to count as a rotation. Estimators
#: that project onto SO(3) by SVD (in float32 too) are far inside it; a raw network output is not.
ROTATION_ATOL = 1e-3

# Below this |sin kappa| (the skew part's norm) the rotation vector uses the series of kappa / sin kappa.
_SMALL_SIN = 1e-8


# ------------------------------------------------------------------------------------- validation
def validate_real(value: object, name: str, unit: str = "") -> float:
    """``value`` as a float if it is a finite real number; a ``ValueError`` naming ``name`` otherwise
    (a bool, a string such as ``"0.05"``, NaN or inf).

    :param unit: appended to the message, e.g. ``" of s"``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number{unit}, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not np.isfinite(number):
        raise ValueError(f"{name} must be a finite number{unit}, got {value!r}")
    return number


def _real_array(value: object, name: str, what: str, error: type[Exception] = ValueError) -> np.ndarray:
    """``value`` as a new float64 array if it holds real numbers; ``error`` naming ``name`` otherwise
    (``np.asarray("z", float)`` fails with numpy's words, and a complex array would lose its imaginary
    part)."""
    try:
        array = np.array(value)
    except (TypeError, ValueError) as err:  # ragged nested sequences
        raise error(f"{name} must be {what}, got {value!r:.100}") from err
    if array.dtype.kind not in "iuf":
        raise error(f"{name} must be {what} of real numbers, got dtype {array.dtype}: {value!r:.100}")
    return array.astype(np.float64)


def validate_vector(vector: object, name: str, size: int = 3) -> np.ndarray:
    """Return ``vector`` as a finite float64 array of shape ``(size,)``, or raise ``ValueError``."""
    vec = _real_array(vector, name, f"a ({size},) vector")
    if vec.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {vec.shape}")
    if not np.all(np.isfinite(vec)):
        raise ValueError(f"{name} contains NaN or inf: {vec.tolist()}")
    return vec


def validate_points(points: object, name: str = "points") -> np.ndarray:
    """Return ``points`` as a finite float64 array of shape ``(k, 3)`` with ``k >= 1``."""
    pts = _real_array(points, name, "a (k, 3) array")
    if pts.ndim == 1 and pts.shape == (3,):
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"{name} must have shape (k, 3) with k >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} contains NaN or inf")
    return pts


def validate_rotation(
    matrix: object, name: str = "rotation", atol: float = ROTATION_ATOL, batched: bool = False
) -> np.ndarray:
    """Return ``matrix`` as a float64 rotation (or batch of rotations), or raise saying what is wrong.

    :param matrix: candidate rotation matrix, ``(3, 3)``; with ``batched=True`` also ``(..., 3, 3)``.
    :param name: how the matrix is called in the error message.
    :param atol: tolerance on ``max |R R^T - I|`` and on ``|det R - 1|``.
    :param batched: accept a batch of matrices; the message names the first bad one by its index.
    :return: the matrix as a new float64 array.
    :raises TypeError: for non-numeric or complex input.
    :raises ValueError: for a wrong shape, NaN/inf, or a matrix that is not orthonormal with det +1.
    """
    shape_text = "(3, 3) or (..., 3, 3)" if batched else "(3, 3)"
    rot = _real_array(matrix, name, f"a numeric {shape_text} array", TypeError)
    if rot.shape != (3, 3) and not (batched and rot.ndim >= 2 and rot.shape[-2:] == (3, 3)):
        raise ValueError(f"{name} must have shape {shape_text}, got {rot.shape}")
    if rot.ndim == 2:  # one matrix: plain floats, several times faster than numpy at this size
        entries = rot.ravel().tolist()
        if not all(map(math.isfinite, entries)):
            raise ValueError(f"{name} contains NaN or inf: {rot.tolist()}")
        orth_err, det = _orthonormality_error(*entries), _determinant(*entries)
    else:
        if not np.all(np.isfinite(rot)):
            raise ValueError(
                f"{name} contains NaN or inf: at {_first_index(~np.isfinite(rot).all(axis=(-2, -1)))}"
            )
        orth_err = np.max(np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)), axis=(-2, -1))
        det = _determinant(*(rot[..., i, j] for i in range(3) for j in range(3)))
    if np.any(orth_err > atol):
        where, worst = _where(name, np.asarray(orth_err > atol), orth_err)
        raise ValueError(
            f"{where} is not a rotation matrix: not orthonormal (max |R R^T - I| = {worst:.3g} > {atol:g})"
        )
    if np.any(np.abs(det - 1.0) > atol):
        where, worst = _where(name, np.asarray(np.abs(det - 1.0) > atol), det)
        raise ValueError(
            f"{where} is not a rotation matrix: not a proper rotation (det = {worst:.6g}, expected 1)"
        )
    return rot


def _determinant(*entries: float | np.ndarray) -> float | np.ndarray:
    """Determinant from the nine entries, row by row (floats, or arrays of entries for a batch): the
    triple product written out, as numpy's ``det`` on 1000 stacked 3x3 matrices was 12x slower."""
    a0, a1, a2, b0, b1, b2, c0, c1, c2 = entries
    return a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)


def _orthonormality_error(*entries: float) -> float:
    """``max |R R^T - I|`` of one matrix from its nine entries, row by row."""
    a0, a1, a2, b0, b1, b2, c0, c1, c2 = entries
    return max(
        abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0),
        abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0),
        abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0),
        abs(a0 * b0 + a1 * b1 + a2 * b2),
        abs(a0 * c0 + a1 * c1 + a2 * c2),
        abs(b0 * c0 + b1 * c1 + b2 * c2),
    )


def _first_index(mask: np.ndarray) -> tuple[int, ...]:
    """Index of the first ``True`` entry of ``mask``."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _where(name: str, bad: np.ndarray, values: np.ndarray) -> tuple[str, float]:
    """``name`` (with the index of the first bad matrix for a batch) and that matrix's value."""
    if bad.ndim == 0:
        return name, float(values)
    index = _first_index(bad)
    return f"{name}[{', '.join(map(str, index))}]", float(values[index])


def _rotation_vectors(value: object, name: str) -> np.ndarray:
    """``value`` as a finite float64 array of shape ``(3,)`` or ``(..., 3)``."""
    vectors = _real_array(value, name, "a (3,) or (..., 3) array")
    if vectors.ndim == 0 or vectors.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (..., 3), got {vectors.shape}")
    if not np.all(np.isfinite(vectors)):
        raise ValueError(f"{name} contains NaN or inf")
    return vectors


def _rotation_matrices(value: object, name: str) -> np.ndarray:
    """``value`` as a finite float64 ``(3, 3)`` or ``(..., 3, 3)`` array (orthonormality unchecked)."""
    matrices = _real_array(value, name, "a (3, 3) or (..., 3, 3) array", TypeError)
    if matrices.ndim < 2 or matrices.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3) or (..., 3, 3), got {matrices.shape}")
    if not np.all(np.isfinite(matrices)):
        raise ValueError(f"{name} contains NaN or inf")
    return matrices


# --------------------------------------------------------------------------------- exp and log maps
def _vee_of_skew(matrices: np.ndarray) -> np.ndarray:
    """``vee((R - R^T) / 2)`` of ``(..., 3, 3)`` matrices: ``sin(kappa) * n`` for rotations."""
    return 0.5 * np.stack(
        [
            matrices[..., 2, 1] - matrices[..., 1, 2],
            matrices[..., 0, 2] - matrices[..., 2, 0],
            matrices[..., 1, 0] - matrices[..., 0, 1],
        ],
        axis=-1,
    )


def _log_single(matrix: np.ndarray) -> np.ndarray:
    """Rotation vector of one rotation, on plain floats (see the module docstring for why).

    Below ``pi / 2`` the skew part ``sin(kappa) n`` is well conditioned; above, where ``sin`` vanishes
    towards ``pi``, the axis comes from the symmetric part ``(1 - cos kappa) n n^T``, its column of the
    largest diagonal entry, with the sign of the skew part when it carries any.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = matrix.tolist()
    sx, sy, sz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sin = math.sqrt(sx * sx + sy * sy + sz * sz)
    cos = 0.5 * (r00 + r11 + r22 - 1.0)
    angle = math.atan2(sin, cos)
    if angle < 0.5 * math.pi:
        scale = 1.0 + angle * angle / 6.0 if sin < _SMALL_SIN else angle / sin
        return np.array([sx * scale, sy * scale, sz * scale])
    diagonal = (r00 - cos, r11 - cos, r22 - cos)
    k = max(range(3), key=diagonal.__getitem__)
    column = (
        (diagonal[0], 0.5 * (r10 + r01), 0.5 * (r20 + r02)),
        (0.5 * (r01 + r10), diagonal[1], 0.5 * (r21 + r12)),
        (0.5 * (r02 + r20), 0.5 * (r12 + r21), diagonal[2]),
    )[k]
    scale = angle / math.sqrt(column[0] ** 2 + column[1] ** 2 + column[2] ** 2)
    if column[0] * sx + column[1] * sy + column[2] * sz < 0.0:  # n n^T fixes n only up to sign
        scale = -scale
    return np.array([column[0] * scale, column[1] * scale, column[2] * scale])


def _log_batch(matrices: np.ndarray) -> np.ndarray:
    """Rotation vectors of ``(N, 3, 3)`` rotations: :func:`_log_single`'s cases, vectorised."""
    skew = _vee_of_skew(matrices)
    sin = np.linalg.norm(skew, axis=-1)
    cos = 0.5 * (np.trace(matrices, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(sin, cos)
    rotvecs = np.empty_like(skew)
    small = angle < 0.5 * np.pi
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(sin < _SMALL_SIN, 1.0 + angle**2 / 6.0, angle / sin)
    rotvecs[small] = skew[small] * scale[small, None]
    large = ~small
    if np.any(large):
        turned = matrices[large]
        sym = 0.5 * (turned + np.swapaxes(turned, -1, -2)) - cos[large, None, None] * np.eye(3)
        k = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        column = sym[np.arange(len(sym)), :, k]
        column /= np.linalg.norm(column, axis=-1, keepdims=True)
        sign = np.where(np.einsum("ij,ij->i", column, skew[large]) < 0.0, -1.0, 1.0)
        rotvecs[large] = column * (sign * angle[large])[:, None]
    return rotvecs


def log_map(rotation: object) -> np.ndarray:
    """Rotation vector ``kappa * n`` (the matrix logarithm as a 3-vector), accurate near 0 and near pi.

    :param rotation: a ``(3, 3)`` rotation or ``(..., 3, 3)`` rotations, already validated (see the
        module docstring: shape and finiteness are checked here, orthonormality is not).
    :return: ``(3,)`` or ``(..., 3)``; ``kappa`` in ``[0, pi]``. At exactly pi, ``n`` and ``-n`` are the
        same rotation.
    """
    matrices = _rotation_matrices(rotation, "rotation")
    if matrices.ndim == 2:
        return _log_single(matrices)
    return _log_batch(matrices.reshape(-1, 3, 3)).reshape(*matrices.shape[:-2], 3)


def _exp_single(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for one rotation vector, on plain floats."""
    x, y, z = rotvec.tolist()
    angle_sq = x * x + y * y + z * z
    angle = math.sqrt(angle_sq)
    if angle < _SMALL_SIN:  # series of sin(k) / k and (1 - cos k) / k^2
        a, b = 1.0 - angle_sq / 6.0, 0.5 - angle_sq / 24.0
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle_sq
    return np.array(
        [
            [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def exp_map(rotvec: object) -> np.ndarray:
    """Rotation matrix ``exp([rotvec]_x)`` of a rotation vector ``(3,)``, or of ``(..., 3)`` vectors."""
    vectors = _rotation_vectors(rotvec, "rotvec")
    if vectors.ndim == 1:
        return _exp_single(vectors)
    return Rotation.from_rotvec(vectors.reshape(-1, 3)).as_matrix().reshape(*vectors.shape[:-1], 3, 3)


# ------------------------------------------------------------------------------ axis, angle, distance
def rotation_axis_angle(matrix: object, atol: float = ROTATION_ATOL) -> tuple[np.ndarray, np.ndarray | float]:
    """Rotation axis ``n`` and angle ``kappa`` of a rotation (the paper's Eq. 17): ``R n = n``, ``kappa``
    in ``[0, pi]``.

    Eq. 17's ``kappa = arccos((tr R - 1) / 2)`` loses precision near 0 and pi; this goes through
    :func:`log_map`, which does not. For the identity (no axis) it returns ``(0, 0, 1)`` and angle 0. At
    exactly pi, ``n`` and ``-n`` describe the same rotation.

    :param matrix: ``(3, 3)`` rotation or ``(..., 3, 3)`` rotations.
    :param atol: tolerance of the rotation check (:func:`validate_rotation`).
    :return: ``(axis, angle)``: axis ``(3,)`` or ``(..., 3)`` unit vectors, angle a float or ``(...,)``.
    """
    rotations = validate_rotation(matrix, "rotation", atol=atol, batched=True)
    if rotations.ndim == 2:
        rotvec = _log_single(rotations)
        angle = math.sqrt(float(rotvec @ rotvec))
        if angle == 0.0:
            return np.array([0.0, 0.0, 1.0]), 0.0
        return rotvec / angle, angle
    rotvecs = _log_batch(rotations.reshape(-1, 3, 3))
    angles = np.linalg.norm(rotvecs, axis=-1)
    axes = np.tile(np.array([0.0, 0.0, 1.0]), (len(rotvecs), 1))
    turned = angles > 0.0
    axes[turned] = rotvecs[turned] / angles[turned, None]
    batch = rotations.shape[:-2]
    return axes.reshape(*batch, 3), angles.reshape(batch)


#: The tracking package's name for :func:`rotation_axis_angle`.
axis_angle = rotation_axis_angle


def axis_angle_to_matrix(axis: object, angle: object) -> np.ndarray:
    """Rotation(s) by ``angle`` (radians) about ``axis`` (normalised here; must be non-zero).

    :param axis: ``(3,)`` or ``(B, 3)``.
    :param angle: a number for one axis; a number or ``(B,)`` angles for ``B`` axes.
    :return: ``(3, 3)`` or ``(B, 3, 3)``.
    """
    axes = _rotation_vectors(axis, "axis")
    if axes.ndim > 2:
        raise ValueError(f"axis must have shape (3,) or (B, 3), got {axes.shape}")
    norms = np.linalg.norm(axes, axis=-1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ValueError("axis must be a non-zero vector" + ("" if axes.ndim == 1 else "s"))
    if axes.ndim == 1:
        if isinstance(angle, np.ndarray) and angle.size == 1:
            angle = angle.item()
        return _exp_single(axes / norms * validate_real(angle, "angle", " of rad"))
    angles = _real_array(angle, "angle", "a number or (B,) array of rad")
    if angles.ndim > 1 or (angles.ndim == 1 and len(angles) not in (1, len(axes))):
        raise ValueError(f"angle must be a number or have shape ({len(axes)},), got {angles.shape}")
    if not np.all(np.isfinite(angles)):
        raise ValueError("angle contains NaN or inf")
    return exp_map(axes / norms * angles.reshape(-1, 1))


#: The tracking package's name for :func:`axis_angle_to_matrix` on one axis.
rotation_from_axis_angle = axis_angle_to_matrix


def _angle_of(matrices: np.ndarray) -> np.ndarray:
    """Rotation angle of validated ``(..., 3, 3)`` rotations: ``atan2(|skew part|, (tr R - 1) / 2)``."""
    cos = 0.5 * (np.trace(matrices, axis1=-2, axis2=-1) - 1.0)
    sin = np.linalg.norm(_vee_of_skew(matrices), axis=-1)
    return np.arctan2(sin, cos)


def rotation_angle(matrices: object, atol: float = ROTATION_ATOL) -> np.ndarray:
    """Rotation angle in radians of ``(3, 3)`` or ``(..., 3, 3)`` rotations, accurate near 0 and near pi.

    Eq. 17's ``arccos((tr R - 1) / 2)`` loses precision near 0 and pi (its derivative is infinite);
    ``atan2(sin, cos)`` with ``sin`` from the skew part and ``cos`` from the trace does not.
    """
    return _angle_of(validate_rotation(matrices, "rotation", atol=atol, batched=True))


def angular_distance(rotation_a: object, rotation_b: object, atol: float = ROTATION_ATOL) -> np.ndarray:
    """Angle in radians of ``R_a^T R_b`` (the geodesic distance on SO(3)); the batches broadcast."""
    rotation_a = validate_rotation(rotation_a, "rotation_a", atol=atol, batched=True)
    rotation_b = validate_rotation(rotation_b, "rotation_b", atol=atol, batched=True)
    return _angle_of(np.swapaxes(rotation_a, -1, -2) @ rotation_b)


# ---------------------------------------------------------------------------------- frames on S^2
def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``e1, e2`` spanning the plane orthogonal to ``normal`` with ``e1 x e2 = normal``."""
    normal = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - np.dot(helper, normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    return e1, e2


def minimal_rotation(from_vec: np.ndarray, to_vec: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``from_vec`` onto unit vector ``to_vec``.

    Used to carry a plane basis along when the estimated spin axis moves (parallel transport), so
    that in-plane filter coordinates change as little as possible.
    """
    cross = np.cross(from_vec, to_vec)
    sin_a = float(np.linalg.norm(cross))
    cos_a = float(np.clip(np.dot(from_vec, to_vec), -1.0, 1.0))
    if sin_a < 1e-12:
        if cos_a > 0:
            return np.eye(3)
        # Opposite vectors: half a turn about any axis orthogonal to from_vec.
        return exp_map(plane_basis(from_vec)[0] * np.pi)
    return exp_map(cross / sin_a * np.arctan2(sin_a, cos_a))


def nearest_rotation_about(rotation: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The rotation about the unit ``axis`` nearest ``rotation`` (chordal distance, which for small
    errors is the geodesic one): ``exp(theta * axis)`` with ``theta`` maximising
    ``trace(exp(theta * axis)^T rotation)``.

    With ``exp(theta n) = cos(theta) I + sin(theta) [n]_x + (1 - cos(theta)) n n^T`` that trace is
    ``a cos(theta) + b sin(theta) + n^T R n`` with ``a = trace(R) - n^T R n`` and
    ``b = trace([n]_x^T R)``, so ``theta = atan2(b, a)``.
    """
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    rotation = np.asarray(rotation, dtype=float)
    along = float(axis @ rotation @ axis)
    cos_part = float(np.trace(rotation)) - along
    # trace([n]_x^T R) = sum_ij [n]_x[i, j] R[i, j], with [n]_x = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
    x, y, z = axis
    sin_part = float(
        -z * rotation[0, 1]
        + y * rotation[0, 2]
        + z * rotation[1, 0]
        - x * rotation[1, 2]
        - y * rotation[2, 0]
        + x * rotation[2, 1]
    )
    return exp_map(axis * np.arctan2(sin_part, cos_part))


# ---------------------------------------------------------------------------------------- sampling
def quaternion_to_matrix(quaternions: object) -> np.ndarray:
    """Quaternions ``(..., 4)`` in (w, x, y, z) order (normalised here) to rotations ``(..., 3, 3)``."""
    q = _real_array(quaternions, "quaternions", "a (..., 4) array")
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    norms = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norms < 1e-12):
        raise ValueError("quaternions must be finite and non-zero")
    q = q / norms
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


def _count(count: object) -> int:
    """``count`` as a non-negative int, or a ``ValueError`` naming it."""
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, numbers.Integral) or count < 0:
        raise ValueError(f"count must be a non-negative integer, got {count!r}")
    return int(count)


def random_rotations(count: int, rng: np.random.Generator) -> np.ndarray:
    """``(count, 3, 3)`` rotations drawn uniformly (Haar measure) over SO(3), via uniform unit quaternions."""
    quaternions = rng.normal(size=(_count(count), 4))
    quaternions /= np.linalg.norm(quaternions, axis=-1, keepdims=True)
    return quaternion_to_matrix(quaternions)


def random_rotations_with_angle(angles: object, rng: np.random.Generator) -> np.ndarray:
    """Rotations ``(B, 3, 3)`` by the given angles ``(B,)`` (radians) about uniformly random axes."""
    angles = _real_array(angles, "angles", "a number or (B,) array of rad").reshape(-1)
    axes = rng.normal(size=(len(angles), 3))
    return axis_angle_to_matrix(axes, angles)


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A ``(3, 3)`` rotation about a uniformly random axis by an angle uniform in ``[0, max_angle]``."""
    axis = rng.normal(size=3)
    return axis_angle_to_matrix(axis, rng.uniform(0.0, validate_real(max_angle, "max_angle", " of rad")))
