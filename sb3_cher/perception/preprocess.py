"""Input checks and open3d preprocessing for clouds that come from a scan rather than a mesh.

:func:`preprocess_scan` removes outliers, down-samples (voxel grid and/or farthest-point sampling to a
fixed count) and estimates outward normals. :func:`validate_pair` is the gate every estimator applies to
user input, so bad input fails with a clear ``ValueError`` instead of deep inside open3d or torch.
"""

from __future__ import annotations

import numpy as np

from sb3_cher.common.so3 import validate_real
from sb3_cher.perception.kernels import (
    CLOUD_DEGENERATE,
    CLOUD_NOT_FINITE,
    CLOUD_ZERO_NORMAL,
    cloud_status_kernel,
    point_spreads_kernel,
)

MIN_POINTS = 16  # below this neither PointNet pooling nor FPFH / ICP normals are meaningful
#: Largest coordinate (or normal component) a cloud may hold, in any unit: far beyond any sensor's
#: range, and far enough below float64's 1.8e308 that the squared distances and covariances of millions
#: of points stay finite (coordinates of 1e155 overflowed them: the estimate came back as the identity or
#: the eigen-solver failed).
MAX_ABS_COORDINATE = 1e100


def validate_cloud(cloud: np.ndarray, name: str = "cloud", min_points: int = MIN_POINTS) -> np.ndarray:
    """Check one ``(N, 3)`` or ``(N, 6)`` cloud and return it unchanged (as an ndarray).

    :raises ValueError: if it is not a float32/float64 array, has the wrong shape, is empty, has fewer
        than ``min_points`` points, contains NaN/inf or values beyond :data:`MAX_ABS_COORDINATE`, has all
        points equal (degenerate), or has zero normals.
    """
    if not isinstance(cloud, np.ndarray):
        cloud = np.asarray(cloud)
    if cloud.dtype not in (np.float32, np.float64):
        # float16 keeps 3 significant digits (1 mm on a 1 m object is lost), longdouble is not supported
        raise ValueError(f"{name} must be a float32 or float64 array, got dtype {cloud.dtype}")
    if cloud.ndim != 2 or cloud.shape[1] not in (3, 6):
        raise ValueError(f"{name} must have shape (N, 3) or (N, 6), got {cloud.shape}")
    if cloud.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if cloud.shape[0] < min_points:
        raise ValueError(f"{name} has {cloud.shape[0]} points; at least {min_points} are needed")
    status = cloud_status_kernel(np.ascontiguousarray(cloud, dtype=np.float64))
    if status == CLOUD_NOT_FINITE:
        raise ValueError(f"{name} contains NaN or inf coordinates")
    largest = float(np.abs(cloud).max())
    if largest > MAX_ABS_COORDINATE:
        raise ValueError(
            f"{name} has a coordinate of magnitude {largest:.3g}; at most {MAX_ABS_COORDINATE:g} is "
            "supported (squared distances and covariances must stay finite in float64)"
        )
    if status == CLOUD_DEGENERATE:
        raise ValueError(f"{name} is degenerate: all points are (nearly) equal")
    if status == CLOUD_ZERO_NORMAL:
        raise ValueError(f"{name} has zero-length normals in columns 3-5")
    return cloud


