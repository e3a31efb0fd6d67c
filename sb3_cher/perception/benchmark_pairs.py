"""Test pairs with their ground truth for the pose benchmark (``benchmarks/pose_estimation.py``).

The estimators only ever see the clouds; what is here besides them is what *scoring* needs and an
estimator must not get: the true translation between two partial views (each view is centred on the
centroid of its own visible part, so ``b ~ R a + t`` with ``t != 0``), the overlap of the two views under
the true alignment, and the protocol of RPM-Net's partial, noisy ModelNet40 experiment applied to this
package's meshes:

- :func:`view_pair_with_truth` -- :func:`sb3_cher.perception.views.view_pair` step by step (the same
  random draws in the same order, so the same clouds for the same generator state; a test checks
  this), keeping the view's every return and the normalisation it undid;
- :func:`view_overlap` -- the share of cloud a's points on cloud b's visible surface after the true
  alignment (why large rotations between partial views are hard: little of a is in b);
- :func:`rpm_net_pair` -- the partial-visibility protocol of Yew & Lee, "RPM-Net: Robust Point Matching
  using Learned Features", CVPR 2020, as their code (github.com/yewzijian/RPMNet,
  ``src/data_loader/transforms.py``) implements it: one surface sample copied to both frames, each
  cropped independently to the 70 % of its points on one side of a random plane, a rotation of at most
  45 deg and a translation of at most 0.5 per axis, clipped Gaussian noise;
- :func:`rotations_in_bin` and :func:`error_summary` -- the magnitude bins and their statistics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sb3_cher.common.so3 import random_rotations, random_rotations_with_angle, rotation_angle
from sb3_cher.perception.objects import Mesh
from sb3_cher.perception.sampling import normalize_pair, sample_surface, transform_cloud
from sb3_cher.perception.views import ViewConfig, view_pair_returns


def rotations_in_bin(low_deg: float, high_deg: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` rotations ``(count, 3, 3)`` with angle in ``[low_deg, high_deg)`` degrees.

    A bin reaching 180 deg draws uniformly over SO(3) restricted to the bin (rejection), so the largest
    bin has the angle distribution of a uniformly random relative rotation; narrower bins draw a uniform
    angle about a uniform axis.

    :raises ValueError: unless ``0 <= low_deg < high_deg <= 180`` and ``count >= 1``.
    """
    if not 0.0 <= low_deg < high_deg <= 180.0:
        raise ValueError(f"need 0 <= low_deg < high_deg <= 180, got [{low_deg}, {high_deg})")
    if int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count}")
    if high_deg >= 180.0:
        out: list[np.ndarray] = []
        while len(out) < count:
            candidates = random_rotations(4 * count, rng)
            keep = np.rad2deg(rotation_angle(candidates)) >= low_deg
            out.extend(candidates[keep])
        return np.array(out[:count])
    angles = np.deg2rad(rng.uniform(low_deg, high_deg, size=count))
    return random_rotations_with_angle(angles, rng)


def error_summary(errors_deg: np.ndarray) -> dict[str, float]:
    """Statistics of angular errors (degrees): median, 90th percentile, mean and the shares within 5 and
    10 deg. Errors on large rotations are bimodal (the right basin or a near-symmetric flip), so the
    shares of pairs solved say more than a mean there; the mean is reported because published results
    (RPM-Net's tables) are means.

    :raises ValueError: on an empty or non-finite array.
    """
    errors = np.asarray(errors_deg, dtype=np.float64).reshape(-1)
    if errors.size == 0:
        raise ValueError("no errors to summarise")
    if not np.all(np.isfinite(errors)):
        raise ValueError("errors contain NaN or inf")
    return {
        "median_deg": float(np.median(errors)),
        "p90_deg": float(np.percentile(errors, 90)),
        "mean_deg": float(np.mean(errors)),
        "within_5deg": float(np.mean(errors < 5.0)),
        "within_10deg": float(np.mean(errors < 10.0)),
    }


@dataclass
class ViewPairTruth:
    """Two partial views and what only the benchmark may know about them.

    :param cloud_a: ``(N, 6)`` view a, normalised, exactly as :func:`~sb3_cher.perception.views.view_pair`
        returns it.
    :param cloud_b: ``(N, 6)`` view b, likewise.
    :param rotation: ``(3, 3)`` the true relative rotation.
    :param translation: ``(3,)`` the true translation in the normalised frame: ``b ~ R a + t``.
    :param returns_b: ``(H, 6)`` every return of view b (before thinning to ``N``), with its estimated
        normal, in b's normalised frame: the visible surface of b.
    :param scale: the normalisation's common RMS radius (the units the noise is given in are the
        mesh's, the pair's normalised units are this).
    """

    cloud_a: np.ndarray
    cloud_b: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    returns_b: np.ndarray
    scale: float


