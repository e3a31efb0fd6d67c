"""Classical registration baselines (open3d): point-to-plane ICP and FPFH + RANSAC global registration.

Both return the rotation taking cloud a to cloud b (``b ~ R a + t``), on clouds already centred and
scaled by :func:`sb3_cher.perception.sampling.normalize_pair` (unit RMS radius), which is what makes the
distance thresholds below scale-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_cher.perception.kernels import (
    batched_symmetric_icp_kernel,
    point_to_plane_system,
    symmetric_icp_kernel,
)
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
    """Symmetric point-to-plane ICP with normal-compatible correspondences, for small clouds (the numpy
    reference :func:`symmetric_icp_register`; compiled: :func:`batched_symmetric_icp`).

    Each stage is ``(max correspondence distance, minimum cosine between matched normals)``, coarse to
    fine, in normalised units. Rejecting matches whose normals disagree is what removes the bias of
    plain nearest-point ICP on sparse clouds: with ~128 points, the nearest point to a sample near an edge
    often lies on the neighbouring face. Residuals are taken in both directions (a to b and b to a),
    which halves the bias left by the sampling of either cloud.

    :param stages: ``((distance, normal_cos), ...)``.
    :param max_iterations: Gauss-Newton iterations per stage.
    :param tolerance: stop a stage when the update is below this (radians / normalised length).
    :param robust_scale: scale (normalised length) of a Cauchy kernel on the residuals, each iteration
        weighting a match by ``1 / (1 + (r / robust_scale)^2)``; ``None``: plain least squares. On partial
        views a point of one view with no counterpart in the other is matched to the nearest edge and
        pulls the optimum off the truth; the kernel lowers that pull (measured in
        ``benchmarks/results/pose_refinement_ceiling.md``).
    """

    stages: tuple[tuple[float, float], ...] = ((0.3, 0.5), (0.15, 0.5))
    max_iterations: int = 10
    tolerance: float = 1e-5
    robust_scale: float | None = None

    def __post_init__(self) -> None:
        if self.robust_scale is not None and not (np.isfinite(self.robust_scale) and self.robust_scale > 0):
            raise ValueError(f"robust_scale must be > 0 or None, got {self.robust_scale!r}")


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
            if config.robust_scale is not None:
                weight = 1.0 / np.sqrt(1.0 + (res / config.robust_scale) ** 2)
                jac, res = jac * weight[:, None], res * weight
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


def _split_clouds(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
    """Points and normals of both clouds as C-contiguous float64 arrays (what the kernels take)."""
    parts = (a[..., :3], a[..., 3:6], b[..., :3], b[..., 3:6])
    return tuple(np.ascontiguousarray(x, dtype=np.float64) for x in parts)


def _stages(config: SymmetricICPConfig) -> np.ndarray:
    """The kernels' ``(S, 3)`` stages: distance, minimum normal cosine, Cauchy scale (0: none)."""
    stages = np.asarray(config.stages, dtype=np.float64).reshape(-1, 2)
    scale = np.full((len(stages), 1), config.robust_scale or 0.0)
    return np.ascontiguousarray(np.hstack([stages, scale]))


