"""Classical registration baselines (open3d): point-to-plane ICP and FPFH + RANSAC global registration.

Both return the rotation taking cloud a to cloud b (``b ~ R a + t``), on clouds already centred and
scaled by :func:`sb3_cher.perception.sampling.normalize_pair` (unit RMS radius), which is what makes the
distance thresholds below scale-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sb3_cher.perception.preprocess import estimate_normals, to_open3d


@dataclass
class ICPConfig:
    """Coarse-to-fine point-to-plane ICP in normalised units (clouds of unit RMS radius).

    :param correspondence_distances: maximum correspondence distance of each stage, coarse to fine. With
        128 points on a unit-radius object, neighbours lie about 0.2-0.3 apart; too small a first stage
        finds no correspondence and ICP silently returns its initial guess.
    :param max_iterations: iterations per stage.
    :param point_to_plane: point-to-plane (needs target normals) rather than point-to-point.
    """

    correspondence_distances: tuple[float, ...] = (0.6, 0.3, 0.15)
    max_iterations: int = 30
    point_to_plane: bool = True


@dataclass
class RegistrationResult:
    """Outcome of one registration: rotation ``(3, 3)``, translation ``(3,)``, open3d fitness (share of
    points of a with a correspondence) and inlier RMSE of the last stage."""

    rotation: np.ndarray
    translation: np.ndarray
    fitness: float
    inlier_rmse: float


def _with_normals(cloud: np.ndarray) -> np.ndarray:
    return cloud if cloud.shape[1] == 6 else estimate_normals(cloud)


def icp_register(
    cloud_a: np.ndarray, cloud_b: np.ndarray, init: np.ndarray | None = None, config: ICPConfig | None = None
) -> RegistrationResult:
    """Refine the rigid transform taking ``cloud_a`` onto ``cloud_b`` from ``init`` (rotation ``(3, 3)`` or
    transform ``(4, 4)``; identity if ``None``).

    :param cloud_a: ``(N, 3|6)`` normalised source cloud.
    :param cloud_b: ``(M, 3|6)`` normalised target cloud (normals estimated if absent).
    """
    import open3d as o3d

    config = config or ICPConfig()
    registration = o3d.pipelines.registration
    source = to_open3d(cloud_a)
    target = to_open3d(_with_normals(cloud_b) if config.point_to_plane else cloud_b)
    transform = np.eye(4)
    if init is not None:
        init = np.asarray(init, dtype=np.float64)
        if init.shape == (3, 3):
            transform[:3, :3] = init
        elif init.shape == (4, 4):
            transform = init.copy()
        else:
            raise ValueError(f"init must be a (3, 3) rotation or a (4, 4) transform, got {init.shape}")
    estimation = (
        registration.TransformationEstimationPointToPlane()
        if config.point_to_plane
        else registration.TransformationEstimationPointToPoint()
    )
    criteria = registration.ICPConvergenceCriteria(max_iteration=config.max_iterations)
    fitness, rmse = 0.0, float("inf")
    for distance in config.correspondence_distances:
        result = registration.registration_icp(source, target, distance, transform, estimation, criteria)
        if result.fitness > 0:  # a stage without correspondences returns its input: keep the previous one
            transform, fitness, rmse = np.asarray(result.transformation), result.fitness, result.inlier_rmse
    return RegistrationResult(transform[:3, :3].copy(), transform[:3, 3].copy(), float(fitness), float(rmse))


@dataclass
class FPFHConfig:
    """FPFH + RANSAC global registration in normalised units.

    Defaults were picked on 128-point clouds with 1 % noise (radius 0.5 / 0.8 / 1.2, mutual filter on /
    off, inlier distance 0.15 / 0.3): sparse clouds need a wide feature radius, and the mutual filter
    leaves too few matches. Even so RANSAC finds the right basin only about half the time at 128 points.

    :param feature_radius: FPFH neighbourhood radius.
    :param max_neighbors: FPFH neighbour cap.
    :param mutual_filter: keep only reciprocal nearest features.
    :param max_correspondence_distance: RANSAC inlier distance.
    :param edge_length_ratio: RANSAC's edge-length consistency check.
    :param ransac_iterations: maximum RANSAC iterations.
    :param confidence: RANSAC stopping confidence.
    :param seed: open3d's global random seed, set before each call (RANSAC is still non-deterministic when
        open3d runs it on several threads; set ``OMP_NUM_THREADS=1`` for repeatable results).
    :param refine_with_icp: finish with :func:`icp_register` from the RANSAC estimate.
    """

    feature_radius: float = 1.0
    max_neighbors: int = 100
    mutual_filter: bool = False
    max_correspondence_distance: float = 0.3
    edge_length_ratio: float = 0.9
    ransac_iterations: int = 100000
    confidence: float = 0.999
    seed: int = 0
    refine_with_icp: bool = True


def fpfh_ransac_register(
    cloud_a: np.ndarray, cloud_b: np.ndarray, config: FPFHConfig | None = None, icp: ICPConfig | None = None
) -> RegistrationResult:
    """Global registration (no initial guess) by FPFH feature matching and RANSAC, optionally refined
    by ICP. Handles large rotations that defeat plain ICP, at a higher cost and with random failures."""
    import open3d as o3d

    config = config or FPFHConfig()
    registration = o3d.pipelines.registration
    o3d.utility.random.seed(config.seed)
    source, target = to_open3d(_with_normals(cloud_a)), to_open3d(_with_normals(cloud_b))
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=config.feature_radius, max_nn=config.max_neighbors)
    feature_a = registration.compute_fpfh_feature(source, search)
    feature_b = registration.compute_fpfh_feature(target, search)
    result = registration.registration_ransac_based_on_feature_matching(
        source,
        target,
        feature_a,
        feature_b,
        config.mutual_filter,
        config.max_correspondence_distance,
        registration.TransformationEstimationPointToPoint(False),
        3,
        [
            registration.CorrespondenceCheckerBasedOnEdgeLength(config.edge_length_ratio),
            registration.CorrespondenceCheckerBasedOnDistance(config.max_correspondence_distance),
        ],
        registration.RANSACConvergenceCriteria(config.ransac_iterations, config.confidence),
    )
    transform = np.asarray(result.transformation)
    fitness, rmse = float(result.fitness), float(result.inlier_rmse)
    if config.refine_with_icp:
        return icp_register(cloud_a, cloud_b, init=transform, config=icp)
    return RegistrationResult(transform[:3, :3].copy(), transform[:3, 3].copy(), fitness, rmse)


@dataclass
class SymmetricICPConfig:
    """Symmetric point-to-plane ICP with normal-compatible correspondences (numpy, for small clouds).

    Each stage is ``(max correspondence distance, minimum cosine between matched normals)``, coarse to
    fine, in normalised units. Rejecting matches whose normals disagree is what removes the bias of
    plain nearest-point ICP on sparse clouds: with ~128 points, the nearest point to a sample near an edge
    often lies on the neighbouring face. Residuals are taken in both directions (a to b and b to a),
    which halves the bias left by the sampling of either cloud.

    :param stages: ``((distance, normal_cos), ...)``.
    :param max_iterations: Gauss-Newton iterations per stage.
    :param tolerance: stop a stage when the update is below this (radians / normalised length).
    """

    stages: tuple[tuple[float, float], ...] = ((0.3, 0.5), (0.15, 0.5))
    max_iterations: int = 10
    tolerance: float = 1e-5


def _small_rotation(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1.0 - np.cos(angle)) * (cross @ cross)


def symmetric_icp_register(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    init: np.ndarray | None = None,
    config: SymmetricICPConfig | None = None,
) -> RegistrationResult:
    """Refine the rotation taking ``cloud_a`` to ``cloud_b`` from ``init`` (identity if ``None``) by
    symmetric, normal-compatible point-to-plane ICP (:class:`SymmetricICPConfig`).

    Both clouds need normals (``(N, 6)``; estimated if absent). ``fitness`` and ``inlier_rmse`` score
    the final alignment (see :func:`_symmetric_fit`).
    """
    config = config or SymmetricICPConfig()
    a, b = _with_normals(cloud_a), _with_normals(cloud_b)
    points_a, normals_a = a[:, :3], a[:, 3:6]
    points_b, normals_b = b[:, :3], b[:, 3:6]
    rotation = np.eye(3) if init is None else np.asarray(init, dtype=np.float64)[:3, :3].copy()
    translation = points_b.mean(axis=0) - rotation @ points_a.mean(axis=0)
    square_b = (points_b**2).sum(axis=1)
    points_b_t, normals_b_t = np.ascontiguousarray(points_b.T), np.ascontiguousarray(normals_b.T)
    rows_a, rows_b = np.arange(len(points_a)), np.arange(len(points_b))
    jacobian = np.empty((len(points_a) + len(points_b), 6))
    residual = np.empty(len(points_a) + len(points_b))
    for distance, normal_cos in config.stages:
        for _ in range(config.max_iterations):
            p = points_a @ rotation.T + translation
            n = normals_a @ rotation.T
            d2 = (p * p).sum(axis=1)[:, None] + square_b[None, :] - 2.0 * (p @ points_b_t)
            d2 = np.where((n @ normals_b_t) >= normal_cos, d2, np.inf)
            # a -> b: residual (p_i - q_j) . n_j ; b -> a: residual (p_i - q_j) . n_i (n_i turns with p_i,
            # so its derivative in the rotation update w is w . (q_j x n_i)).
            j = np.argmin(d2, axis=1)
            keep_a = d2[rows_a, j] < distance**2
            i = np.argmin(d2, axis=0)
            keep_b = d2[i, rows_b] < distance**2
            count_a, count_b = int(keep_a.sum()), int(keep_b.sum())
            if count_a + count_b < 6:
                break
            pa, qa, na = p[keep_a], points_b[j[keep_a]], normals_b[j[keep_a]]
            pb, qb, nb = p[i[keep_b]], points_b[keep_b], n[i[keep_b]]
            total = count_a + count_b
            lever = np.concatenate([pa, qb])
            normal = np.concatenate([na, nb])
            jac = jacobian[:total]
            jac[:, 0] = lever[:, 1] * normal[:, 2] - lever[:, 2] * normal[:, 1]
            jac[:, 1] = lever[:, 2] * normal[:, 0] - lever[:, 0] * normal[:, 2]
            jac[:, 2] = lever[:, 0] * normal[:, 1] - lever[:, 1] * normal[:, 0]
            jac[:, 3:] = normal
            res = residual[:total]
            res[:count_a] = ((pa - qa) * na).sum(axis=1)
            res[count_a:] = ((pb - qb) * nb).sum(axis=1)
            step = np.linalg.solve(jac.T @ jac + 1e-9 * np.eye(6), -(jac.T @ res))
            delta = _small_rotation(step[:3])
            rotation = delta @ rotation
            translation = delta @ translation + step[3:]
            if np.linalg.norm(step) < config.tolerance:
                break
    fitness, rmse = _symmetric_fit(points_a @ rotation.T + translation, normals_a @ rotation.T, b, config)
    return RegistrationResult(rotation, translation, fitness, rmse)


def _symmetric_fit(
    points: np.ndarray, normals: np.ndarray, target: np.ndarray, config: SymmetricICPConfig
) -> tuple[float, float]:
    """Score an alignment at the *coarsest* stage's distance: the share of source points with a
    normal-compatible target point that near, and their RMS point-to-plane residual. (At the finest
    distance most points of a sparse cloud have no neighbour at all, which makes a poor score.)"""
    distance, normal_cos = max(config.stages, key=lambda stage: stage[0])
    d2 = ((points[:, None, :] - target[None, :, :3]) ** 2).sum(-1)
    d2 = np.where(normals @ target[:, 3:6].T >= normal_cos, d2, np.inf)
    j = np.argmin(d2, axis=1)
    keep = d2[np.arange(len(points)), j] < distance**2
    if not np.any(keep):
        return 0.0, float("inf")
    residual = ((points[keep] - target[j[keep], :3]) * target[j[keep], 3:6]).sum(1)
    return float(keep.mean()), float(np.sqrt(np.mean(residual**2)))


_FAR = np.float32(1e30)  # squared-distance penalty of normal-incompatible pairs
_NEXT, _LAST = [1, 2, 0], [2, 0, 1]  # (l x n)_k = l_{k+1} n_{k+2} - l_{k+2} n_{k+1}


# so(3) generators: skew(w) = w @ _GENERATORS, reshaped to (3, 3).
_GENERATORS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Batched twin of :func:`_small_rotation`: rotations ``(B, 3, 3)`` for rotation vectors ``(B, 3)``,
    ``I + sinc(t) K + (1 - cos t) / t^2 K^2`` with ``K = skew(w)``, ``t = |w|`` (``np.sinc`` is safe at 0;
    ``(1 - cos t) / t^2 = sinc(t / 2)^2 / 2``)."""
    angle = np.sqrt((w * w).sum(1)) / np.pi
    cross = (w @ _GENERATORS).reshape(-1, 3, 3)
    first = np.sinc(angle)[:, None, None]
    second = (0.5 * np.sinc(0.5 * angle) ** 2)[:, None, None]
    return np.eye(3) + first * cross + second * (cross @ cross)


