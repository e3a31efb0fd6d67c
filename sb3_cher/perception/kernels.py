"""Compiled (numba) inner loops of the perception stack: symmetric ICP, the PointNet's k-NN features,
and the input checks and normalisation every estimator call makes.

All work on clouds of about a hundred points, where numpy's cost is the number of array operations
(dozens per ICP iteration, each a few microseconds) rather than arithmetic. The ICP's nearest-neighbour
search scans, for each point, only the slab of the other cloud (sorted along its longest axis) within
the match distance, in both directions at once; the 6x6 Gauss-Newton system comes from one product of
the stacked residual rows. The alignment iterations' softmax uses an inline polynomial exponential
(:func:`_exp_nonpositive`, :func:`_exp_nonpositive_f32`) that LLVM vectorises. Compiled functions are
cached on disk (numba's ``cache=True``), so only the first run on a machine pays the compilation (about
30 s on the development machine).

The Python-facing wrappers with argument checks are :func:`sb3_cher.perception.icp.batched_symmetric_icp`
(and its one-pair form :func:`sb3_cher.perception.icp.symmetric_icp_pair`),
:func:`sb3_cher.perception.preprocess.validate_cloud`,
:func:`sb3_cher.perception.sampling.normalize_pair` and the PointNet's inference twin
(:class:`sb3_cher.perception.pointnet.InferenceRotationNet`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _rodrigues_left(update: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> None:
    """Apply the small rotation ``exp([update[:3]]x)`` and translation ``update[3:]`` on the left of the
    pose ``(rotation, translation)``, in place: ``R <- dR R``, ``t <- dR t + dt``."""
    x, y, z = update[0], update[1], update[2]
    angle = math.sqrt(x * x + y * y + z * z)
    delta = np.eye(3)
    if angle >= 1e-12:
        s, c = math.sin(angle), 1.0 - math.cos(angle)
        x, y, z = x / angle, y / angle, z / angle
        delta[0, 0] = 1.0 - c * (y * y + z * z)
        delta[0, 1] = -s * z + c * x * y
        delta[0, 2] = s * y + c * x * z
        delta[1, 0] = s * z + c * x * y
        delta[1, 1] = 1.0 - c * (x * x + z * z)
        delta[1, 2] = -s * x + c * y * z
        delta[2, 0] = -s * y + c * x * z
        delta[2, 1] = s * x + c * y * z
        delta[2, 2] = 1.0 - c * (x * x + y * y)
    new_rotation = delta @ rotation
    new_translation = delta @ translation
    for r in range(3):
        translation[r] = new_translation[r] + update[3 + r]
        for col in range(3):
            rotation[r, col] = new_rotation[r, col]


@_jit
def _transform(
    points: np.ndarray, normals: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
    out_points: np.ndarray, out_normals: np.ndarray,
) -> None:  # fmt: skip
    """``out_points = points R^T + t`` and ``out_normals = normals R^T``, in place."""
    for i in range(points.shape[0]):
        for r in range(3):
            out_points[i, r] = (
                rotation[r, 0] * points[i, 0]
                + rotation[r, 1] * points[i, 1]
                + rotation[r, 2] * points[i, 2]
                + translation[r]
            )
            out_normals[i, r] = (
                rotation[r, 0] * normals[i, 0]
                + rotation[r, 1] * normals[i, 1]
                + rotation[r, 2] * normals[i, 2]
            )


@_jit
def _sorted_target(points_b: np.ndarray, normals_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Cloud b prepared for :func:`_match`: its points and normals as ``(6, M)`` rows (x, y, z, nx, ny,
    nz) sorted along the axis of largest extent, the sorting permutation, and that axis."""
    extent = np.empty(3)
    for r in range(3):
        extent[r] = points_b[:, r].max() - points_b[:, r].min()
    axis = int(np.argmax(extent))
    order = np.argsort(points_b[:, axis], kind="mergesort")
    target = np.empty((6, points_b.shape[0]))
    for m in range(points_b.shape[0]):
        for r in range(3):
            target[r, m] = points_b[order[m], r]
            target[3 + r, m] = normals_b[order[m], r]
    return target, order, axis


@_jit
def _match(
    p: np.ndarray, n: np.ndarray, target: np.ndarray, order: np.ndarray, axis: int, distance: float,
    normal_cos: float, row_best: np.ndarray, row_index: np.ndarray, col_best: np.ndarray,
    col_index: np.ndarray,
) -> None:  # fmt: skip
    """Nearest normal-compatible neighbours both ways, within ``distance``: for each point i of
    (transformed) a the nearest point ``row_index[i]`` of b at squared distance ``row_best[i]``, and for
    each point j of b the nearest point ``col_index[j]`` of a; a pair counts only if its normals' cosine
    is at least ``normal_cos`` and it is nearer than ``distance`` (``inf``, index -1, where there is none).
    That is the brute-force search's answer for every match ICP keeps (it keeps only matches nearer than
    ``distance``), found by scanning only the slab ``|x_j - x_i| <= distance`` of b sorted along one axis
    (:func:`_sorted_target`): a fifth to a tenth of the points of a unit-radius cloud."""
    count_a = p.shape[0]
    limit = distance * distance
    keys = target[axis]
    col_best[:] = np.inf
    col_index[:] = -1
    for i in range(count_a):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        key = p[i, axis]
        low = np.searchsorted(keys, key - distance, side="left")
        high = np.searchsorted(keys, key + distance, side="right")
        best, best_j = np.inf, -1
        for m in range(low, high):
            dx, dy, dz = px - target[0, m], py - target[1, m], pz - target[2, m]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 >= limit or nx * target[3, m] + ny * target[4, m] + nz * target[5, m] < normal_cos:
                continue
            j = order[m]
            if d2 < best or (d2 == best and j < best_j):  # ties: the lowest index, as numpy's argmin
                best, best_j = d2, j
            if d2 < col_best[j] or (d2 == col_best[j] and i < col_index[j]):
                col_best[j] = d2
                col_index[j] = i
        row_best[i], row_index[i] = best, best_j