def batched_symmetric_icp(
    clouds_a: np.ndarray,
    clouds_b: np.ndarray,
    init: np.ndarray | None = None,
    config: SymmetricICPConfig | None = None,
    init_translation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`symmetric_icp_register` for a batch of equally sized pairs, compiled
    (:func:`sb3_cher.perception.kernels.batched_symmetric_icp_kernel`): the same algorithm, stopping
    rules, precision (float64) and score, pair by pair; the nearest-neighbour search scans only the
    points within the match distance along one sorted axis, which finds the same matches. What
    ``"symmetric_icp"`` and ``"hybrid"`` run.

    :param clouds_a: ``(B, N, 6)`` normalised source clouds with unit normals.
    :param clouds_b: ``(B, M, 6)`` normalised target clouds with unit normals.
    :param init: ``(B, 3, 3)`` initial rotations (identity if ``None``).
    :param config: stages, iterations and tolerance (:class:`SymmetricICPConfig`).
    :param init_translation: ``(B, 3)`` initial translations; ``None`` (or NaN rows): the translation
        aligning the centroids under the initial rotation.
    :return: ``(rotations (B, 3, 3), translations (B, 3), fitness (B,), inlier_rmse (B,))``, float64;
        fitness and RMSE as :func:`_symmetric_fit`.
    """
    config = config or SymmetricICPConfig()
    a, b = np.asarray(clouds_a), np.asarray(clouds_b)
    if a.ndim != 3 or b.ndim != 3 or a.shape[-1] != 6 or b.shape[-1] != 6 or a.shape[0] != b.shape[0]:
        raise ValueError(f"need (B, N, 6) and (B, M, 6) clouds, got {a.shape} and {b.shape}")
    if init is None:
        rotation = np.broadcast_to(np.eye(3), (len(a), 3, 3))
    else:
        rotation = np.asarray(init, dtype=np.float64)[:, :3, :3]
    if init_translation is None:
        translation = np.full((len(a), 3), np.nan)
    else:
        translation = np.asarray(init_translation, dtype=np.float64).reshape(len(a), 3)
    return batched_symmetric_icp_kernel(
        *_split_clouds(a, b),
        np.ascontiguousarray(rotation, dtype=np.float64),
        np.ascontiguousarray(translation),
        _stages(config),
        int(config.max_iterations),
        float(config.tolerance),
    )


def symmetric_icp_pair(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    init: np.ndarray | None = None,
    config: SymmetricICPConfig | None = None,
    init_translation: np.ndarray | None = None,
) -> RegistrationResult:
    """:func:`batched_symmetric_icp` for one pair, on 2-D arrays.

    :param cloud_a: ``(N, 6)`` normalised source cloud with unit normals.
    :param cloud_b: ``(M, 6)`` normalised target cloud with unit normals.
    :param init: ``(3, 3)`` initial rotation (identity if ``None``).
    :param config: stages, iterations and tolerance (:class:`SymmetricICPConfig`).
    :param init_translation: ``(3,)`` initial translation (``None``: align the centroids).
    """
    a, b = np.asarray(cloud_a), np.asarray(cloud_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 6 or b.shape[1] != 6:
        raise ValueError(f"need (N, 6) and (M, 6) clouds, got {a.shape} and {b.shape}")
    config = config or SymmetricICPConfig()
    start = np.eye(3) if init is None else np.ascontiguousarray(np.asarray(init, dtype=np.float64)[:3, :3])
    shift = np.full(3, np.nan)
    if init_translation is not None:
        shift = np.ascontiguousarray(np.asarray(init_translation, dtype=np.float64).reshape(3))
    # The kernel the batched call runs per pair, called directly: at batch 1 the batch's stacking and
    # broadcasting cost a quarter of the registration.
    rotation, translation, fitness, rmse = symmetric_icp_kernel(
        *_split_clouds(a, b),
        start,
        shift,
        _stages(config),
        int(config.max_iterations),
        float(config.tolerance),
    )
    return RegistrationResult(rotation, translation, float(fitness), float(rmse))


def _finest_system(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: SymmetricICPConfig | None,
) -> np.ndarray:
    """The ``(6, 6)`` Gauss-Newton system (rotation first) of a registration's result, for the matches
    of the finest stage of ``config``."""
    a, b = np.asarray(cloud_a), np.asarray(cloud_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 6 or b.shape[1] != 6:
        raise ValueError(f"need (N, 6) and (M, 6) clouds, got {a.shape} and {b.shape}")
    config = config or SymmetricICPConfig()
    finest = min(config.stages, key=lambda stage: stage[0])
    return point_to_plane_system(
        *_split_clouds(a, b),
        np.ascontiguousarray(rotation, dtype=np.float64),
        np.ascontiguousarray(translation, dtype=np.float64).reshape(3),
        float(finest[0]),
        float(finest[1]),
    )


def _schur_information(system: np.ndarray, keep: slice, marginalise: slice) -> np.ndarray:
    """The information of ``system`` about the ``keep`` block with the ``marginalise`` block
    marginalised out (its Schur complement), symmetrised."""
    block = system[marginalise, marginalise]
    block = block + 1e-9 * max(np.trace(block), 1e-12) * np.eye(block.shape[0])
    info = system[keep, keep] - system[keep, marginalise] @ np.linalg.solve(block, system[marginalise, keep])
    return (info + info.T) / 2.0


def translation_information(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: SymmetricICPConfig | None = None,
) -> np.ndarray:
    """Information ``(3, 3)`` of a symmetric ICP registration about its translation, with the rotation
    marginalised out: the Schur complement of the translation block of the Gauss-Newton system
    (:func:`~sb3_cher.perception.kernels.point_to_plane_system`) at the registration's result, for the
    matches of the finest stage of ``config``. A view dominated by one face constrains the translation
    along the face's normal and hardly at all along the face (ICP then keeps the translation it started
    from): the information says which.

    :param cloud_a: ``(N, 6)`` normalised source cloud with unit normals (as registered).
    :param cloud_b: ``(M, 6)`` normalised target cloud with unit normals.
    :param rotation: ``(3, 3)`` the registration's rotation.
    :param translation: ``(3,)`` its translation (normalised units).
    :return: symmetric ``(3, 3)``, in the clouds' (normalised) units; zero without matches.
    """
    return registration_information(cloud_a, cloud_b, rotation, translation, config)[1]


def rotation_information(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: SymmetricICPConfig | None = None,
) -> np.ndarray:
    """Information ``(3, 3)`` of a symmetric ICP registration about its rotation (rad), with the
    translation marginalised out (the counterpart of :func:`translation_information`). A view that
    matches few points, or only points on a line or a face seen about its normal (an antenna tip, a
    plate face-on), barely constrains the rotation about some axis: its smallest eigenvalue is near 0.
    The arguments are those of :func:`translation_information`.

    :return: symmetric ``(3, 3)``, in 1/rad^2 up to the residuals' variance, with lengths in the clouds'
        normalised units (so it does not depend on the object's size); zero without matches.
    """
    return registration_information(cloud_a, cloud_b, rotation, translation, config)[0]


def registration_information(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: SymmetricICPConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rotation_information` and :func:`translation_information` of one registration, from one
    match of the clouds: ``(rotation information, translation information)``."""
    system = _finest_system(cloud_a, cloud_b, rotation, translation, config)
    return _schur_information(system, slice(0, 3), slice(3, 6)), _schur_information(
        system, slice(3, 6), slice(0, 3)
    )