def _thin(cloud: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """The thinning of :func:`~sb3_cher.perception.views.view_pair` (same draws): a random subset of
    ``count`` points, or all of them plus random repeats if fewer."""
    n = len(cloud)
    if n >= count:
        return cloud[rng.choice(n, size=count, replace=False)]
    return cloud[np.concatenate([np.arange(n), rng.choice(n, size=count - n, replace=True)])]


def view_pair_with_truth(
    mesh: Mesh,
    relative_rotation: np.ndarray,
    rng: np.random.Generator,
    num_points: int = 128,
    noise_std: float = 0.01,
    config: ViewConfig | None = None,
) -> ViewPairTruth:
    """:func:`~sb3_cher.perception.views.view_pair` (random base pose, one sensor direction for both
    frames, range noise ``noise_std``) returning the ground truth with the clouds.

    The object turns about its own origin, so in the sensor's frame ``b_world = R a_world`` point for
    point; normalisation subtracts each view's own centroid ``c`` and divides by ``scale``, hence
    ``t = (R c_a - c_b) / scale`` in the normalised frame.

    :raises ValueError: if no view direction out of 8 gives ``config.min_returns`` returns.
    """
    config = config or ViewConfig()
    rotation = np.asarray(relative_rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"relative_rotation must be (3, 3), got shape {rotation.shape}")
    a, b, returns_b = view_pair_returns(mesh, rotation, rng, num_points, noise_std, config)
    centroid_a, centroid_b = a[:, :3].mean(axis=0), b[:, :3].mean(axis=0)
    cloud_a, cloud_b, scale = normalize_pair(a, b, unit_normals=True)
    surface_b = returns_b.copy()
    surface_b[:, :3] = (surface_b[:, :3] - centroid_b) / scale
    surface_b[:, 3:] /= np.linalg.norm(surface_b[:, 3:], axis=1, keepdims=True)
    translation = (rotation @ centroid_a - centroid_b) / scale
    return ViewPairTruth(cloud_a, cloud_b, rotation, translation, surface_b, float(scale))


def view_overlap(
    cloud_a: np.ndarray,
    returns_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    threshold: float = 0.05,
    reach: float = 1.5,
    min_normal_cosine: float = 0.5,
) -> float:
    """Share of cloud a's points lying on b's visible surface after the true alignment ``R a + t``.

    A moved point lies on the surface if it is within ``threshold`` (normalised units, RMS radii) of the
    tangent plane of its nearest return of b, that return is within ``reach`` times the returns' median
    spacing (nearest-neighbour distance), and the two normals agree (cosine at least
    ``min_normal_cosine``). A sensor's returns are a grid of samples some 0.1 radii apart, so the
    distance to the nearest *return* would call most of a shared surface disjoint; the reach keeps points
    beyond the edge of b's view from counting, and the normals keep the hidden face of a thin wall (a
    mug's, a solar panel's), a few hundredths from the visible one, from counting as seen.

    :param cloud_a: ``(N, 6)`` cloud a with unit normals (facing the sensor, as views have them).
    :param returns_b: ``(H, 6)`` b's returns with unit normals (:attr:`ViewPairTruth.returns_b`).
    :raises ValueError: on bad shapes or non-positive ``threshold`` / ``reach``.
    """
    a = np.asarray(cloud_a, dtype=np.float64)
    b = np.asarray(returns_b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 6 or len(a) == 0:
        raise ValueError(f"cloud_a must have shape (N, 6), got {a.shape}")
    if b.ndim != 2 or b.shape[1] != 6 or len(b) < 2:
        raise ValueError(f"returns_b must have shape (H, 6) with H >= 2, got {b.shape}")
    if not threshold > 0 or not reach > 0:
        raise ValueError(f"threshold and reach must be positive, got {threshold} and {reach}")
    rotation = np.asarray(rotation, dtype=np.float64)
    moved = a[:, :3] @ rotation.T + np.asarray(translation, dtype=np.float64)
    tree = cKDTree(b[:, :3])
    spacing = float(np.median(tree.query(b[:, :3], k=2)[0][:, 1]))
    distance, nearest = tree.query(moved)
    off_plane = np.abs(np.einsum("ij,ij->i", moved - b[nearest, :3], b[nearest, 3:]))
    cosine = np.einsum("ij,ij->i", a[:, 3:] @ rotation.T, b[nearest, 3:])
    on_surface = (off_plane <= threshold) & (distance <= reach * spacing) & (cosine >= min_normal_cosine)
    return float(np.mean(on_surface))


def crop_half_space(cloud: np.ndarray, keep: float, rng: np.random.Generator) -> np.ndarray:
    """The points of ``cloud`` on the far side of a random plane through a quantile: the ``keep`` share
    of points with the largest offset along a uniformly random direction, as RPM-Net's ``RandomCrop``.

    :raises ValueError: unless ``0 < keep <= 1``.
    """
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    height = (cloud[:, :3] - cloud[:, :3].mean(axis=0)) @ direction
    return cloud[height > np.percentile(height, 100.0 * (1.0 - keep))] if keep < 1.0 else cloud.copy()


ROTATION_SAMPLING = ("axis_angle", "euler")


@dataclass
class RPMNetProtocol:
    """Settings of RPM-Net's partial, noisy ModelNet40 experiment, in this package's units (object RMS
    radius 1; ModelNet40's shapes are scaled to the unit sphere instead, so our noise and translations
    are, relative to the object's extent, at least as large).

    :param surface_points: surface points sampled per object (the ModelNet40 files RPM-Net reads hold
        2048 per shape).
    :param num_points: points kept per frame after cropping (RPM-Net: ``ceil(0.7 * 1024) = 717``).
    :param keep: share of points each crop keeps.
    :param max_angle_deg: rotation bound.
    :param rotation: ``"axis_angle"``: one angle uniform in ``[0, max_angle_deg]`` about a uniformly
        random axis; ``"euler"``: RPM-Net's own ``RandomTransformSE3_euler``, ``Rx Ry Rz`` with each
        angle uniform in ``[0, max_angle_deg]`` (up to about 75 deg in all).
    :param max_translation: translation uniform in ``[-max, max]`` per axis.
    :param noise_std: Gaussian noise of each coordinate, clipped at ``noise_clip``.
    """

    surface_points: int = 2048
    num_points: int = 717
    keep: float = 0.7
    max_angle_deg: float = 45.0
    rotation: str = "axis_angle"
    max_translation: float = 0.5
    noise_std: float = 0.01
    noise_clip: float = 0.05

    def __post_init__(self) -> None:
        if int(self.surface_points) != self.surface_points or self.surface_points < 32:
            raise ValueError(f"surface_points must be an integer >= 32, got {self.surface_points}")
        if not 0.0 < self.keep <= 1.0:
            raise ValueError(f"keep must be in (0, 1], got {self.keep}")
        # What a crop keeps at least (all points without a crop).
        kept = self.surface_points if self.keep == 1.0 else int(self.keep * self.surface_points) - 1
        if int(self.num_points) != self.num_points or not 16 <= self.num_points <= kept:
            raise ValueError(
                f"num_points must be an integer in [16, {kept}] (what a crop keeps), got {self.num_points}"
            )
        if not 0.0 < self.max_angle_deg <= 180.0:
            raise ValueError(f"max_angle_deg must be in (0, 180], got {self.max_angle_deg}")
        if self.rotation not in ROTATION_SAMPLING:
            raise ValueError(f"rotation must be one of {ROTATION_SAMPLING}, got {self.rotation!r}")
        if self.max_translation < 0 or self.noise_std < 0 or self.noise_clip < 0:
            raise ValueError("max_translation, noise_std and noise_clip must be non-negative")

    def to_dict(self) -> dict[str, float | int | str]:
        return dict(vars(self))

    def sample_rotation(self, rng: np.random.Generator) -> np.ndarray:
        """One rotation ``(3, 3)`` of this protocol."""
        if self.rotation == "axis_angle":
            angle = np.deg2rad(rng.uniform(0.0, self.max_angle_deg, size=1))
            return random_rotations_with_angle(angle, rng)[0]
        x, y, z = np.deg2rad(rng.uniform(0.0, self.max_angle_deg, size=3))
        rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(x), -np.sin(x)], [0.0, np.sin(x), np.cos(x)]])
        ry = np.array([[np.cos(y), 0.0, np.sin(y)], [0.0, 1.0, 0.0], [-np.sin(y), 0.0, np.cos(y)]])
        rz = np.array([[np.cos(z), -np.sin(z), 0.0], [np.sin(z), np.cos(z), 0.0], [0.0, 0.0, 1.0]])
        return rx @ ry @ rz