def _compatible_distances(
    p: np.ndarray, n: np.ndarray, target_aug: np.ndarray, normals_b_t: np.ndarray, normal_cos: float
) -> np.ndarray:
    """Squared distances ``(B, N, M)`` from transformed points ``p`` to the target points, plus
    :data:`_FAR` where the normals disagree (cosine below ``normal_cos``), so such a pair is never the
    nearest compatible one nor within any distance threshold. One matrix product gives the distances:
    ``[p, |p|^2, 1] . [-2 q, 1, |q|^2]``. (Adding the penalty is several times faster than writing
    ``inf`` through the mask, which branches on every element.)"""
    augmented = np.concatenate([p, (p * p).sum(-1, keepdims=True), np.ones_like(p[..., :1])], axis=2)
    d2 = augmented @ target_aug
    d2 += _FAR * ((n @ normals_b_t) < normal_cos)
    return d2


def batched_symmetric_icp(
    clouds_a: np.ndarray,
    clouds_b: np.ndarray,
    init: np.ndarray | None = None,
    config: SymmetricICPConfig | None = None,
    chunk: int = 8,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`symmetric_icp_register` for a batch of equally sized pairs at once, vectorised.

    Same algorithm, stopping rules and score, pair by pair: brute-force nearest normal-compatible
    neighbours (one ``N x M`` matrix product per pair) in both directions and one 6x6 Gauss-Newton
    solve per pair and iteration; a pair leaves a stage when its update falls below ``tolerance`` or
    fewer than 6 matches remain. The ``N x M`` work runs in float32 (the reference runs in float64; the
    two agree to about 1e-4 deg), the 6x6 systems and the poses in float64, on chunks of ``chunk`` pairs
    so that the distance matrices stay in the CPU cache. Per iteration it makes a few dozen array
    operations for the whole chunk instead of that many per pair.

    :param clouds_a: ``(B, N, 6)`` normalised source clouds with unit normals.
    :param clouds_b: ``(B, M, 6)`` normalised target clouds with unit normals.
    :param init: ``(B, 3, 3)`` initial rotations (identity if ``None``).
    :param config: stages, iterations and tolerance (:class:`SymmetricICPConfig`).
    :param chunk: pairs processed together.
    :return: ``(rotations (B, 3, 3), translations (B, 3), fitness (B,), inlier_rmse (B,))``, float64;
        fitness and RMSE as :func:`_symmetric_fit`.
    """
    config = config or SymmetricICPConfig()
    a = np.asarray(clouds_a, dtype=np.float32)
    b = np.asarray(clouds_b, dtype=np.float32)
    if a.ndim != 3 or b.ndim != 3 or a.shape[-1] != 6 or b.shape[-1] != 6 or a.shape[0] != b.shape[0]:
        raise ValueError(f"need (B, N, 6) and (B, M, 6) clouds, got {a.shape} and {b.shape}")
    if init is None:
        rotation = np.broadcast_to(np.eye(3), (len(a), 3, 3))
    else:
        rotation = np.asarray(init, dtype=np.float64)[:, :3, :3]
    step = max(1, int(chunk))
    outputs = [
        _batched_symmetric_icp(a[s : s + step], b[s : s + step], rotation[s : s + step], config)
        for s in range(0, len(a), step)
    ]
    return tuple(np.concatenate([o[k] for o in outputs]) for k in range(4))


def _symmetric_icp_step(
    clouds: tuple[np.ndarray, ...],
    rotation: np.ndarray,
    translation: np.ndarray,
    distance: float,
    normal_cos: float,
    tolerance: float,
    ridge: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss-Newton iteration of :func:`batched_symmetric_icp` for the pairs in ``clouds``:
    ``(rotation, translation, still active)``; a pair with fewer than 6 matches keeps its pose."""
    points_a, normals_a, points_b, normals_b, target_aug, normals_b_t = clouds
    batch, count_a, count_b = points_a.shape[0], points_a.shape[1], points_b.shape[1]
    rows = np.arange(batch)[:, None]
    rotation_t = rotation.transpose(0, 2, 1).astype(np.float32)
    p = points_a @ rotation_t + translation[:, None, :].astype(np.float32)
    n = normals_a @ rotation_t
    d2 = _compatible_distances(p, n, target_aug, normals_b_t, normal_cos)
    j = d2.argmin(axis=2)  # a -> b
    i = d2.argmin(axis=1)  # b -> a
    keep = (
        np.concatenate([d2[rows, np.arange(count_a)[None], j], d2[rows, i, np.arange(count_b)[None]]], axis=1)
        < distance**2
    )
    active = keep.sum(1) >= 6
    if not active.any():
        return rotation, translation, active
    # a -> b: residual (p_i - q_j) . n_j, lever p_i; b -> a: (p_i - q_j) . n_i, lever q_j.
    lever = np.concatenate([p, points_b], axis=1)
    normal = np.concatenate([normals_b[rows, j], n[rows, i]], axis=1)
    gap = np.concatenate([p - points_b[rows, j], p[rows, i] - points_b], axis=1)
    weight = keep.astype(np.float32)
    jacobian = np.concatenate(
        [
            lever[..., _NEXT] * normal[..., _LAST] - lever[..., _LAST] * normal[..., _NEXT],
            normal,
            ((gap * normal).sum(-1) * weight)[..., None],
        ],
        axis=2,
    )
    system = ((jacobian[..., :6] * weight[..., None]).transpose(0, 2, 1) @ jacobian).astype(np.float64)
    update = -np.linalg.solve(system[..., :6] + ridge, system[..., 6:])[..., 0] * active[:, None]
    delta = _rodrigues(update[:, :3])
    rotation = delta @ rotation
    translation = np.einsum("bij,bj->bi", delta, translation) + update[:, 3:]
    active &= np.sqrt((update * update).sum(1)) >= tolerance
    return rotation, translation, active


def _batched_symmetric_icp(
    a: np.ndarray, b: np.ndarray, rotation: np.ndarray, config: SymmetricICPConfig
) -> tuple[np.ndarray, ...]:
    batch, count_a = a.shape[0], a.shape[1]
    points_a, normals_a = a[..., :3], a[..., 3:]
    points_b, normals_b = b[..., :3], b[..., 3:]
    normals_b_t = np.ascontiguousarray(normals_b.transpose(0, 2, 1))
    target_aug = np.ascontiguousarray(
        np.concatenate(
            [-2.0 * points_b, np.ones_like(points_b[..., :1]), (points_b * points_b).sum(-1, keepdims=True)],
            axis=2,
        ).transpose(0, 2, 1)
    )
    rotation = np.array(rotation, dtype=np.float64)
    translation = points_b.mean(1, dtype=np.float64) - np.einsum(
        "bij,bj->bi", rotation, points_a.mean(1, dtype=np.float64)
    )
    ridge = 1e-9 * np.eye(6)
    everyone = np.arange(batch)
    for distance, normal_cos in config.stages:
        active = np.ones(batch, dtype=bool)
        live = everyone
        subset = (points_a, normals_a, points_b, normals_b, target_aug, normals_b_t)
        for _ in range(config.max_iterations):
            # Only the pairs still active in this stage are computed (copies made when the set shrinks).
            if len(live) != int(active.sum()):
                live = np.flatnonzero(active)
                subset = tuple(
                    x[live] for x in (points_a, normals_a, points_b, normals_b, target_aug, normals_b_t)
                )
            rotation[live], translation[live], active[live] = _symmetric_icp_step(
                subset, rotation[live], translation[live], distance, normal_cos, config.tolerance, ridge
            )
            if not active.any():
                break
    rows = np.arange(batch)[:, None]
    index_a = np.arange(count_a)[None]
    # Score at the coarsest stage, as _symmetric_fit.
    distance, normal_cos = max(config.stages, key=lambda stage: stage[0])
    rotation_t = rotation.transpose(0, 2, 1).astype(np.float32)
    p = points_a @ rotation_t + translation[:, None, :].astype(np.float32)
    d2 = _compatible_distances(p, normals_a @ rotation_t, target_aug, normals_b_t, normal_cos)
    j = d2.argmin(axis=2)
    keep = d2[rows, index_a, j] < distance**2
    residual = ((p - points_b[rows, j]) * normals_b[rows, j]).sum(-1).astype(np.float64)
    kept = keep.sum(1)
    fitness = kept / count_a
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.where(kept > 0, np.sqrt((residual**2 * keep).sum(1) / np.maximum(kept, 1)), np.inf)
    return rotation, translation, fitness, rmse


def _small_rotation_fast(w: np.ndarray) -> np.ndarray:
    """:func:`_small_rotation` (Rodrigues) on Python floats: a few microseconds instead of tens."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.eye(3)
    s, c = math.sin(angle), 1.0 - math.cos(angle)
    x, y, z = x / angle, y / angle, z / angle
    return np.array(
        [
            [1.0 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z],
            [s * z + c * x * y, 1.0 - c * (x * x + z * z), -s * x + c * y * z],
            [-s * y + c * x * z, s * x + c * y * z, 1.0 - c * (x * x + y * y)],
        ]
    )


def symmetric_icp_pair(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    init: np.ndarray | None = None,
    config: SymmetricICPConfig | None = None,
) -> RegistrationResult:
    """:func:`batched_symmetric_icp` for one pair, on 2-D arrays: the same algorithm, stopping rules and
    score (float32 for the ``N x M`` work, float64 for the 6x6 systems and the pose), with about half the
    array operations per Gauss-Newton iteration of the batched code at batch 1 (no batch axis, no
    active-set bookkeeping, preallocated buffers). What ``"hybrid"`` runs for a single pair.

    :param cloud_a: ``(N, 6)`` normalised source cloud with unit normals.
    :param cloud_b: ``(M, 6)`` normalised target cloud with unit normals.
    :param init: ``(3, 3)`` initial rotation (identity if ``None``).
    :param config: stages, iterations and tolerance (:class:`SymmetricICPConfig`).
    """
    config = config or SymmetricICPConfig()
    a = np.asarray(cloud_a, dtype=np.float32)
    b = np.asarray(cloud_b, dtype=np.float32)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 6 or b.shape[1] != 6:
        raise ValueError(f"need (N, 6) and (M, 6) clouds, got {a.shape} and {b.shape}")
    count_a, count_b = len(a), len(b)
    points_a, normals_a = np.ascontiguousarray(a[:, :3]), np.ascontiguousarray(a[:, 3:])
    points_b, normals_b = np.ascontiguousarray(b[:, :3]), np.ascontiguousarray(b[:, 3:])
    normals_b_t = np.ascontiguousarray(normals_b.T)
    # [p, |p|^2, 1] . [-2 q, 1, |q|^2] = |p - q|^2 in one matrix product.
    target_aug = np.empty((5, count_b), dtype=np.float32)
    target_aug[:3] = -2.0 * points_b.T
    target_aug[3] = 1.0
    target_aug[4] = (points_b * points_b).sum(1)
    source_aug = np.empty((count_a, 5), dtype=np.float32)
    source_aug[:, 4] = 1.0
    rotation = np.eye(3) if init is None else np.array(init, dtype=np.float64)[:3, :3]
    translation = points_b.mean(0, dtype=np.float64) - rotation @ points_a.mean(0, dtype=np.float64)
    # Flat indices of (i, j(i)) and (i(j), j) in the N x M distance matrix.
    offsets_a, rows_b = np.arange(count_a) * count_b, np.arange(count_b)
    # Rows 0..N-1: a -> b, residual (p_i - q_j) . n_j, lever p_i; rows N..: b -> a, (p_i - q_j) . n_i,
    # lever q_j. A rejected match gets a zero normal, which zeroes its whole row (lever x normal, normal
    # and residual), so no weights are needed. Columns of ``jacobian``: lever x normal, normal, residual.
    lever = np.empty((count_a + count_b, 3), dtype=np.float32)
    lever[count_a:] = points_b
    normal = np.empty_like(lever)
    gap = np.empty_like(lever)
    jacobian = np.empty((count_a + count_b, 7), dtype=np.float32)
    ridge = 1e-9 * np.eye(6)
    for distance, normal_cos in config.stages:
        limit = distance**2
        for _ in range(config.max_iterations):
            rotation_t = rotation.T.astype(np.float32)
            p = points_a @ rotation_t
            p += translation.astype(np.float32)
            n = normals_a @ rotation_t
            source_aug[:, :3] = p
            source_aug[:, 3] = (p * p).sum(1)
            d2 = source_aug @ target_aug
            d2 += _FAR * ((n @ normals_b_t) < normal_cos)
            j = d2.argmin(1)
            i = d2.argmin(0)
            flat = d2.ravel()
            keep_a = flat.take(offsets_a + j) < limit
            keep_b = flat.take(i * count_b + rows_b) < limit
            if np.count_nonzero(keep_a) + np.count_nonzero(keep_b) < 6:
                break
            lever[:count_a] = p
            np.multiply(normals_b.take(j, axis=0), keep_a[:, None], out=normal[:count_a])
            np.multiply(n.take(i, axis=0), keep_b[:, None], out=normal[count_a:])
            np.subtract(p, points_b.take(j, axis=0), out=gap[:count_a])
            np.subtract(p.take(i, axis=0), points_b, out=gap[count_a:])
            jacobian[:, :3] = lever[:, _NEXT] * normal[:, _LAST] - lever[:, _LAST] * normal[:, _NEXT]
            jacobian[:, 3:6] = normal
            np.einsum("ij,ij->i", gap, normal, out=jacobian[:, 6])
            system = (jacobian[:, :6].T @ jacobian).astype(np.float64)
            update = -np.linalg.solve(system[:, :6] + ridge, system[:, 6])
            delta = _small_rotation_fast(update[:3])
            rotation = delta @ rotation
            translation = delta @ translation + update[3:]
            if math.sqrt(float(update @ update)) < config.tolerance:
                break
    # Score at the coarsest stage, as _symmetric_fit.
    distance, normal_cos = max(config.stages, key=lambda stage: stage[0])
    rotation_t = rotation.T.astype(np.float32)
    p = points_a @ rotation_t + translation.astype(np.float32)
    source_aug[:, :3] = p
    source_aug[:, 3] = (p * p).sum(1)
    d2 = source_aug @ target_aug
    d2 += _FAR * (((normals_a @ rotation_t) @ normals_b_t) < normal_cos)
    j = d2.argmin(1)
    keep = d2.ravel().take(offsets_a + j) < distance**2
    if not keep.any():
        return RegistrationResult(rotation, translation, 0.0, float("inf"))
    residual = ((p[keep] - points_b[j[keep]]) * normals_b[j[keep]]).sum(1).astype(np.float64)
    return RegistrationResult(rotation, translation, float(keep.mean()), float(np.sqrt(np.mean(residual**2))))