def validate_pair(
    cloud_a: np.ndarray, cloud_b: np.ndarray, min_points: int = MIN_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Validate two clouds and check they agree in dtype and channel count.

    :raises ValueError: see :func:`validate_cloud`; also on mismatched dtypes or channel counts.
    """
    a = validate_cloud(cloud_a, "cloud_a", min_points)
    b = validate_cloud(cloud_b, "cloud_b", min_points)
    if a.dtype != b.dtype:
        raise ValueError(f"cloud_a and cloud_b have mismatched dtypes ({a.dtype} vs {b.dtype})")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"cloud_a has {a.shape[1]} columns but cloud_b has {b.shape[1]}; both need 3 or 6")
    return a, b


#: Below this ratio of a cloud's smallest to largest principal spread (standard deviations), that
#: direction counts as flat: a ratio of 1e-3 is a 1 mm thick slab on a 1 m object, far below LiDAR noise.
FLAT_RATIO = 1e-3
#: A flat cloud whose two in-plane spreads agree within this ratio is treated as a disc: its rotation
#: about the plane's normal is not observable from the points (a square gives a 4-fold ambiguity, a
#: disc none at all), so an estimate would be a confident guess.
DISC_RATIO = 0.9


def check_not_degenerate(cloud: np.ndarray, name: str = "cloud") -> None:
    """Refuse clouds from which a relative rotation cannot be determined.

    :raises ValueError: if the points lie on a line (the rotation about it is free) or on a flat disc
        (the rotation about its normal is free); see :data:`FLAT_RATIO` and :data:`DISC_RATIO`.
    """
    points = np.ascontiguousarray(cloud, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3 or len(points) == 0:
        raise ValueError(f"{name} must have shape (N, 3) or (N, 6) with N > 0, got {points.shape}")
    spread = point_spreads_kernel(points)  # descending
    if spread[0] <= 0:
        raise ValueError(f"{name} is degenerate: all points are (nearly) equal")
    if spread[1] < FLAT_RATIO * spread[0]:
        raise ValueError(
            f"{name} is degenerate: its points are collinear (spreads {spread[0]:.3g}, {spread[1]:.3g}), "
            "so the rotation about that line cannot be estimated"
        )
    if spread[2] < FLAT_RATIO * spread[0] and spread[1] >= DISC_RATIO * spread[0]:
        raise ValueError(
            f"{name} is degenerate: its points form a flat, round disc (spreads {spread[0]:.3g}, "
            f"{spread[1]:.3g}, {spread[2]:.3g}), so the rotation about its normal cannot be estimated"
        )


def to_open3d(cloud: np.ndarray):
    """An ``open3d.geometry.PointCloud`` from an ``(N, 3|6)`` array (columns 3-5 as normals)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud[:, :3], dtype=np.float64))
    if cloud.shape[1] == 6:
        pcd.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud[:, 3:6], dtype=np.float64))
    return pcd


def from_open3d(pcd) -> np.ndarray:
    """``(N, 6)`` array from an open3d cloud with normals, ``(N, 3)`` without."""
    points = np.asarray(pcd.points)
    if pcd.has_normals():
        return np.concatenate([points, np.asarray(pcd.normals)], axis=1)
    return points.copy()


