"""Point clouds from meshes: surface sampling, two-frame pairs, normalisation, LiDAR-like partial views.

A *cloud* is an ``(N, 6)`` array of points and unit normals (or ``(N, 3)`` points only). A *pair* is two
clouds of the same object, the second rotated by a known relative rotation ``R``: ``b ~ R a`` about the
object centre. Each frame samples its own surface points, as a real LiDAR never returns the same points
twice; Gaussian noise perturbs the points (not the normals, as in the paper's reference code).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_cher.common.so3 import random_rotations, random_rotations_with_angle
from sb3_cher.perception.kernels import normalize_pair_kernel
from sb3_cher.perception.objects import Mesh, ObjectSet


def sample_surface(mesh: Mesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """Sample ``count`` points uniformly over the surface (area-weighted), with the face normals.

    :return: ``(count, 6)`` float64 array ``[x, y, z, nx, ny, nz]``.
    """
    if count <= 0:
        raise ValueError(f"count must be positive, got {count}")
    cumulative = mesh.cumulative_area
    faces = np.searchsorted(cumulative, rng.random(count) * cumulative[-1], side="right")
    faces = np.minimum(faces, len(cumulative) - 1)
    corners = mesh.corners[faces]
    # Uniform barycentric coordinates: reflect (u, v) outside the triangle back inside.
    u, v = rng.random(count), rng.random(count)
    outside = u + v > 1.0
    u[outside], v[outside] = 1.0 - u[outside], 1.0 - v[outside]
    points = (
        corners[:, 0]
        + u[:, None] * (corners[:, 1] - corners[:, 0])
        + v[:, None] * (corners[:, 2] - corners[:, 0])
    )
    return np.concatenate([points, mesh.face_normals[faces]], axis=1)


def transform_cloud(
    cloud: np.ndarray, rotation: np.ndarray, translation: np.ndarray | None = None
) -> np.ndarray:
    """Rotate points (and normals, when present) of an ``(N, 3|6)`` cloud, then translate the points."""
    out = np.array(cloud, dtype=np.float64, copy=True)
    out[:, :3] = out[:, :3] @ rotation.T
    if out.shape[1] == 6:
        out[:, 3:] = out[:, 3:] @ rotation.T
    if translation is not None:
        out[:, :3] += translation
    return out


def normalize_pair(
    cloud_a: np.ndarray, cloud_b: np.ndarray, unit_normals: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre each cloud on its own centroid and scale both by one factor, the RMS radius of the two.

    One common scale keeps the relative rotation unchanged (it is scale-free) while making clouds of
    different objects comparable, as the paper does before training. Normals (columns 3-5) are left as
    they are, or made unit length with ``unit_normals``. Compiled
    (:func:`sb3_cher.perception.kernels.normalize_pair_kernel`): one pass per cloud.

    :return: ``(normalised_a, normalised_b, scale)`` (float64 copies) where ``scale`` is the factor
        divided by.
    """
    a, b, scale = normalize_pair_kernel(
        np.ascontiguousarray(cloud_a, dtype=np.float64),
        np.ascontiguousarray(cloud_b, dtype=np.float64),
        unit_normals,
    )
    if scale <= 1e-12:
        raise ValueError("degenerate clouds: all points coincide")
    return a, b, scale


