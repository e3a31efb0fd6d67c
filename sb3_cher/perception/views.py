"""Partial, self-occluded views of a mesh as a LiDAR on the servicer returns them, fast enough to train on.

A LiDAR casts a grid of rays from one point and returns the first surface each ray meets: the cloud
covers only the side facing the sensor, and which side that is changes as the object turns. Training
pairs of such views cost one ray cast per return if made with a physics engine (PyBullet's
``rayTestBatch``: 2-4 ms per 1024-ray view of the training meshes, measured here), which is longer
than a training step of the network. :func:`render_view` makes the same kind of view from a dense
surface sample instead, with a depth buffer over the sensor's ray grid: every grid cell keeps the sample
nearest the sensor (the first surface along that ray), so hidden surfaces drop out as they would for the
rays, and each return lies on the surface at a jittered position inside its cell (0.3-0.5 ms per view).
Range noise moves each return along its ray. Normals are *estimated* from the returned points
(:func:`~sb3_cher.perception.preprocess.estimate_normals`, oriented towards the sensor), exactly as the
estimator does for a real scan, so training sees the normals inference will see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_cher.common.so3 import random_rotations
from sb3_cher.perception.objects import Mesh, ObjectSet
from sb3_cher.perception.preprocess import estimate_normals
from sb3_cher.perception.sampling import PairGenerator, RotationDistribution, normalize_pair, sample_surface


@dataclass
class ViewConfig:
    """A sensor looking at an object of unit RMS radius (normalised units).

    :param distance: sensor distance from the object's centre, in radii of its bounding sphere.
    :param grid: rays per side of the square ray grid spanning the object's bounding cone.
    :param surface_samples: dense surface samples the depth buffer is built from.
    :param min_returns: a view with fewer returns is redrawn from another direction.
    """

    distance: float = 4.0
    grid: int = 28
    surface_samples: int = 4000
    min_returns: int = 48

    def __post_init__(self) -> None:
        if not self.distance > 1.0:
            raise ValueError(f"distance must exceed the object's radius (1), got {self.distance}")
        if int(self.grid) != self.grid or self.grid < 4:
            raise ValueError(f"grid must be an integer >= 4, got {self.grid}")
        if int(self.surface_samples) != self.surface_samples or self.surface_samples < self.grid**2 // 4:
            raise ValueError(f"surface_samples must be an integer >= grid**2 / 4, got {self.surface_samples}")


def render_view(
    surface: np.ndarray,
    rotation: np.ndarray,
    direction: np.ndarray,
    config: ViewConfig,
    rng: np.random.Generator,
    range_noise: float = 0.0,
) -> np.ndarray:
    """The returns ``(H, 3)`` of a sensor at ``config.distance * direction`` looking at the centre, for
    the object's dense ``surface`` samples ``(S, 3|6)`` rotated by ``rotation``.

    The ray grid spans the cone that just contains the object's bounding sphere; each cell returns the
    sample nearest the sensor, moved along its ray by Gaussian ``range_noise`` (normalised units).
    """
    points = surface[:, :3] @ np.asarray(rotation).T
    radius = float(np.sqrt((points**2).sum(axis=1).max()))
    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    sensor = config.distance * radius * d
    # Back faces first: a surface facing away from the sensor is never a first hit. This leaves the
    # depth buffer only the occlusions between front faces (concave parts), where its cells are dense.
    front = np.einsum("ij,ij->i", surface[:, 3:6] @ np.asarray(rotation).T, sensor - points) > 0
    points = points[front]
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    rays = points - sensor
    depth = -(rays @ d)  # along the viewing axis (towards the object is -d)
    # Tangent-plane coordinates of each ray; the cone of the bounding sphere spans [-half, half].
    half = 1.0 / np.sqrt(config.distance**2 - 1.0)
    x, y = (rays @ u) / depth, (rays @ v) / depth
    cell_x = np.clip(((x / half + 1.0) * 0.5 * config.grid).astype(np.int64), 0, config.grid - 1)
    cell_y = np.clip(((y / half + 1.0) * 0.5 * config.grid).astype(np.int64), 0, config.grid - 1)
    cell = cell_x * config.grid + cell_y
    distance = np.linalg.norm(rays, axis=1)
    # One sort by cell, nearest first within a cell (distance / (max + 1) < 1 never crosses cells).
    order = np.argsort(cell + distance / (distance.max() + 1.0))
    first = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
    hits = points[first]
    if range_noise > 0:
        along = rays[first] / distance[first, None]
        hits = hits + along * rng.normal(scale=range_noise, size=(len(first), 1))
    return hits


def _thin(cloud: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points of ``cloud``: a random subset, or all of them plus random repeats if fewer."""
    n = len(cloud)
    if n >= count:
        return cloud[rng.choice(n, size=count, replace=False)]
    return cloud[np.concatenate([np.arange(n), rng.choice(n, size=count - n, replace=True)])]