def estimate_normals(cloud: np.ndarray, k: int = 16, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Estimate normals by local PCA (open3d, ``k`` nearest neighbours) and orient them.

    Orientation: towards ``viewpoint`` if given (a scan's sensor position, normals then face the sensor),
    otherwise away from the centroid (outward for a closed, roughly star-shaped object).

    :return: ``(N, 6)`` cloud.
    """
    import open3d as o3d

    validate_cloud(cloud)
    pcd = to_open3d(cloud[:, :3])
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=min(k, len(cloud) - 1)))
    points, normals = np.asarray(pcd.points), np.asarray(pcd.normals).copy()
    if viewpoint is not None:
        reference = np.asarray(viewpoint, dtype=np.float64).reshape(1, 3) - points
    else:
        reference = points - points.mean(axis=0)
    flip = np.einsum("ij,ij->i", normals, reference) < 0
    normals[flip] *= -1
    return np.concatenate([points, normals], axis=1)


def farthest_point_sample(cloud: np.ndarray, count: int) -> np.ndarray:
    """``count`` farthest-point samples of an ``(N, 3|6)`` cloud (normals travel with their points), as
    ``(count, C)`` float64 rows in the cloud's own order; the whole cloud if ``count >= N``.

    open3d's C++ sampler (``farthest_point_down_sample``, open3d >= 0.17): deterministic, it starts at
    point 0 and each next point is the one farthest from those chosen. It selected the same points as
    the numpy loop it replaces on every cloud tried (20 random clouds each of 256-4096 points, 128
    samples) and took 25-190x less time (0.14 against 26 ms at 256 points, 7.0 against 173 ms at 4096,
    2-core machine shared with other jobs, 2026-12-15).
    """
    if count >= len(cloud):
        return np.asarray(cloud, dtype=np.float64)
    return from_open3d(to_open3d(cloud).farthest_point_down_sample(count))


def voxel_thin(cloud: np.ndarray, voxel_size: float) -> np.ndarray:
    """One point per occupied cube of side ``voxel_size`` (the mean of its points; open3d's
    ``voxel_down_sample``; normals, if given, are averaged and renormalised).

    A scanning sensor's returns per unit of surface fall with the square of the range, so a part of the
    object close to the sensor can hold most of a scan; a registration then weighs that part most and
    learns little about the rest (LiDAR odometry thins scans on a voxel grid first for this reason). On a
    grid finer than the far surface's ray spacing only the near, over-sampled parts lose points.

    :raises ValueError: if ``voxel_size`` is not a positive finite number (a bool or a string neither).
    """
    if not validate_real(voxel_size, "voxel_size", " of m") > 0:
        raise ValueError(f"voxel_size must be a positive number of metres, got {voxel_size!r}")
    thinned = from_open3d(to_open3d(np.asarray(cloud)).voxel_down_sample(float(voxel_size)))
    if thinned.shape[1] == 6:
        norms = np.linalg.norm(thinned[:, 3:], axis=1, keepdims=True)
        thinned[:, 3:] /= np.where(norms > 0, norms, 1.0)
    return thinned


def preprocess_scan(
    cloud: np.ndarray,
    num_points: int = 128,
    voxel_size: float | None = None,
    remove_outliers: bool = True,
    outlier_neighbors: int = 16,
    outlier_std_ratio: float = 2.5,
    normal_neighbors: int = 16,
    viewpoint: np.ndarray | None = None,
    method: str = "fps",
) -> np.ndarray:
    """Turn a raw scan into a fixed-size ``(num_points, 6)`` cloud with oriented normals (open3d).

    Steps: drop non-finite rows; statistical outlier removal; optional voxel down-sampling; normal
    estimation on the remaining points (before thinning, where neighbourhoods are dense); then
    ``num_points`` points by farthest-point sampling (``method="fps"``, even coverage) or uniformly at
    random (``method="random"``, seed 0).

    :raises ValueError: if fewer than ``num_points`` points survive, or on bad input.
    """
    if method not in ("fps", "random"):
        raise ValueError(f"method must be 'fps' or 'random', got {method!r}")
    array = np.asarray(cloud)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise ValueError(f"cloud must have shape (N, 3) or (N, 6), got {array.shape}")
    array = array[np.all(np.isfinite(array), axis=1), :3].astype(np.float64)
    validate_cloud(array, "cloud (finite rows)", min_points=max(num_points, 4))
    pcd = to_open3d(array)
    if remove_outliers:
        pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=outlier_neighbors, std_ratio=outlier_std_ratio)
    points = np.asarray(pcd.points)
    if voxel_size is not None:
        points = voxel_thin(points, voxel_size)
    if len(points) < num_points:
        raise ValueError(
            f"only {len(points)} points remain after outlier removal / down-sampling; {num_points} are needed"
        )
    with_normals = estimate_normals(points, k=normal_neighbors, viewpoint=viewpoint)
    if method == "fps":
        return farthest_point_sample(with_normals, num_points)
    indices = np.random.default_rng(0).choice(len(with_normals), size=num_points, replace=False)
    return with_normals[np.sort(indices)]


__all__ = [
    "MIN_POINTS",
    "check_not_degenerate",
    "estimate_normals",
    "farthest_point_sample",
    "from_open3d",
    "preprocess_scan",
    "to_open3d",
    "validate_cloud",
    "validate_pair",
    "voxel_thin",
]
