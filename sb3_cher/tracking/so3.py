"""Small rotation helpers shared by the target predictors (validation, axis-angle, exp/log maps).

The perception module has its own ``rotation_axis_angle``; these helpers exist so that the
tracking code validates its inputs itself and stays importable without open3d/torch.
"""

from __future__ import annotations

import numbers

import numpy as np
from scipy.spatial.transform import Rotation

#: Default tolerance on ``||R R^T - I||_max`` and ``|det R - 1|`` for a matrix to count as a rotation.
#: Estimators that project onto SO(3) by SVD are far inside it; a raw network output is not.
ROTATION_ATOL = 1e-3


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


def validate_rotation(matrix: np.ndarray, name: str = "rotation", atol: float = ROTATION_ATOL) -> np.ndarray:
    """Return ``matrix`` as a float64 (3, 3) rotation, or raise a ``ValueError`` saying what is wrong.

    :param matrix: candidate rotation matrix.
    :param name: how the matrix is called in the error message.
    :param atol: tolerance on orthonormality and on the determinant.
    :return: the matrix as a new float64 array.
    """
    rot = _real_array(matrix, name, "a numeric (3, 3) array", TypeError)
    if rot.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {rot.shape}")
    if not np.all(np.isfinite(rot)):
        raise ValueError(f"{name} contains NaN or inf: {rot.tolist()}")
    orth_err = float(np.max(np.abs(rot @ rot.T - np.eye(3))))
    if orth_err > atol:
        raise ValueError(f"{name} is not orthonormal (max |R R^T - I| = {orth_err:.3g} > {atol:g})")
    det = float(np.linalg.det(rot))
    if abs(det - 1.0) > atol:
        raise ValueError(f"{name} is not a proper rotation (det = {det:.6g}, expected 1)")
    return rot


def validate_vector(vector: np.ndarray, name: str, size: int = 3) -> np.ndarray:
    """Return ``vector`` as a finite float64 array of shape ``(size,)``, or raise ``ValueError``."""
    vec = _real_array(vector, name, f"a ({size},) vector")
    if vec.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {vec.shape}")
    if not np.all(np.isfinite(vec)):
        raise ValueError(f"{name} contains NaN or inf: {vec.tolist()}")
    return vec


def validate_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Return ``points`` as a finite float64 array of shape ``(k, 3)`` with ``k >= 1``."""
    pts = _real_array(points, name, "a (k, 3) array")
    if pts.ndim == 1 and pts.shape == (3,):
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"{name} must have shape (k, 3) with k >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} contains NaN or inf")
    return pts


def axis_angle(rotation: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation axis ``n`` (unit) and angle ``kappa`` in ``[0, pi]`` of a rotation (the paper's Eq. 17).

    ``kappa = arccos((tr R - 1) / 2)`` and ``R n = n``; computed through the rotation vector, which is
    accurate near 0 and near pi where the arccos form loses precision. For ``kappa = 0`` the axis is
    undefined and ``(0, 0, 1)`` is returned.
    """
    rotvec = Rotation.from_matrix(validate_rotation(rotation)).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return rotvec / angle, angle


def log_map(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector ``kappa * n`` of a rotation matrix (the matrix logarithm, as a 3-vector)."""
    return Rotation.from_matrix(rotation).as_rotvec()


def exp_map(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix ``exp([rotvec]_x)`` of a rotation vector."""
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


def rotation_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about ``axis`` (normalised here; must be non-zero)."""
    axis = validate_vector(axis, "axis")
    norm = float(np.linalg.norm(axis))
    if norm < 1e-9:
        raise ValueError("axis must be a non-zero vector")
    return exp_map(axis / norm * validate_real(angle, "angle", " of rad"))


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


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``e1, e2`` spanning the plane orthogonal to ``normal`` with ``e1 x e2 = normal``."""
    normal = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - np.dot(helper, normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    return e1, e2


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A rotation about a uniformly random axis by an angle uniform in ``[0, max_angle]``."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return exp_map(axis * rng.uniform(0.0, max_angle))
