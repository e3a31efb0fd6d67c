"""Free-space consistency of a relative pose between two views from one sensor.

A LiDAR return says more than "there is a surface here": the ray to it crossed empty space. Two views of
a turning object from one fixed sensor (the tracking setting, and the pose benchmark's partial views)
therefore constrain a hypothesis ``b ~ R a + t`` beyond how well the shared surface fits: once moved
into b's frame, a point of a whose surface faces the sensor must either lie on b's visible surface or
behind it (hidden). It may not lie where b's rays found nothing (outside b's silhouette), nor in front of
b's surface (b's rays passed through it); and the same holds for b moved into a's frame. This is the
visibility reasoning of space carving and of free-space checks in scan matching (for example
Kutulakos & Seitz, "A Theory of Shape by Space Carving", IJCV 2000; Huber & Hebert, "Fully automatic
registration of multiple 3D data sets", Image and Vision Computing 2003, which rejects matches by the
same test).

On two partial views that share little surface a fit score (the share of matched points) cannot tell the
truth: a wrong pose that slides the small shared part into a tighter fit nearly always exists
(``benchmarks/results/pose_refinement_ceiling.md``), and such poses usually put points where the sensor
saw empty space. :func:`free_space_violations` counts them.

The sensor is taken as far away along one direction (orthographic rays): the benchmark's sensor stands
4 bounding radii out, so the rays span +-14 deg, and the test's ``margin`` absorbs the rest. The
direction comes from the viewpoint if known, else from the normals, which a scan orients towards the
sensor (:func:`~sb3_cher.perception.preprocess.estimate_normals`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Depth (normalised units, RMS radii of the pair) by which a moved point must lie in front of the other
#: view's surface to count as seen through: ten times the benchmark's range noise.
FREE_SPACE_MARGIN = 0.1
#: A moved point counts as outside the other view's silhouette when its nearest return, across the rays,
#: lies farther than this many times the returns' median spacing.
SILHOUETTE_REACH = 2.0
#: Only points whose moved normal faces the sensor at least this much (cosine) are tested: a surface seen
#: edge-on may be missed by the rays without contradiction.
MIN_FACING_COSINE = 0.2
#: Without a viewpoint, the normals of both views must average to at least this length for the pair to
#: count as seen from one sensor (:func:`view_direction`). A guard against the obvious misuse, not a proof:
#: measured 0.64-0.98 on 400 of the pose benchmark's partial-view pairs (0-180 deg) and 0.44 on one 45-180 deg
#: pair of seed 4242; 0.01-0.21 on 150 full-surface pairs and 0.02-0.26 on 210 pairs of RPM-Net's cropped
#: protocol, but 0.50 on a crop of the mug (its outer wall cut by a plane). Neither the share of normals
#: facing the mean (77-100 % against up to 78 %) nor the share of points hidden behind others separated
#: them better. Pass the viewpoint where it is known.
MIN_MEAN_NORMAL = 0.35
#: Weight of the free-space violations against the fit (:func:`fit_and_free_space`): a pose scores its
#: fitness minus this times its violations. Chosen on the 45-180 deg pairs of seeds 4242 and 4243 of
#: ``benchmarks/pose_refinement_ceiling.py`` out of 0.25, 0.5, 1, 2 and 4: 4 picked a pose within 5 deg out
#: of 256 refined starts most often (26 / 31 % of the pairs, the fit alone 14.5 / 12 %).
FREE_SPACE_WEIGHT = 4.0


def view_direction(
    cloud_a: np.ndarray, cloud_b: np.ndarray, viewpoint: np.ndarray | None = None
) -> np.ndarray:
    """The unit direction ``(3,)`` from the pair towards the sensor.

    :param cloud_a: ``(N, 6)`` view a with normals oriented towards the sensor.
    :param cloud_b: ``(M, 6)`` view b, likewise, in the same orientation of axes as a (the frames may
        differ by a translation and a common scale, as the estimator's normalised pair does).
    :param viewpoint: the sensor position in a's frame, if known; the direction is then from a's
        centroid to it.
    :raises ValueError: if the normals do not point to a common side (:data:`MIN_MEAN_NORMAL`: clouds
        whose normals were not oriented towards one sensor, such as whole or cropped surfaces), or the
        viewpoint lies at a's centroid.
    """
    if viewpoint is not None:
        towards = np.asarray(viewpoint, dtype=np.float64).reshape(3) - cloud_a[:, :3].mean(axis=0)
    else:
        towards = np.concatenate([cloud_a[:, 3:6], cloud_b[:, 3:6]]).mean(axis=0)
        # Normals oriented to one sensor share a side, so their mean is long (MIN_MEAN_NORMAL).
        length = float(np.linalg.norm(towards))
        if length < MIN_MEAN_NORMAL:
            raise ValueError(
                f"the normals are not oriented towards one sensor (their mean has length {length:.2f}, "
                f"needs {MIN_MEAN_NORMAL}): free space needs views from one viewpoint"
            )
    norm = float(np.linalg.norm(towards))
    if not norm > 1e-9:
        raise ValueError("the viewpoint lies at the cloud's centroid")
    return towards / norm


def _image_basis(direction: np.ndarray) -> np.ndarray:
    """``(2, 3)`` orthonormal axes of the image plane perpendicular to ``direction``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(direction, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(direction, u)])