def rpm_net_pair(
    mesh: Mesh, rng: np.random.Generator, protocol: RPMNetProtocol | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pair of RPM-Net's partial protocol: ``(cloud_a (n, 6), cloud_b (n, 6), rotation (3, 3))``
    with ``b ~ R a + t`` where the two crops overlap.

    The steps of RPM-Net's test transforms (``SplitSourceRef``, ``RandomCrop``, ``RandomTransformSE3``,
    ``Resampler``, ``RandomJitter``): one surface sample with its face normals is copied to both frames,
    each copy is cropped by its own random plane (:func:`crop_half_space`), frame b is rotated and
    translated, each frame keeps a random ``num_points`` of its crop, and both get their own clipped
    noise on the points (not the normals).
    """
    protocol = protocol or RPMNetProtocol()
    surface = sample_surface(mesh, protocol.surface_points, rng)
    a = crop_half_space(surface, protocol.keep, rng)
    b = crop_half_space(surface, protocol.keep, rng)
    rotation = protocol.sample_rotation(rng)
    translation = rng.uniform(-protocol.max_translation, protocol.max_translation, size=3)
    b = transform_cloud(b, rotation, translation)
    clouds = []
    for cloud in (a, b):
        cloud = cloud[rng.choice(len(cloud), size=protocol.num_points, replace=False)]
        noise = rng.normal(scale=protocol.noise_std, size=(len(cloud), 3))
        cloud[:, :3] += np.clip(noise, -protocol.noise_clip, protocol.noise_clip)
        clouds.append(cloud)
    return clouds[0], clouds[1], rotation