def view_pair_returns(
    mesh: Mesh,
    relative_rotation: np.ndarray,
    rng: np.random.Generator,
    num_points: int = 128,
    noise_std: float = 0.01,
    config: ViewConfig | None = None,
    base_rotation: np.ndarray | None = None,
    surface: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The views of :func:`view_pair` before normalisation, in the object's frame (origin at the mesh
    origin, which the object turns about): ``(cloud_a, cloud_b, returns_b)``, the clouds thinned to
    ``num_points``, ``returns_b`` every return of view b; all ``(., 6)`` with normals estimated towards
    the sensor."""
    config = config or ViewConfig()
    if surface is None:
        surface = sample_surface(mesh, config.surface_samples, rng)
    base = random_rotations(1, rng)[0] if base_rotation is None else base_rotation
    for _ in range(8):
        direction = rng.normal(size=3)
        a = render_view(surface, base, direction, config, rng, noise_std)
        b = render_view(surface, relative_rotation @ base, direction, config, rng, noise_std)
        if min(len(a), len(b)) >= config.min_returns:
            break
    else:
        raise ValueError(f"{mesh.name}: fewer than {config.min_returns} returns from 8 view directions")
    # Where render_view put the sensor: config.distance bounding radii out along the view direction.
    radius = float(np.sqrt((surface[:, :3] ** 2).sum(axis=1).max()))
    sensor = config.distance * radius * direction / np.linalg.norm(direction)
    returns_b = estimate_normals(b, viewpoint=sensor)
    return (
        _thin(estimate_normals(a, viewpoint=sensor), num_points, rng),
        _thin(returns_b, num_points, rng),
        returns_b,
    )


def view_pair(
    mesh: Mesh,
    relative_rotation: np.ndarray,
    rng: np.random.Generator,
    num_points: int = 128,
    noise_std: float = 0.01,
    config: ViewConfig | None = None,
    base_rotation: np.ndarray | None = None,
    surface: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Two partial views of ``mesh`` from one fixed sensor: frame a at ``base_rotation`` (random if
    ``None``), frame b at ``relative_rotation @ base_rotation``, as a spinning object seen twice.

    Each view is rendered (:func:`render_view`), its normals estimated towards the sensor, thinned to
    ``num_points`` and the pair normalised (:func:`~sb3_cher.perception.sampling.normalize_pair`).
    Note that with partial views each cloud's centroid is that of its *visible* part, so ``b ~ R a``
    holds only up to a translation.

    :param noise_std: range noise, in RMS radii.
    :param surface: dense surface samples ``(S, 6)`` to render from (drawn from ``mesh`` if ``None``).
    :return: ``(cloud_a, cloud_b)``, each ``(num_points, 6)``.
    """
    a, b, _ = view_pair_returns(
        mesh, relative_rotation, rng, num_points, noise_std, config, base_rotation, surface
    )
    a, b, _ = normalize_pair(a, b, unit_normals=True)
    return a, b


class ViewPairGenerator(PairGenerator):
    """Random pairs of partial views of an :class:`ObjectSet` (the :class:`PairGenerator` of LiDAR views).

    :param objects: the object set (objects uniform over classes).
    :param rotations: the relative-rotation distribution.
    :param num_points: points per view.
    :param noise_std: range noise; a ``(low, high)`` tuple draws one level per pair uniformly.
    :param config: the sensor.
    :param seed: random seed.
    :param partial_fraction: share of pairs made of partial views; the others sample the whole surface
        (:func:`~sb3_cher.perception.sampling.sample_pair`, the paper's setting).
    """

    def __init__(
        self,
        objects: ObjectSet,
        rotations: RotationDistribution | None = None,
        num_points: int = 128,
        noise_std: float | tuple[float, float] = 0.01,
        config: ViewConfig | None = None,
        seed: int = 0,
        partial_fraction: float = 1.0,
    ) -> None:
        if not 0.0 <= partial_fraction <= 1.0:
            raise ValueError(f"partial_fraction must be in [0, 1], got {partial_fraction}")
        super().__init__(objects, rotations, num_points, noise_std, seed)
        self.partial_fraction = float(partial_fraction)
        self.config = config or ViewConfig()
        self._pools: dict[int, np.ndarray] = {}

    def _surface(self, class_id: int, mesh: Mesh) -> np.ndarray:
        """Fresh-looking dense samples of a fixed mesh without sampling it anew: a random window of a
        pool six times the size drawn once (sampling dominated the cost of a view). A procedural class
        draws a new mesh every time, so it is sampled directly."""
        if class_id >= len(self.objects.meshes):
            return sample_surface(mesh, self.config.surface_samples, self.rng)
        pool = self._pools.get(class_id)
        if pool is None:
            pool = self._pools[class_id] = sample_surface(mesh, 6 * self.config.surface_samples, self.rng)
        start = int(self.rng.integers(0, len(pool) - self.config.surface_samples + 1))
        return pool[start : start + self.config.surface_samples]

    def _pair(self, class_id: int, mesh: Mesh, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.rng.random() >= self.partial_fraction:
            return super()._pair(class_id, mesh, rotation)
        return view_pair(
            mesh,
            rotation,
            self.rng,
            self.num_points,
            self._noise(),
            self.config,
            surface=self._surface(class_id, mesh),
        )