@dataclass
class RotationDistribution:
    """Mixture of relative-rotation magnitudes: with probability ``weights[i]`` the angle is uniform in
    ``[0, max_angles_deg[i]]`` degrees about a uniformly random axis; ``max_angle_deg = 180`` with
    ``uniform_so3=True`` draws from the Haar measure instead.

    The default puts half of the pairs in the tracking regime (a 0.5-2.5 rad/s spin sampled every
    0.05 s is 1.4-7.2 deg per frame) and still covers every magnitude.
    """

    weights: tuple[float, ...] = (0.5, 0.25, 0.25)
    max_angles_deg: tuple[float, ...] = (12.0, 60.0, 180.0)
    uniform_so3: bool = True

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.max_angles_deg) or not self.weights:
            raise ValueError("weights and max_angles_deg must be non-empty and of equal length")
        if min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"weights must be non-negative with a positive sum, got {self.weights}")
        if min(self.max_angles_deg) <= 0 or max(self.max_angles_deg) > 180:
            raise ValueError(f"max_angles_deg must lie in (0, 180], got {self.max_angles_deg}")

    def sample(self, count: int, rng: np.random.Generator, cap_rad: np.ndarray | None = None) -> np.ndarray:
        """Draw ``count`` rotations; ``cap_rad`` (per sample, radians, or NaN for none) caps the angle,
        e.g. below 45 deg for a cube whose larger rotations are ambiguous."""
        probabilities = np.asarray(self.weights, dtype=np.float64) / sum(self.weights)
        component = rng.choice(len(probabilities), size=count, p=probabilities)
        limits = np.deg2rad(np.asarray(self.max_angles_deg, dtype=np.float64))[component]
        if cap_rad is not None:
            cap = np.where(np.isnan(cap_rad), np.inf, cap_rad)
            limits = np.minimum(limits, cap)
        rotations = random_rotations_with_angle(rng.random(count) * limits, rng)
        if self.uniform_so3:
            haar = limits >= np.pi
            if np.any(haar):
                rotations[haar] = random_rotations(int(haar.sum()), rng)
        return rotations