@_jit
def _set_row(rows: np.ndarray, r: int, lever: np.ndarray, normal: np.ndarray, residual: float) -> None:
    """Row ``r`` of the stacked system ``[J | r]``: ``J = [lever x normal, normal]``."""
    rows[r, 0] = lever[1] * normal[2] - lever[2] * normal[1]
    rows[r, 1] = lever[2] * normal[0] - lever[0] * normal[2]
    rows[r, 2] = lever[0] * normal[1] - lever[1] * normal[0]
    rows[r, 3], rows[r, 4], rows[r, 5] = normal[0], normal[1], normal[2]
    rows[r, 6] = residual


@_jit
def _point_to_plane(p: np.ndarray, q: np.ndarray, normal: np.ndarray) -> float:
    return (p[0] - q[0]) * normal[0] + (p[1] - q[1]) * normal[1] + (p[2] - q[2]) * normal[2]


@_jit
def _stack_rows(
    p: np.ndarray, n: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray, row_index: np.ndarray,
    col_index: np.ndarray, rows: np.ndarray,
) -> int:  # fmt: skip
    """The symmetric system ``[J | r]`` of the matches :func:`_match` found, into ``rows`` (a to b: lever
    the moved point ``p_i``, normal of b; b to a: lever ``q_j``, normal of the moved a; unmatched rows
    zero). Returns the number of matches."""
    count_a, count_b = p.shape[0], points_b.shape[0]
    rows[:] = 0.0
    matches = 0
    for i in range(count_a):
        if row_index[i] >= 0:
            j = row_index[i]
            _set_row(rows, i, p[i], normals_b[j], _point_to_plane(p[i], points_b[j], normals_b[j]))
            matches += 1
    for j in range(count_b):
        if col_index[j] >= 0:
            i = col_index[j]
            _set_row(rows, count_a + j, points_b[j], n[i], _point_to_plane(p[i], points_b[j], n[i]))
            matches += 1
    return matches


@_jit
def _cauchy_weights(rows: np.ndarray, scale: float) -> None:
    """Weight each row ``[J | r]`` of the system in place by the square root of the Cauchy kernel's
    weight ``1 / (1 + (r / scale)^2)`` of its residual (iteratively reweighted least squares): matches
    whose residual is many noise levels long, mostly points of one view with no counterpart in the other
    matched to the nearest edge, pull the solution less."""
    for k in range(rows.shape[0]):
        ratio = rows[k, 6] / scale
        weight = 1.0 / math.sqrt(1.0 + ratio * ratio)
        for c in range(7):
            rows[k, c] *= weight


@_jit
def symmetric_icp_kernel(
    points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
    init: np.ndarray, init_translation: np.ndarray, stages: np.ndarray, max_iterations: int,
    tolerance: float,
) -> tuple[np.ndarray, np.ndarray, float, float]:  # fmt: skip
    """Symmetric, normal-compatible point-to-plane ICP of one pair (float64 throughout), the algorithm of
    :func:`sb3_cher.perception.icp.symmetric_icp_register`: per stage ``(distance, normal_cos)`` of
    ``stages`` (``(S, 2)``) at most ``max_iterations`` Gauss-Newton steps on the residuals
    ``(p_i - q_j) . n_j`` (a to b, lever ``p_i``) and ``(p_i - q_j) . n_i`` (b to a, lever ``q_j``) of the
    matches nearer than ``distance``, each row weighted by the Cauchy kernel of scale ``stages[s, 2]`` where
    ``stages`` has a third column and it is > 0; a stage ends when the update is below ``tolerance`` or fewer
    than 6 matches remain. Returns ``(rotation, translation, fitness, inlier_rmse)``, scored at the coarsest
    stage (share of a's points with a compatible match, RMS point-to-plane residual of those).
    ``init_translation`` (3,) starts the translation; NaN entries start it at the one that aligns the
    centroids (right when both clouds show the same surface, not between two partial views)."""
    count_a, count_b = points_a.shape[0], points_b.shape[0]
    rotation = init.copy()
    mean_a, mean_b = np.zeros(3), np.zeros(3)
    for r in range(3):  # scalar updates (``mean_a += points_a[i]`` allocates a temporary per point)
        for i in range(count_a):
            mean_a[r] += points_a[i, r]
        for j in range(count_b):
            mean_b[r] += points_b[j, r]
    translation = mean_b / count_b - rotation @ (mean_a / count_a)
    if np.all(np.isfinite(init_translation)):
        translation = init_translation.copy()
    target, order, axis = _sorted_target(points_b, normals_b)
    p, n = np.empty((count_a, 3)), np.empty((count_a, 3))
    row_best, row_index = np.empty(count_a), np.empty(count_a, dtype=np.int64)
    col_best, col_index = np.empty(count_b), np.empty(count_b, dtype=np.int64)
    # One row per possible match (a -> b, then b -> a); unmatched rows stay zero.
    rows = np.empty((count_a + count_b, 7))
    ridge = 1e-9 * np.eye(6)
    for stage in range(stages.shape[0]):
        distance, normal_cos = stages[stage, 0], stages[stage, 1]
        robust_scale = stages[stage, 2] if stages.shape[1] > 2 else 0.0
        for _ in range(max_iterations):
            _transform(points_a, normals_a, rotation, translation, p, n)
            _match(p, n, target, order, axis, distance, normal_cos, row_best, row_index, col_best, col_index)
            matches = _stack_rows(p, n, points_b, normals_b, row_index, col_index, rows)
            if matches < 6:
                break
            if robust_scale > 0.0:
                _cauchy_weights(rows, robust_scale)
            system = rows.T @ rows
            update = -np.linalg.solve(system[:6, :6] + ridge, system[:6, 6:].copy())[:, 0]
            _rodrigues_left(update, rotation, translation)
            if math.sqrt(update @ update) < tolerance:
                break
    coarsest = 0
    for stage in range(stages.shape[0]):
        if stages[stage, 0] > stages[coarsest, 0]:
            coarsest = stage
    distance, normal_cos = stages[coarsest, 0], stages[coarsest, 1]
    _transform(points_a, normals_a, rotation, translation, p, n)
    _match(p, n, target, order, axis, distance, normal_cos, row_best, row_index, col_best, col_index)
    kept, squares = 0, 0.0
    for i in range(count_a):
        if row_index[i] >= 0:
            j = row_index[i]
            squares += _point_to_plane(p[i], points_b[j], normals_b[j]) ** 2
            kept += 1
    if kept == 0:
        return rotation, translation, 0.0, np.inf
    return rotation, translation, kept / count_a, math.sqrt(squares / kept)


