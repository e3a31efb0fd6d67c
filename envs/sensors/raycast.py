"""Batched PyBullet ray casting: the one place that calls ``rayTestBatch`` and unpacks its results.

Used by the servicer's LiDAR (:mod:`sb3_cher.envs.sensors.lidar`) and by the perception module's
partial views (:func:`sb3_cher.perception.sampling.render_partial_view`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

#: Rays per ``rayTestBatch`` call: PyBullet refuses larger batches.
MAX_RAYS_PER_BATCH = int(getattr(pybullet, "MAX_RAY_INTERSECTION_BATCH_SIZE", 16384))


@dataclass
class RayHits:
    """What each of ``R`` rays hit first.

    :param hit: ``(R,)`` bool, the ray's first hit is the body asked for.
    :param fraction: ``(R,)`` hit distance as a fraction of the ray's length (1.0 where nothing was hit).
    :param position: ``(R, 3)`` world-frame hit points (zeros where nothing was hit).
    :param normal: ``(R, 3)`` world-frame surface normals at the hits, as PyBullet reports them.
    """

    hit: np.ndarray
    fraction: np.ndarray
    position: np.ndarray
    normal: np.ndarray


def cast_rays(
    starts: np.ndarray, ends: np.ndarray, physics_client: int, body_id: int | None = None
) -> RayHits:
    """Cast rays from ``starts`` to ``ends`` (both ``(R, 3)``, world frame) in one PyBullet client.

    A ray counts as a hit only if the first body it meets is ``body_id`` (any body when ``None``), so an
    occluder in front of the body hides it as it would from a real sensor.

    :param starts: ``(R, 3)`` ray origins (m).
    :param ends: ``(R, 3)`` ray end points (m); a ray is tested over its length only.
    :param physics_client: the PyBullet client id whose bodies the rays are tested against.
    :param body_id: the body whose hits count, or ``None`` for any body.
    :return: the first hit of every ray.
    :raises ValueError: if ``starts`` and ``ends`` are not finite arrays of the same ``(R, 3)`` shape.
    """
    starts = np.asarray(starts, dtype=np.float64)
    ends = np.asarray(ends, dtype=np.float64)
    if starts.ndim != 2 or starts.shape[1] != 3 or starts.shape != ends.shape:
        raise ValueError(f"starts and ends must both have shape (R, 3), got {starts.shape} and {ends.shape}")
    if not (np.all(np.isfinite(starts)) and np.all(np.isfinite(ends))):
        raise ValueError("ray starts and ends must be finite")
    results = []
    for first in range(0, len(starts), MAX_RAYS_PER_BATCH):
        results.extend(
            pybullet.rayTestBatch(
                starts[first : first + MAX_RAYS_PER_BATCH].tolist(),
                ends[first : first + MAX_RAYS_PER_BATCH].tolist(),
                physicsClientId=physics_client,
            )
        )
    count = len(results)
    hit_body = np.fromiter((r[0] for r in results), dtype=np.int64, count=count)
    hit = hit_body >= 0 if body_id is None else hit_body == body_id
    fraction = np.ones(count)
    position = np.zeros((count, 3))
    normal = np.zeros((count, 3))
    rows = np.flatnonzero(hit)
    if len(rows):
        # Unpack only the hits: building arrays from PyBullet's tuples costs more than the ray test.
        values = np.array([(results[i][2], *results[i][3], *results[i][4]) for i in rows], dtype=np.float64)
        fraction[rows], position[rows], normal[rows] = values[:, 0], values[:, 1:4], values[:, 4:7]
    return RayHits(hit=hit, fraction=fraction, position=position, normal=normal)