def sample_pair(
    mesh: Mesh,
    relative_rotation: np.ndarray,
    rng: np.random.Generator,
    num_points: int = 128,
    noise_std: float = 0.01,
    base_rotation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Two normalised frames of ``mesh``: frame a at ``base_rotation`` (random if ``None``), frame b at
    ``relative_rotation @ base_rotation``; each frame samples its own points and its own noise.

    :param noise_std: standard deviation of the Gaussian point noise, in units of the object's RMS radius.
    :return: ``(cloud_a, cloud_b)`` each ``(num_points, 6)``, normalised with :func:`normalize_pair`.
    """
    base = random_rotations(1, rng)[0] if base_rotation is None else base_rotation
    a = transform_cloud(sample_surface(mesh, num_points, rng), base)
    b = transform_cloud(sample_surface(mesh, num_points, rng), relative_rotation @ base)
    if noise_std > 0:
        a[:, :3] += rng.normal(scale=noise_std, size=(num_points, 3))
        b[:, :3] += rng.normal(scale=noise_std, size=(num_points, 3))
    a, b, _ = normalize_pair(a, b)
    return a, b


@dataclass
class PairBatch:
    """Training pairs: clouds ``(B, N, 6)`` float32, rotations ``(B, 3, 3)``, class ids ``(B,)``."""

    cloud_a: np.ndarray
    cloud_b: np.ndarray
    rotation: np.ndarray
    class_id: np.ndarray


class PairGenerator:
    """Draws random pairs from an :class:`ObjectSet` on the fly (objects uniform over classes).

    :param objects: the object set.
    :param rotations: the relative-rotation distribution.
    :param num_points: points per frame.
    :param noise_std: point noise; a ``(low, high)`` tuple draws one level per pair uniformly.
    :param seed: random seed.
    """

    def __init__(
        self,
        objects: ObjectSet,
        rotations: RotationDistribution | None = None,
        num_points: int = 128,
        noise_std: float | tuple[float, float] = 0.01,
        seed: int = 0,
    ) -> None:
        self.objects = objects
        self.rotations = rotations or RotationDistribution()
        self.num_points = int(num_points)
        self.noise_std = noise_std
        self.rng = np.random.default_rng(seed)

    def _noise(self) -> float:
        if isinstance(self.noise_std, tuple | list):
            low, high = self.noise_std
            return float(self.rng.uniform(low, high))
        return float(self.noise_std)

    def _pair(self, class_id: int, mesh: Mesh, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One pair of ``mesh`` (of class ``class_id``) turned by ``rotation``: two full-surface frames."""
        return sample_pair(mesh, rotation, self.rng, self.num_points, self._noise())

    def sample(self, batch_size: int) -> PairBatch:
        class_ids = self.rng.integers(0, self.objects.num_classes, size=batch_size)
        meshes = [self.objects.mesh(int(c), self.rng) for c in class_ids]
        caps = np.array([np.nan if m.max_relative_angle is None else m.max_relative_angle for m in meshes])
        rotations = self.rotations.sample(batch_size, self.rng, cap_rad=caps)
        clouds_a = np.empty((batch_size, self.num_points, 6), dtype=np.float32)
        clouds_b = np.empty_like(clouds_a)
        for i, (class_id, mesh) in enumerate(zip(class_ids, meshes)):
            clouds_a[i], clouds_b[i] = self._pair(int(class_id), mesh, rotations[i])
        return PairBatch(clouds_a, clouds_b, rotations.astype(np.float32), class_ids.astype(np.int64))


def render_partial_view(
    mesh: Mesh,
    rotation: np.ndarray,
    sensor_position: np.ndarray,
    num_rays: int = 1024,
    rng: np.random.Generator | None = None,
    physics_client: int | None = None,
) -> np.ndarray:
    """Ray-cast a self-occluded view of ``mesh`` (rotated by ``rotation`` about its origin) from a sensor
    at ``sensor_position``, as a LiDAR would, with PyBullet's ``rayTestBatch``.

    Rays leave the sensor towards random points of the object's bounding sphere, so the returns cover
    only the surface the sensor can see. Points lie in the world frame, normals face the sensor. The ray
    test is :func:`sb3_cher.envs.sensors.cast_rays`, shared with the tracking env's LiDAR.

    :param num_rays: rays cast (hits are fewer: some rays miss).
    :param physics_client: an existing PyBullet client id to use; a private DIRECT client otherwise.
    :return: ``(H, 6)`` hits (points and normals), ``H <= num_rays``.
    :raises ValueError: if the sensor is inside the object's bounding sphere or no ray hits.
    """
    import pybullet as pb

    from sb3_cher.envs.sensors.raycast import cast_rays  # the ray test the servicer's LiDAR uses too

    rng = rng or np.random.default_rng()
    sensor = np.asarray(sensor_position, dtype=np.float64).reshape(3)
    vertices = mesh.vertices @ np.asarray(rotation, dtype=np.float64).T
    radius = float(np.linalg.norm(vertices, axis=1).max())
    distance = float(np.linalg.norm(sensor))
    if distance <= radius:
        raise ValueError(
            f"sensor at distance {distance:.3f} is inside the object's bounding sphere ({radius:.3f})"
        )
    own_client = physics_client is None
    client = pb.connect(pb.DIRECT) if own_client else physics_client
    try:
        shape = pb.createCollisionShape(
            pb.GEOM_MESH,
            vertices=vertices.tolist(),
            indices=mesh.triangles.reshape(-1).tolist(),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=client,
        )
        body = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=client)
        # Aim at random points of the bounding disc facing the sensor, then extend past the object.
        direction = -sensor / distance
        helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(direction, helper)
        u /= np.linalg.norm(u)
        v = np.cross(direction, u)
        r = radius * np.sqrt(rng.random(num_rays))
        phi = 2 * np.pi * rng.random(num_rays)
        aims = (r * np.cos(phi))[:, None] * u + (r * np.sin(phi))[:, None] * v
        ends = sensor + (aims - sensor) * ((distance + radius) / distance) * 1.01
        hits = cast_rays(np.broadcast_to(sensor, ends.shape), ends, client, body)
        pb.removeBody(body, physicsClientId=client)
    finally:
        if own_client:
            pb.disconnect(client)
    if not hits.hit.any():
        raise ValueError("no ray hit the object: check sensor_position")
    points = hits.position[hits.hit]
    normals = hits.normal[hits.hit]
    # Trimesh hit normals can point either way; a visible surface faces the sensor.
    flip = np.einsum("ij,ij->i", normals, sensor - points) < 0
    normals[flip] *= -1
    return np.concatenate([points, normals], axis=1)