@_jit
def point_to_plane_system(
    points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
    rotation: np.ndarray, translation: np.ndarray, distance: float, normal_cos: float,
) -> np.ndarray:  # fmt: skip
    """``J^T J`` ``(6, 6)`` (rotation, then translation) of :func:`symmetric_icp_kernel`'s Gauss-Newton
    system at the transform ``(rotation, translation)``, for the matches of one stage ``(distance,
    normal_cos)``: how well the registration's matches pin each direction of the transform down (its
    information, up to the residuals' variance)."""
    count_a, count_b = points_a.shape[0], points_b.shape[0]
    target, order, axis = _sorted_target(points_b, normals_b)
    p, n = np.empty((count_a, 3)), np.empty((count_a, 3))
    row_best, row_index = np.empty(count_a), np.empty(count_a, dtype=np.int64)
    col_best, col_index = np.empty(count_b), np.empty(count_b, dtype=np.int64)
    _transform(points_a, normals_a, rotation, translation, p, n)
    _match(p, n, target, order, axis, distance, normal_cos, row_best, row_index, col_best, col_index)
    rows = np.empty((count_a + count_b, 7))
    _stack_rows(p, n, points_b, normals_b, row_index, col_index, rows)
    jacobian = np.ascontiguousarray(rows[:, :6])
    return jacobian.T @ jacobian