def _seen_through(
    moved: np.ndarray,
    moved_normals: np.ndarray,
    view: np.ndarray,
    direction: np.ndarray,
    margin: float,
    reach: float,
    min_facing: float,
) -> np.ndarray:
    """Share per candidate of ``moved`` points ``(K, N, 3)`` (normals ``(K, N, 3)``) facing the sensor
    that ``view`` ``(M, 3)`` should have returned: outside its silhouette or in front of its surface."""
    axes = _image_basis(direction)
    image = view @ axes.T
    depth = view @ direction  # larger: nearer the sensor
    tree = cKDTree(image)
    spacing = float(np.median(tree.query(image, k=2)[0][:, 1]))
    k, n = moved.shape[:2]
    flat = moved.reshape(-1, 3)
    neighbours = min(4, len(view))
    distance, index = tree.query(flat @ axes.T, k=neighbours)
    distance, index = distance.reshape(k * n, neighbours), index.reshape(k * n, neighbours)
    near = distance <= reach * spacing
    outside = ~near[:, 0]
    nearest_depth = np.where(near, depth[index], -np.inf).max(axis=1)
    in_front = ~outside & (flat @ direction > nearest_depth + margin)
    facing = moved_normals.reshape(-1, 3) @ direction > min_facing
    return (facing & (outside | in_front)).reshape(k, n).mean(axis=1)


def free_space_violations(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    direction: np.ndarray,
    margin: float = FREE_SPACE_MARGIN,
    reach: float = SILHOUETTE_REACH,
    min_facing: float = MIN_FACING_COSINE,
) -> np.ndarray:
    """For each hypothesis ``b ~ R_k a + t_k``, the share of points the sensor should have seen but did
    not, summed over both directions: a moved into b's frame against b, and b moved into a's against a.

    The truth scores near 0 (the benchmark's 45-180 deg pairs: median 0.016, from noise and the
    orthographic rays); on those pairs a score of ``fitness - 4 * violations`` picked a pose within 5 deg
    out of 256 refined starts about twice as often as the fitness alone
    (``benchmarks/results/pose_refinement_ceiling.md``).

    :param cloud_a: ``(N, 6)`` view a (points and unit normals), normalised as the estimator's pairs.
    :param cloud_b: ``(M, 6)`` view b.
    :param rotations: ``(K, 3, 3)`` hypotheses.
    :param translations: ``(K, 3)`` their translations.
    :param direction: ``(3,)`` unit direction towards the sensor (:func:`view_direction`).
    :return: ``(K,)`` violations in ``[0, 2]``.
    :raises ValueError: on mismatched shapes or non-finite values.
    """
    a, b = np.asarray(cloud_a, dtype=np.float64), np.asarray(cloud_b, dtype=np.float64)
    r, t = np.asarray(rotations, dtype=np.float64), np.asarray(translations, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 6 or b.shape[1] != 6 or min(len(a), len(b)) < 2:
        raise ValueError(f"need (N, 6) and (M, 6) clouds with at least 2 points, got {a.shape} and {b.shape}")
    if r.ndim != 3 or r.shape[1:] != (3, 3) or t.shape != (len(r), 3):
        raise ValueError(f"need (K, 3, 3) rotations and (K, 3) translations, got {r.shape} and {t.shape}")
    if d.shape != (3,) or not np.isclose(np.linalg.norm(d), 1.0, atol=1e-6):
        raise ValueError(f"direction must be a unit 3-vector, got {d}")
    for name, value in (("cloud_a", a), ("cloud_b", b), ("rotations", r), ("translations", t)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} contains NaN or inf")
    a_in_b = np.einsum("kij,nj->kni", r, a[:, :3]) + t[:, None, :]
    a_normals = np.einsum("kij,nj->kni", r, a[:, 3:6])
    # b moved into a's frame: R^T (b - t).
    b_in_a = np.einsum("kji,knj->kni", r, b[None, :, :3] - t[:, None, :])
    b_normals = np.einsum("kji,nj->kni", r, b[:, 3:6])
    return _seen_through(a_in_b, a_normals, b[:, :3], d, margin, reach, min_facing) + _seen_through(
        b_in_a, b_normals, a[:, :3], d, margin, reach, min_facing
    )


def fit_and_free_space(
    cloud_a: np.ndarray,
    cloud_b: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    fitness: np.ndarray,
    weight: float = FREE_SPACE_WEIGHT,
    viewpoint: np.ndarray | None = None,
) -> np.ndarray:
    """The score ``(K,)`` of poses ``b ~ R_k a + t_k`` by fit and free space, ``fitness - weight *``
    :func:`free_space_violations`, the sensor's direction from :func:`view_direction` (``viewpoint`` if
    given, else the normals); higher is better. What the hybrid's global search picks by.

    :param fitness: ``(K,)`` each pose's fit (the share of matched points, as the refinement scores it).
    :raises ValueError: as :func:`view_direction` when the pair is not two views from one sensor, and as
        :func:`free_space_violations` on bad shapes or values.
    """
    direction = view_direction(cloud_a, cloud_b, viewpoint)
    violations = free_space_violations(cloud_a, cloud_b, rotations, translations, direction)
    return np.asarray(fitness, dtype=np.float64) - weight * violations