@_jit
def batched_symmetric_icp_kernel(
    points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
    init: np.ndarray, init_translation: np.ndarray, stages: np.ndarray, max_iterations: int,
    tolerance: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`symmetric_icp_kernel` for ``B`` equally sized pairs (``(B, N, 3)`` arrays, ``init``
    ``(B, 3, 3)``, ``init_translation`` ``(B, 3)``), one after the other: ``(rotations, translations,
    fitness, inlier_rmse)``."""
    batch = points_a.shape[0]
    rotations, translations = np.empty((batch, 3, 3)), np.empty((batch, 3))
    fitness, rmse = np.empty(batch), np.empty(batch)
    for k in range(batch):
        rotation, translation, fit, error = symmetric_icp_kernel(
            points_a[k], normals_a[k], points_b[k], normals_b[k], init[k], init_translation[k], stages,
            max_iterations, tolerance,
        )  # fmt: skip
        rotations[k], translations[k], fitness[k], rmse[k] = rotation, translation, fit, error
    return rotations, translations, fitness, rmse


@_jit
def _nearest_neighbors(points: np.ndarray, k: int, out: np.ndarray) -> None:
    """The ``k`` nearest other points of every point of ``points`` ``(N, 3)`` (exact squared distances),
    into ``out`` ``(N, k)``, nearest first.

    Per point: one vectorised row of distances; the candidates within a bound (1.5 times the previous
    point's k-th distance, doubled until at least ``k`` fall inside: on a sampled surface neighbouring
    radii are alike) are compacted without branches; only those go through the sorted list of the ``k``
    nearest. Measured on 128-point clouds: 43 us against 120 us for the sorted list over every point and
    157-357 us for a sweep along a sorted axis, whose unpredictable branches cost more than the distances
    it skips."""
    count = points.shape[0]
    xs, ys, zs = points[:, 0].copy(), points[:, 1].copy(), points[:, 2].copy()
    distances = np.empty(count)
    candidates = np.empty(count, dtype=np.int64)
    best = np.empty(k)
    index = np.empty(k, dtype=np.int64)
    bound = np.inf
    for i in range(count):
        px, py, pz = xs[i], ys[i], zs[i]
        for j in range(count):
            dx, dy, dz = xs[j] - px, ys[j] - py, zs[j] - pz
            distances[j] = dx * dx + dy * dy + dz * dz
        distances[i] = np.inf  # a point is not its own neighbour
        while True:
            found = 0
            for j in range(count):  # write every index, advance only for those inside the bound
                candidates[found] = j
                found += distances[j] <= bound
            if found >= k:
                break
            bound *= 2.0
        filled = 0
        for c in range(found):
            j = candidates[c]
            d2 = distances[j]
            if filled < k:
                slot = filled
                filled += 1
            elif d2 < best[k - 1]:
                slot = k - 1
            else:
                continue
            while slot > 0 and best[slot - 1] > d2:  # insertion into the sorted list
                best[slot], index[slot] = best[slot - 1], index[slot - 1]
                slot -= 1
            best[slot], index[slot] = d2, j
        out[i] = index
        bound = 1.5 * best[k - 1]


@_jit
def point_pair_features_kernel(cloud: np.ndarray, neighbors: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-invariant features of centred ``(B, N, 6)`` float32 clouds (points and unit normals), as
    :func:`sb3_cher.perception.pointnet.invariant_point_features`: for each of the ``k`` nearest other
    points ``j`` of point ``i`` (:func:`_nearest_neighbors`; ``k = min(neighbors, N - 1)``, unordered),
    the point-pair feature ``(|d|, n_i . d^, n_j . d^, n_i . n_j)`` with ``d = p_j - p_i``,
    ``(B, N, k, 4)``; and per point ``(|p_i|, n_i . p_i^)``, ``(B, N, 2)``."""
    batch, count = cloud.shape[0], cloud.shape[1]
    k = min(neighbors, count - 1)
    pair = np.empty((batch, count, k, 4), dtype=np.float32)
    point = np.empty((batch, count, 2), dtype=np.float32)
    index = np.empty((count, k), dtype=np.int64)
    for b in range(batch):
        c = cloud[b]
        _nearest_neighbors(c[:, :3].astype(np.float64), k, index)
        for i in range(count):
            px, py, pz = np.float64(c[i, 0]), np.float64(c[i, 1]), np.float64(c[i, 2])
            nx, ny, nz = c[i, 3], c[i, 4], c[i, 5]
            for m in range(k):
                j = index[i, m]
                dx, dy, dz = c[j, 0] - px, c[j, 1] - py, c[j, 2] - pz
                length = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
                mx, my, mz = c[j, 3], c[j, 4], c[j, 5]
                pair[b, i, m, 0] = length
                pair[b, i, m, 1] = (nx * dx + ny * dy + nz * dz) / length
                pair[b, i, m, 2] = (mx * dx + my * dy + mz * dz) / length
                pair[b, i, m, 3] = nx * mx + ny * my + nz * mz
            radius = math.sqrt(px * px + py * py + pz * pz)
            point[b, i, 0] = radius
            point[b, i, 1] = (nx * px + ny * py + nz * pz) / max(radius, 1e-9)
    return pair, point


#: Codes of :func:`cloud_status_kernel`.
CLOUD_OK, CLOUD_NOT_FINITE, CLOUD_DEGENERATE, CLOUD_ZERO_NORMAL = 0, 1, 2, 3


@_jit
def cloud_status_kernel(cloud: np.ndarray) -> int:
    """What is wrong with an ``(N, 3|6)`` float64 cloud, in one pass: :data:`CLOUD_NOT_FINITE` (a NaN or
    inf anywhere), :data:`CLOUD_DEGENERATE` (largest extent of the points at most ``1e-9`` of their
    largest magnitude, or of 1), :data:`CLOUD_ZERO_NORMAL` (a normal shorter than ``1e-9``), else
    :data:`CLOUD_OK`."""
    count, channels = cloud.shape
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    magnitude = 1.0
    zero_normal = False
    for i in range(count):
        for c in range(channels):
            if not math.isfinite(cloud[i, c]):
                return CLOUD_NOT_FINITE
        for r in range(3):
            value = cloud[i, r]
            low[r], high[r] = min(low[r], value), max(high[r], value)
            magnitude = max(magnitude, abs(value))
        if channels == 6:
            norm2 = cloud[i, 3] ** 2 + cloud[i, 4] ** 2 + cloud[i, 5] ** 2
            zero_normal |= norm2 < 1e-18
    if (high - low).max() <= 1e-9 * magnitude:
        return CLOUD_DEGENERATE
    return CLOUD_ZERO_NORMAL if zero_normal else CLOUD_OK


@_jit
def _centroid(cloud: np.ndarray) -> np.ndarray:
    """Mean of the points (columns 0-2) of an ``(N, C)`` float64 cloud, summed point by point in order
    (the same sums, bit for bit, wherever a kernel needs a centroid)."""
    mean = np.zeros(3)
    for i in range(cloud.shape[0]):
        for r in range(3):
            mean[r] += cloud[i, r]
    return mean / cloud.shape[0]


@_jit
def point_spreads_kernel(cloud: np.ndarray) -> np.ndarray:
    """Principal spreads (standard deviations, descending) of the points (columns 0-2) of an ``(N, C)``
    float64 cloud: the square roots of the eigenvalues of their covariance (``ddof=1``, as
    ``np.cov``), from a two-pass covariance. One compiled call instead of ``np.cov`` and ``eigvalsh``
    (0.15 ms per cloud in numpy, most of it call overhead)."""
    count = cloud.shape[0]
    mean = _centroid(cloud)
    covariance = np.zeros((3, 3))
    for i in range(count):
        x, y, z = cloud[i, 0] - mean[0], cloud[i, 1] - mean[1], cloud[i, 2] - mean[2]
        covariance[0, 0] += x * x
        covariance[0, 1] += x * y
        covariance[0, 2] += x * z
        covariance[1, 1] += y * y
        covariance[1, 2] += y * z
        covariance[2, 2] += z * z
    for r in range(3):
        for c in range(r):
            covariance[r, c] = covariance[c, r]
    covariance /= max(count - 1, 1)
    eigenvalues = np.linalg.eigvalsh(covariance)
    return np.sqrt(np.maximum(eigenvalues, 0.0))[::-1].copy()


@_jit
def normalize_pair_kernel(
    cloud_a: np.ndarray, cloud_b: np.ndarray, unit_normals: bool
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`sb3_cher.perception.sampling.normalize_pair` of two float64 clouds in one pass each: copies
    centred on their own centroids and divided by the common RMS radius (``scale``, returned; 0 when all
    points coincide); with ``unit_normals`` the normals (columns 3-5) are also made unit length."""
    out = (cloud_a.copy(), cloud_b.copy())
    squares = 0.0
    for cloud in out:
        count = cloud.shape[0]
        mean = _centroid(cloud)
        total = 0.0
        for i in range(count):
            for r in range(3):
                cloud[i, r] -= mean[r]
                total += cloud[i, r] ** 2
            if unit_normals:
                norm = math.sqrt(cloud[i, 3] ** 2 + cloud[i, 4] ** 2 + cloud[i, 5] ** 2)
                for r in range(3, 6):
                    cloud[i, r] /= norm
        squares += 0.5 * total / count
    scale = math.sqrt(squares)
    if scale > 1e-12:
        for cloud in out:
            cloud[:, :3] /= scale
    return out[0], out[1], scale


@_jit
def _weighted_procrustes(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation minimising ``sum_i w_i |R s_i + t - t_i|^2`` (weights sum to 1)."""
    source_mean, target_mean = np.zeros(3), np.zeros(3)
    for i in range(source.shape[0]):  # scalar updates: ``weights[i] * source[i]`` allocates a temporary
        for r in range(3):
            source_mean[r] += weights[i] * source[i, r]
            target_mean[r] += weights[i] * target[i, r]
    covariance = np.zeros((3, 3))
    for i in range(source.shape[0]):
        for r in range(3):
            for c in range(3):
                covariance[r, c] += (
                    weights[i] * (target[i, r] - target_mean[r]) * (source[i, c] - source_mean[c])
                )
    u, _, vh = np.linalg.svd(covariance)
    if np.linalg.det(u @ vh) < 0:  # a reflection: flip the axis of the smallest singular value
        u[:, 2] = -u[:, 2]
    rotation = u @ vh
    return rotation, target_mean - rotation @ source_mean


@_jit
def _project_to_so3(matrix: np.ndarray) -> np.ndarray:
    """Nearest rotation to a ``(3, 3)`` matrix: ``U diag(1, 1, det(U V^T)) V^T`` (as
    :func:`sb3_cher.perception.rotations.project_to_so3`)."""
    u, _, vh = np.linalg.svd(matrix)
    if np.linalg.det(u @ vh) < 0:
        u[:, 2] = -u[:, 2]
    return u @ vh


#: Partial maxima :func:`_maximum` keeps (two AVX-512 or four AVX2 registers of float64).
_MAX_LANES = 16


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _maximum(values: np.ndarray, initial: float, lanes: np.ndarray) -> float:
    """``max(initial, values.max())``, through ``_MAX_LANES`` partial maxima (``lanes``, scratch of that
    length) that each block of values updates elementwise. A running scalar maximum is a chain of
    dependent compare-selects that LLVM does not vectorise (about 4 cycles per value here); elementwise
    updates it does. The maximum of the same values is the same number in any order, so the softmaxes
    that use it are bitwise those of the running maximum (measured on 64 uniform-rotation pairs: the
    alignment iterations 20 % faster, every output bitwise equal)."""
    count = values.shape[0]
    blocked = count - count % _MAX_LANES
    for lane in range(_MAX_LANES):
        lanes[lane] = initial
    for start in range(0, blocked, _MAX_LANES):
        for lane in range(_MAX_LANES):
            value = values[start + lane]
            lanes[lane] = value if value > lanes[lane] else lanes[lane]
    top = initial
    for j in range(blocked, count):
        top = values[j] if values[j] > top else top
    for lane in range(_MAX_LANES):
        top = lanes[lane] if lanes[lane] > top else top
    return top


@numba.njit(cache=True, nogil=True, fastmath=True)
def alignment_starts_kernel(
    points_a: np.ndarray, points_b: np.ndarray, similarity: np.ndarray, match_scale: float,
    point_logits: np.ndarray, head: np.ndarray, count: int,
) -> np.ndarray:  # fmt: skip
    """The starting poses of the learned alignment iterations of one pair, in float64:
    the first ``count`` of (``M_head + M_corr`` projected onto SO(3), ``M_corr`` projected, the
    identity), ``(count, 3, 3)``, where ``M_corr`` is the soft-correspondence cross-covariance of
    :func:`sb3_cher.perception.pointnet.soft_correspondence_covariance` (matches by the softmax of
    ``match_scale`` times the descriptor products ``similarity`` ``(N, M)``, point weights by the
    softmax of ``point_logits`` ``(N,)``) and ``head`` ``(3, 3)`` the rotation head's matrix."""
    count_a, count_b = points_a.shape[0], points_b.shape[0]
    logits_a = point_logits.astype(np.float64)  # float32 from the network: exact in float64
    prior = np.exp(logits_a - logits_a.max())
    prior /= prior.sum()
    matched = np.zeros((count_a, 3))
    logits = np.empty(count_b)
    lanes = np.empty(_MAX_LANES)
    bx, by, bz = points_b[:, 0].copy(), points_b[:, 1].copy(), points_b[:, 2].copy()
    for i in range(count_a):
        for j in range(count_b):
            logits[j] = match_scale * similarity[i, j]
        top = _maximum(logits, -np.inf, lanes)
        total = mx = my = mz = 0.0
        for j in range(count_b):
            # Unit descriptors: the logits span at most 2 match_scale (27.6 for the shipped weights), so
            # the exponential's floor at -30 is not reached (and where it were, 1e-13 of the top term).
            e = _exp_nonpositive(logits[j] - top)
            total += e
            mx += e * bx[j]
            my += e * by[j]
            mz += e * bz[j]
        matched[i, 0], matched[i, 1], matched[i, 2] = mx, my, mz
        for r in range(3):
            matched[i, r] /= total
    source_mean, matched_mean = np.zeros(3), np.zeros(3)
    for i in range(count_a):
        for r in range(3):
            source_mean[r] += prior[i] * points_a[i, r]
            matched_mean[r] += prior[i] * matched[i, r]
    covariance = np.zeros((3, 3))
    for i in range(count_a):
        for r in range(3):
            for c in range(3):
                offset = (matched[i, r] - matched_mean[r]) * (points_a[i, c] - source_mean[c])
                covariance[r, c] += prior[i] * offset
    starts = np.empty((count, 3, 3))
    candidates = (head + covariance, covariance)
    for h in range(count):
        if h < 2:
            starts[h] = _project_to_so3(candidates[h])
        else:
            starts[h] = np.eye(3)
    return starts


#: Where :func:`_exp_nonpositive` stops: ``exp(-30) ~ 1e-13`` of the largest term of a softmax.
_EXP_FLOOR = -30.0


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp_nonpositive(x: float) -> float:
    """``exp(x)`` for ``x <= 0`` (``x`` below :data:`_EXP_FLOOR` counts as the floor), as arithmetic
    LLVM can vectorise: ``exp(x / 64) ** 64``, the inner exponential by its Taylor polynomial of degree
    12 on ``[-0.47, 0]`` (relative error below 1e-12 after the six squarings). numba's ``math.exp`` is a
    scalar library call per element (without Intel's SVML, which is not installed here), and the
    softmax of the alignment iterations evaluates a hundred thousand of them per pair: measured 5x
    faster on 1e5 values."""
    y = max(x, _EXP_FLOOR) * (1.0 / 64.0)
    p = 1.0 / 479001600.0
    p = p * y + 1.0 / 39916800.0
    p = p * y + 1.0 / 3628800.0
    p = p * y + 1.0 / 362880.0
    p = p * y + 1.0 / 40320.0
    p = p * y + 1.0 / 5040.0
    p = p * y + 1.0 / 720.0
    p = p * y + 1.0 / 120.0
    p = p * y + 1.0 / 24.0
    p = p * y + 1.0 / 6.0
    p = p * y + 0.5
    p = p * y + 1.0
    p = p * y + 1.0
    for _ in range(6):
        p = p * p
    return p


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp_nonpositive_f32(x: np.float32) -> np.float32:
    """:func:`_exp_nonpositive` in float32 for the alignment iterations' softmax: ``exp(x / 64) ** 64``,
    the inner exponential by its Taylor polynomial of degree 8 on ``[-0.47, 0]``; relative error below
    6e-6 after the six squarings (float32 round-off, doubled by each squaring), floor as
    :data:`_EXP_FLOOR`. Twice the lanes per vector of the float64 one, and four fewer terms."""
    y = max(x, np.float32(_EXP_FLOOR)) * np.float32(1.0 / 64.0)
    p = np.float32(1.0 / 40320.0)
    p = p * y + np.float32(1.0 / 5040.0)
    p = p * y + np.float32(1.0 / 720.0)
    p = p * y + np.float32(1.0 / 120.0)
    p = p * y + np.float32(1.0 / 24.0)
    p = p * y + np.float32(1.0 / 6.0)
    p = p * y + np.float32(0.5)
    p = p * y + np.float32(1.0)
    p = p * y + np.float32(1.0)
    for _ in range(6):
        p = p * p
    return p


@numba.njit(cache=True, nogil=True, fastmath=True)
def refine_alignment_kernel(
    points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
    similarity: np.ndarray, point_logits: np.ndarray, starts: np.ndarray,
    alpha: np.ndarray, beta: np.ndarray, gamma: np.ndarray, slack: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The learned alignment iterations of :func:`sb3_cher.perception.pointnet.refine_alignment` for one
    pair from each of ``H`` starting rotations ``starts`` ``(H, 3, 3)`` (translation 0):
    ``(last rotations (H, 3, 3), inlier mass (H,))``. ``alpha``, ``beta``, ``gamma`` are the
    iterations' (already exponentiated) weights, ``slack`` their slack logits; ``similarity`` ``(N, M)``
    the descriptor products, ``point_logits`` ``(N,)`` the per-point weight logits.

    The ``N x M`` matching logits, their softmax and the matched sums run in float32 (the network's own
    precision, twice the lanes per vector of float64); the poses, the per-point masses and weights and
    the weighted Procrustes step stay in float64. Measured on 64 uniform-rotation pairs of unseen
    objects: 30 % less CPU time than the float64 kernel, the last rotations within 1.5e-5 deg of it
    and the same best-scoring start on every pair."""
    count_a, count_b = points_a.shape[0], points_b.shape[0]
    count = starts.shape[0]
    out_rotation = np.empty((count, 3, 3))
    out_mass = np.empty(count)
    logits_a = point_logits.astype(np.float64)  # float32 from the network: exact in float64
    prior = np.exp(logits_a - logits_a.max())
    prior /= prior.sum()
    f32 = np.float32
    bx, by, bz = points_b[:, 0].astype(f32), points_b[:, 1].astype(f32), points_b[:, 2].astype(f32)
    nx, ny, nz = normals_b[:, 0].astype(f32), normals_b[:, 1].astype(f32), normals_b[:, 2].astype(f32)
    logits = np.empty(count_b, dtype=f32)
    lanes = np.empty(_MAX_LANES, dtype=f32)
    matched = np.empty((count_a, 3))
    mass = np.empty(count_a)
    weights = np.empty(count_a)
    for h in range(count):
        rotation = starts[h].copy()
        translation = np.zeros(3)
        for k in range(alpha.shape[0]):
            a_k, b_k, g_k, s_k = f32(alpha[k]), f32(beta[k]), f32(gamma[k]), f32(slack[k])
            for i in range(count_a):
                # The moved point and its turned normal, as scalars (no small-array allocations).
                px = f32(
                    rotation[0, 0] * points_a[i, 0]
                    + rotation[0, 1] * points_a[i, 1]
                    + rotation[0, 2] * points_a[i, 2]
                    + translation[0]
                )
                py = f32(
                    rotation[1, 0] * points_a[i, 0]
                    + rotation[1, 1] * points_a[i, 1]
                    + rotation[1, 2] * points_a[i, 2]
                    + translation[1]
                )
                pz = f32(
                    rotation[2, 0] * points_a[i, 0]
                    + rotation[2, 1] * points_a[i, 1]
                    + rotation[2, 2] * points_a[i, 2]
                    + translation[2]
                )
                qx = f32(
                    rotation[0, 0] * normals_a[i, 0]
                    + rotation[0, 1] * normals_a[i, 1]
                    + rotation[0, 2] * normals_a[i, 2]
                )
                qy = f32(
                    rotation[1, 0] * normals_a[i, 0]
                    + rotation[1, 1] * normals_a[i, 1]
                    + rotation[1, 2] * normals_a[i, 2]
                )
                qz = f32(
                    rotation[2, 0] * normals_a[i, 0]
                    + rotation[2, 1] * normals_a[i, 1]
                    + rotation[2, 2] * normals_a[i, 2]
                )
                row = similarity[i]
                for j in range(count_b):  # straight-line float32 arithmetic: LLVM vectorises it
                    dx, dy, dz = px - bx[j], py - by[j], pz - bz[j]
                    logits[j] = (
                        a_k * row[j]
                        - b_k * (dx * dx + dy * dy + dz * dz)
                        + g_k * (qx * nx[j] + qy * ny[j] + qz * nz[j])
                    )
                top = _maximum(logits, s_k, lanes)
                slack_share = _exp_nonpositive_f32(s_k - top)
                total = slack_share
                mx = my = mz = f32(0.0)
                for j in range(count_b):  # vectorised too: the exponential is inline arithmetic
                    e = _exp_nonpositive_f32(logits[j] - top)
                    total += e
                    mx += e * bx[j]
                    my += e * by[j]
                    mz += e * bz[j]
                matched_share = 1.0 - np.float64(slack_share) / np.float64(total)
                mass[i] = matched_share
                scale = 1.0 / (np.float64(total) * max(matched_share, 1e-6))
                matched[i, 0], matched[i, 1], matched[i, 2] = mx * scale, my * scale, mz * scale
            weight_sum = 0.0
            for i in range(count_a):
                weights[i] = mass[i] * prior[i]
                weight_sum += weights[i]
            weights /= max(weight_sum, 1e-9)
            rotation, translation = _weighted_procrustes(points_a, matched, weights)
        out_rotation[h] = rotation
        out_mass[h] = mass.mean()
    return out_rotation, out_mass


# ---------------------------------------------------------------------------- the network, one pair
#: Columns of a layer row of :func:`network_pair_kernel`'s table: where ``W^T`` starts in the flat
#: weights, its fan-in and fan-out, where the bias starts (-1: none) and whether a ReLU follows.
LAYER_COLUMNS = ("weight_offset", "fan_in", "fan_out", "bias_offset", "relu")


@_jit
def _layer_weight(weights: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``W^T`` ``(fan_in, fan_out)`` of a layer row, a view of the flat weights."""
    return weights[row[0] : row[0] + row[1] * row[2]].reshape(row[1], row[2])


@_jit
def _dense(x: np.ndarray, weights: np.ndarray, row: np.ndarray) -> np.ndarray:
    """One folded layer on the rows of ``x`` ``(R, fan_in)`` float32: ``x W^T + b`` (ReLU if the row
    says so), the product by BLAS (``np.dot``), bias and ReLU in the same pass over the output."""
    out = np.dot(x, _layer_weight(weights, row))
    fan_out = row[2]
    if row[3] >= 0:
        bias = weights[row[3] : row[3] + fan_out]
        for r in range(out.shape[0]):
            for c in range(fan_out):
                out[r, c] += bias[c]
    if row[4]:
        for r in range(out.shape[0]):
            for c in range(fan_out):
                if out[r, c] < 0:
                    out[r, c] = 0
    return out


@_jit
def _dense_stack(x: np.ndarray, weights: np.ndarray, layers: np.ndarray, first: int, end: int) -> np.ndarray:
    for index in range(first, end):
        x = _dense(x, weights, layers[index])
    return x


@_jit
def _row_max_bias(values: np.ndarray, weights: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Column maxima of ``values`` ``(R, C)`` plus the layer's bias (ReLU if it says so): a layer's
    bias and ReLU commute with a max-pool over rows (both are monotonic per channel)."""
    out = values[0].copy()
    for r in range(1, values.shape[0]):
        for c in range(values.shape[1]):
            if values[r, c] > out[c]:
                out[c] = values[r, c]
    if row[3] >= 0:
        out += weights[row[3] : row[3] + row[2]]
    if row[4]:
        for c in range(out.shape[0]):
            if out[c] < 0:
                out[c] = 0
    return out


@_jit
def _cloud_features(
    cloud: np.ndarray, weights: np.ndarray, layers: np.ndarray, blocks: np.ndarray, neighbors: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One cloud's ``(encoder feature (E,), invariant context (H,), unit descriptors (N, D))``, the
    per-cloud part of :meth:`sb3_cher.perception.pointnet.InferenceRotationNet._features` (see
    :func:`network_pair_kernel` for ``layers`` and ``blocks``)."""
    count = cloud.shape[0]
    # Encoder: per-point layers, then the last (linear) layer max-pooled, its bias added once.
    encoder_end = blocks[0]
    hidden = _dense_stack(cloud.copy(), weights, layers, 0, encoder_end - 1)
    last = layers[encoder_end - 1]
    feature = _row_max_bias(np.dot(hidden, _layer_weight(weights, last)), weights, last)
    # Invariant descriptors: point-pair features of the k nearest neighbours, a PointNet over them.
    pair, point = point_pair_features_kernel(cloud.reshape(1, count, cloud.shape[1]), neighbors)
    k = pair.shape[2]
    local_end = blocks[1]
    x = _dense_stack(pair.reshape(count * k, 4), weights, layers, encoder_end, local_end - 1)
    last = layers[local_end - 1]
    rows = np.dot(x, _layer_weight(weights, last))  # (count * k, C): max over each point's k rows
    channels = rows.shape[1]
    joined = np.empty((count, channels + 2), dtype=np.float32)
    for i in range(count):
        joined[i, :channels] = _row_max_bias(rows[i * k : (i + 1) * k], weights, last)
        joined[i, channels] = point[0, i, 0]
        joined[i, channels + 1] = point[0, i, 1]
    point_end = blocks[2]
    hidden = _dense_stack(joined, weights, layers, local_end, point_end)
    context = hidden[0].copy()
    for r in range(1, count):
        for c in range(hidden.shape[1]):
            if hidden[r, c] > context[c]:
                context[c] = hidden[r, c]
    # [hidden, context] W^T + b = hidden W_h^T + (context W_c^T + b): the context term once per cloud.
    out_hidden, out_context = layers[point_end], layers[point_end + 1]
    shared = np.dot(context.reshape(1, context.shape[0]), _layer_weight(weights, out_context))[0]
    shared += weights[out_hidden[3] : out_hidden[3] + out_hidden[2]]
    x = np.dot(hidden, _layer_weight(weights, out_hidden))
    for r in range(count):
        for c in range(x.shape[1]):
            value = x[r, c] + shared[c]
            x[r, c] = value if value > 0 or not out_hidden[4] else 0
    descriptor = _dense_stack(x, weights, layers, point_end + 2, blocks[3])
    for r in range(count):
        norm2 = np.float32(0.0)
        for c in range(descriptor.shape[1]):
            norm2 += descriptor[r, c] * descriptor[r, c]
        inverse = np.float32(1.0) / np.sqrt(max(norm2, np.float32(1e-24)))
        for c in range(descriptor.shape[1]):
            descriptor[r, c] *= inverse
    return feature, context, descriptor


@_jit
def network_pair_kernel(
    cloud_a: np.ndarray, cloud_b: np.ndarray, weights: np.ndarray, layers: np.ndarray,
    blocks: np.ndarray, neighbors: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The inference twin's features of one pair in one compiled call (at batch 1 the twin's few dozen
    tensor operations cost more in dispatch than in arithmetic): ``(M_head (3, 3), descriptor products
    (N, M), point weight logits (N,))``, float32, as
    :meth:`sb3_cher.perception.pointnet.InferenceRotationNet._features` gives them for a batch of one.

    :param cloud_a: ``(N, 6)`` float32 centred cloud (points and unit normals); ``cloud_b`` ``(M, 6)``.
    :param weights: every folded layer's ``W^T`` and bias, flat float32.
    :param layers: ``(L, 5)`` int64 rows (:data:`LAYER_COLUMNS`) in this order: the encoder's layers, the
        descriptor's local layers, its point layers, its first output layer split into the
        ``hidden`` half (with the bias) and the ``context`` half (no bias), its remaining output
        layers, the latent MLP, the rotation head, and the point-weight layer (fan-out 1).
    :param blocks: ``(6,)`` int64, where each group ends in ``layers``: encoder, local, point, output
        (after the remaining output layers), latent, rotation head (the point-weight layer follows).
    :param neighbors: neighbours per point of the invariant features.
    """
    feature_a, context_a, descriptor_a = _cloud_features(cloud_a, weights, layers, blocks, neighbors)
    feature_b, context_b, descriptor_b = _cloud_features(cloud_b, weights, layers, blocks, neighbors)
    parts = np.concatenate((feature_a, feature_b, context_a, context_b))
    latent = _dense_stack(parts.reshape(1, parts.shape[0]), weights, layers, blocks[3], blocks[4])
    head = _dense_stack(latent, weights, layers, blocks[4], blocks[5]).reshape(3, 3)
    logits = _dense(descriptor_a, weights, layers[blocks[5]])[:, 0].copy()
    similarity = np.dot(descriptor_a, np.ascontiguousarray(descriptor_b.T))
    return head, similarity, logits
