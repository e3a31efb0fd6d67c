"""A scanning LiDAR mounted on the servicer's free-floating base, ray-cast against the target only.

The sensor sits at a fixed pose on the robot's base, so it moves and turns with the base. Each scan casts
a fixed grid of rays (uniform in azimuth and elevation about the sensor's boresight, its ``+x`` axis; its
``+z`` axis is "up") and returns the first hit of every ray on the target: a self-occluded partial view,
with Gaussian noise on each measured range. Too few returns make the scan a :class:`ScanDropout`.

**Where the rays are cast.** The target's collision boxes live in a private PyBullet ``DIRECT`` client
that holds nothing else; its pose is copied in before each scan. Putting the boxes into the robot's
client instead would need collision filtering: ``rayTestBatch`` does honour ``collisionFilterMask``,
but its rays belong to PyBullet's default collision group (bit 1), the group of the robot's links
too, so a target its rays can hit is a target the arms collide with unless the robot's groups change
(measured with PyBullet 3.2.6: a box of group 2 is hit by rays of mask 2 only while its own mask has
bit 1). The private client makes contact impossible by construction, leaves the robot's world (and so
its trajectories) unchanged and keeps the arms from occluding the view (this sensor sees the target
only).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import pybullet
from scipy.spatial.transform import Rotation

from sb3_cher.envs.robots.dual_ur5 import BASE_SIDE
from sb3_cher.envs.sensors.raycast import cast_rays

#: The fewest points the perception module accepts in a cloud (``sb3_cher.perception.preprocess``).
DEFAULT_MIN_RETURNS = 16
#: Rays are culled against the target's boxes enlarged by this much (m): Bullet's boxes reach slightly
#: beyond their half extents at the edges (0.25 mm measured on a 1 m cube), so no ray it would hit is lost.
CULL_MARGIN = 1e-3


class ScanDropout(ValueError):
    """A scan returned too few points to be used (a real sensor failure the tracker must survive).

    :param message: what happened.
    :param num_returns: points the scan returned.
    :param min_returns: the fewest points a usable scan has.
    """

    def __init__(self, message: str, num_returns: int, min_returns: int) -> None:
        super().__init__(message)
        self.num_returns = int(num_returns)
        self.min_returns = int(min_returns)


def _finite_number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    if not math.isfinite(float(value)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def _finite_vector(value: Any, name: str, size: int) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be {size} numbers, got {value!r}") from error
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} values, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return tuple(float(v) for v in array)


def as_rotation_matrix(value: Any, name: str) -> np.ndarray:
    """A rotation given as a ``(3, 3)`` matrix or a unit quaternion ``(x, y, z, w)``, as a matrix."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape == (4,):
        norm = float(np.linalg.norm(array))
        if not (np.all(np.isfinite(array)) and abs(norm - 1.0) < 1e-3):
            raise ValueError(f"{name} must be a unit quaternion (x, y, z, w), got {array.tolist()}")
        x, y, z, w = array / norm
        # The standard unit-quaternion formula: scipy's Rotation costs a noticeable share of a scan.
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    if array.shape == (3, 3):
        if not (np.all(np.isfinite(array)) and np.abs(array @ array.T - np.eye(3)).max() <= 1e-3):
            raise ValueError(f"{name} must be a rotation matrix, got {array.tolist()}")
        if np.linalg.det(array) < 0:
            raise ValueError(f"{name} must be a proper rotation (det +1), got a reflection")
        return array
    raise ValueError(f"{name} must be a (3, 3) rotation matrix or a quaternion (4,), got shape {array.shape}")


def matrix_to_quaternion(rotation: np.ndarray) -> list[float]:
    """Unit quaternion ``[x, y, z, w]`` of a rotation matrix (Shepperd's method: the largest of the four
    squared components first, for accuracy); a few microseconds, where scipy's ``Rotation`` costs a
    noticeable share of a scan."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    diagonal = (m[0, 0], m[1, 1], m[2, 2])
    if trace >= max(diagonal):
        w = math.sqrt(max(1.0 + trace, 0.0)) / 2
        x, y, z = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)
    elif diagonal[0] >= diagonal[1] and diagonal[0] >= diagonal[2]:
        x = math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0)) / 2
        w, y, z = (m[2, 1] - m[1, 2]) / (4 * x), (m[0, 1] + m[1, 0]) / (4 * x), (m[0, 2] + m[2, 0]) / (4 * x)
    elif diagonal[1] >= diagonal[2]:
        y = math.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], 0.0)) / 2
        w, x, z = (m[0, 2] - m[2, 0]) / (4 * y), (m[0, 1] + m[1, 0]) / (4 * y), (m[1, 2] + m[2, 1]) / (4 * y)
    else:
        z = math.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], 0.0)) / 2
        w, x, y = (m[1, 0] - m[0, 1]) / (4 * z), (m[0, 2] + m[2, 0]) / (4 * z), (m[1, 2] + m[2, 1]) / (4 * z)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return [float(x / norm), float(y / norm), float(z / norm), float(w / norm)]


def look_at_rotation(direction: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation (sensor to parent frame) whose ``+x`` axis is ``direction`` and whose ``+z`` axis is as
    close to ``up`` as possible (``+y`` of the parent frame if ``direction`` is parallel to ``up``)."""
    forward = np.asarray(direction, dtype=np.float64)
    norm = float(np.linalg.norm(forward))
    if not (np.all(np.isfinite(forward)) and norm > 1e-9):
        raise ValueError(f"the direction to look at must be a non-zero vector, got {forward.tolist()}")
    forward = forward / norm
    up = np.asarray(up, dtype=np.float64)
    if abs(float(forward @ up)) > 1.0 - 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    z_axis = up - (up @ forward) * forward
    z_axis /= np.linalg.norm(z_axis)
    return np.stack([forward, np.cross(z_axis, forward), z_axis], axis=1)


@dataclass(frozen=True)
class LidarConfig:
    """The LiDAR's mount, field of view, ray grid and noise.

    :param mount_position: sensor origin in the robot's BASE frame (m); default: the centre of the base's
        front (``+x``) face, the side the arms reach to.
    :param mount_orientation: sensor-to-base rotation as a quaternion ``(x, y, z, w)``: the sensor looks
        along its ``+x`` axis, its ``+z`` axis is up. ``None`` aims the boresight at the point the sensor's
        owner gives (the tracking env: the satellite's nominal centre), with ``+z`` towards the base's
        ``+z``.
    :param horizontal_fov_deg: full horizontal (azimuth) field of view, in (0, 180) degrees.
    :param vertical_fov_deg: full vertical (elevation) field of view, in (0, 180) degrees.
    :param angular_resolution_deg: spacing of the ray grid in both directions (deg); ``None`` takes the
        finest uniform grid that fits in ``ray_budget``.
    :param ray_budget: the most rays per scan; with ``angular_resolution_deg`` set, the grid must fit in
        it (``None``: no limit).
    :param max_range: ray length (m): nothing farther is seen.
    :param min_range: the sensor's blind zone (m): a surface nearer than this returns nothing (the ray
        is lost, not passed through), as a real LiDAR cannot range what is directly in front of its
        window. 0 (default): an ideal sensor. The tracking satellite's antenna tip passes 3-5 cm from
        the sensor once a turn; ``docs/envs/space_robot_tracking.md`` measures what 0.1 m changes.
    :param range_noise_std: standard deviation (m) of the Gaussian noise on each measured range, along
        the ray.
    :param min_returns: a scan with fewer hits on the target is a :class:`ScanDropout`.
    """

    mount_position: tuple[float, float, float] = (BASE_SIDE / 2, 0.0, 0.0)
    mount_orientation: tuple[float, float, float, float] | None = None
    horizontal_fov_deg: float = 150.0
    vertical_fov_deg: float = 100.0
    angular_resolution_deg: float | None = None
    ray_budget: int | None = 800
    max_range: float = 3.0
    min_range: float = 0.0
    range_noise_std: float = 0.002
    min_returns: int = DEFAULT_MIN_RETURNS

    def __post_init__(self) -> None:
        set_field = object.__setattr__  # frozen: normalise the validated values in place
        set_field(self, "mount_position", _finite_vector(self.mount_position, "mount_position", 3))
        if self.mount_orientation is not None:
            quat = np.asarray(_finite_vector(self.mount_orientation, "mount_orientation", 4))
            norm = float(np.linalg.norm(quat))
            if norm < 1e-9:
                raise ValueError("mount_orientation must be a non-zero quaternion (x, y, z, w)")
            set_field(self, "mount_orientation", tuple(float(v) for v in quat / norm))
        for name in ("horizontal_fov_deg", "vertical_fov_deg"):
            value = _finite_number(getattr(self, name), name)
            if not 0 < value < 180:
                raise ValueError(f"{name} must be in (0, 180) degrees, got {value}")
            set_field(self, name, value)
        if self.angular_resolution_deg is not None:
            resolution = _finite_number(self.angular_resolution_deg, "angular_resolution_deg")
            if resolution <= 0:
                raise ValueError(f"angular_resolution_deg must be positive, got {resolution}")
            set_field(self, "angular_resolution_deg", resolution)
        elif self.ray_budget is None:
            raise ValueError("give angular_resolution_deg or ray_budget (both are None)")
        for name in ("ray_budget", "min_returns"):
            value = getattr(self, name)
            if value is None and name == "ray_budget":
                continue
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise TypeError(f"{name} must be an integer, got {value!r}")
            if value < 1:
                raise ValueError(f"{name} must be positive, got {value}")
            set_field(self, name, int(value))
        max_range = _finite_number(self.max_range, "max_range")
        if max_range <= 0:
            raise ValueError(f"max_range must be positive, got {max_range}")
        set_field(self, "max_range", max_range)
        min_range = _finite_number(self.min_range, "min_range")
        if not 0 <= min_range < max_range:
            raise ValueError(f"min_range must be in [0, max_range={max_range}), got {min_range}")
        set_field(self, "min_range", min_range)
        noise = _finite_number(self.range_noise_std, "range_noise_std")
        if noise < 0:
            raise ValueError(f"range_noise_std must be >= 0, got {noise}")
        set_field(self, "range_noise_std", noise)
        azimuths, elevations, _ = ray_grid(self)
        rays = len(azimuths) * len(elevations)
        if self.ray_budget is not None and rays > self.ray_budget:
            raise ValueError(
                f"angular_resolution_deg={self.angular_resolution_deg} gives {rays} rays, more than "
                f"ray_budget={self.ray_budget}"
            )
        if rays < self.min_returns:
            raise ValueError(
                f"the ray grid has {rays} rays, fewer than min_returns={self.min_returns}: every scan would "
                "be a dropout"
            )

    @classmethod
    def coerce(cls, value: LidarConfig | Mapping[str, Any] | None) -> LidarConfig:
        """A config from a config, a dict of its fields, or ``None`` (the defaults)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            known = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - known)
            if unknown:
                raise TypeError(f"unknown LidarConfig fields {unknown}; valid fields: {sorted(known)}")
            return cls(**dict(value))
        raise TypeError(f"lidar_config must be a LidarConfig, a dict or None, got {type(value).__name__}")

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (for reports)."""
        return asdict(self)


def ray_grid(config: LidarConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """Azimuths and elevations (deg, centred on the boresight) of the ray grid, and its spacing (deg).

    With a resolution, as many rays as fit in the field of view at that spacing. With a ray budget only,
    the finest grid that fits in the budget: no spacing gives more rays within it, and of the spacings
    that give this grid the largest is taken, one that divides a field of view evenly (so the grid
    reaches that field's edges).
    """
    horizontal, vertical = config.horizontal_fov_deg, config.vertical_fov_deg

    def counts(spacing: float) -> tuple[int, int]:
        # The epsilon keeps a spacing that divides the field exactly from losing its edge ray.
        columns = int(math.floor(horizontal / spacing + 1e-9)) + 1
        return columns, int(math.floor(vertical / spacing + 1e-9)) + 1

    if config.angular_resolution_deg is not None:
        spacing = config.angular_resolution_deg
    else:
        budget = config.ray_budget
        lowest = math.sqrt(horizontal * vertical / budget) / 2  # every grid within the budget is coarser
        candidates = sorted(
            {field / k for field in (horizontal, vertical) for k in range(1, int(field / lowest) + 2)}
            | {2 * max(horizontal, vertical)}  # one ray (the boresight) as the last resort
        )
        spacing = next(s for s in candidates if s >= lowest and counts(s)[0] * counts(s)[1] <= budget)
    n_azimuth, n_elevation = counts(spacing)
    azimuths = (np.arange(n_azimuth) - (n_azimuth - 1) / 2) * spacing
    elevations = (np.arange(n_elevation) - (n_elevation - 1) / 2) * spacing
    return azimuths, elevations, float(spacing)


@dataclass
class LidarReturns:
    """One scan's hits on the target (``H`` of ``num_rays`` rays), all in the world frame.

    :param points: ``(H, 3)`` measured points: the sensor origin plus the noisy range along each ray (m).
    :param normals: ``(H, 3)`` unit surface normals at the true hit points, as PyBullet reports them
        (they face the sensor; exact on a face, blended for a ray that grazes a box edge).
    :param ranges: ``(H,)`` measured ranges (m).
    :param ray_indices: ``(H,)`` index of each hit's ray in the grid (row-major: elevation, azimuth).
    :param sensor_position: ``(3,)`` sensor origin (m).
    :param sensor_rotation: ``(3, 3)`` sensor-to-world rotation.
    :param num_rays: rays cast.
    """

    points: np.ndarray
    normals: np.ndarray
    ranges: np.ndarray
    ray_indices: np.ndarray
    sensor_position: np.ndarray
    sensor_rotation: np.ndarray
    num_rays: int


class LidarSensor:
    """A LiDAR on the robot base that sees one target made of boxes.

    :param config: the sensor model (a :class:`LidarConfig`, a dict of its fields, or ``None``).
    :param boxes: ``(m, 6)`` the target's boxes ``[cx, cy, cz, hx, hy, hz]`` in its body frame (m), as
        :attr:`sb3_cher.tracking.SpinningObject.boxes`.
    :param aim_point: point in the BASE frame the boresight looks at when
        ``config.mount_orientation`` is ``None``.
    """

    def __init__(
        self,
        config: LidarConfig | Mapping[str, Any] | None,
        boxes: np.ndarray,
        aim_point: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.config = LidarConfig.coerce(config)
        boxes = np.asarray(boxes, dtype=np.float64)
        if boxes.ndim != 2 or boxes.shape[1] != 6 or len(boxes) == 0 or not np.all(np.isfinite(boxes)):
            raise ValueError(f"boxes must be a finite (m, 6) array with m >= 1, got shape {boxes.shape}")
        if np.any(boxes[:, 3:] <= 0):
            raise ValueError("box half sizes must be positive")
        self.mount_position = np.array(self.config.mount_position)
        if self.config.mount_orientation is not None:
            self.mount_rotation = Rotation.from_quat(self.config.mount_orientation).as_matrix()
        elif aim_point is None:
            raise ValueError("LidarConfig.mount_orientation is None: give aim_point (base frame) to aim at")
        else:
            aim = np.asarray(_finite_vector(aim_point, "aim_point", 3))
            self.mount_rotation = look_at_rotation(aim - self.mount_position)
        azimuths, elevations, spacing = ray_grid(self.config)
        self.azimuths_deg, self.elevations_deg, self.angular_resolution_deg = azimuths, elevations, spacing
        elevation, azimuth = np.meshgrid(np.deg2rad(elevations), np.deg2rad(azimuths), indexing="ij")
        #: ``(R, 3)`` unit ray directions in the sensor frame, row-major over (elevation, azimuth).
        self.ray_directions = np.stack(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)],
            axis=-1,
        ).reshape(-1, 3)
        self._box_centres = boxes[:, :3].copy()
        self._box_halves = boxes[:, 3:] + CULL_MARGIN
        self._client = pybullet.connect(pybullet.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, self._client)
        shape = pybullet.createCollisionShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] * len(boxes),
            halfExtents=boxes[:, 3:].tolist(),
            collisionFramePositions=boxes[:, :3].tolist(),
            physicsClientId=self._client,
        )
        self._body = pybullet.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=self._client
        )

    @property
    def num_rays(self) -> int:
        """Rays cast per scan."""
        return len(self.ray_directions)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(elevations, azimuths) of the ray grid."""
        return len(self.elevations_deg), len(self.azimuths_deg)

    def world_pose(
        self, base_position: np.ndarray, base_orientation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sensor origin (3,) and sensor-to-world rotation (3, 3) for a base pose.

        :param base_position: (3,) base position (m, world frame).
        :param base_orientation: base-to-world rotation: quaternion ``(x, y, z, w)`` or (3, 3) matrix.
        """
        base_rotation = as_rotation_matrix(base_orientation, "base_orientation")
        position = np.asarray(_finite_vector(base_position, "base_position", 3))
        return position + base_rotation @ self.mount_position, base_rotation @ self.mount_rotation

    def cast(
        self,
        base_position: np.ndarray,
        base_orientation: np.ndarray,
        target_position: np.ndarray,
        target_orientation: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> LidarReturns:
        """Cast every ray at the target in the given poses; never raises for a poor view.

        :param base_position: (3,) robot base position (m, world frame).
        :param base_orientation: robot base-to-world rotation, quaternion ``(x, y, z, w)`` or (3, 3).
        :param target_position: (3,) target body origin (m, world frame).
        :param target_orientation: target body-to-world rotation, quaternion or (3, 3).
        :param rng: random generator of the range noise (a fresh unseeded one if omitted).
        """
        origin, rotation = self.world_pose(base_position, base_orientation)
        target_rotation = as_rotation_matrix(target_orientation, "target_orientation")
        target = _finite_vector(target_position, "target_position", 3)
        pybullet.resetBasePositionAndOrientation(
            self._body, list(target), matrix_to_quaternion(target_rotation), physicsClientId=self._client
        )
        directions = self.ray_directions @ rotation.T
        # Cast only the rays that pass through some (slightly enlarged) box: the others cannot hit, and
        # PyBullet's cost is per ray, so this is the same scan at a fraction of the cost.
        candidates = np.flatnonzero(self._may_hit(origin, directions, target_rotation, np.asarray(target)))
        ends = origin + self.config.max_range * directions[candidates]
        hits = cast_rays(np.broadcast_to(origin, ends.shape), ends, self._client, self._body)
        # The blind zone: a hit nearer than min_range is lost, not replaced by what lies behind it.
        seen = hits.hit & (hits.fraction * self.config.max_range >= self.config.min_range)
        indices = candidates[seen]
        ranges = hits.fraction[seen] * self.config.max_range
        if self.config.range_noise_std > 0:
            rng = np.random.default_rng() if rng is None else rng
            ranges = np.maximum(ranges + rng.normal(scale=self.config.range_noise_std, size=len(ranges)), 0.0)
        return LidarReturns(
            points=origin + ranges[:, None] * directions[indices],
            normals=hits.normal[seen],
            ranges=ranges,
            ray_indices=indices,
            sensor_position=origin,
            sensor_rotation=rotation,
            num_rays=self.num_rays,
        )

    def _may_hit(
        self, origin: np.ndarray, directions: np.ndarray, rotation: np.ndarray, position: np.ndarray
    ) -> np.ndarray:
        """``(R,)`` bool: the ray meets at least one box, enlarged by ``CULL_MARGIN``, within ``max_range``
        (the slab test, in the target's body frame where the boxes are axis-aligned)."""
        start = (origin - position) @ rotation - self._box_centres[:, None, :]  # (m, 1, 3) per box
        heading = directions @ rotation  # (R, 3)
        # A ray parallel to a slab gets a huge finite parameter of the right sign instead of 0 / 0.
        inverse = 1.0 / np.where(heading == 0.0, 1e-12, heading)
        half = self._box_halves[:, None, :]
        near = (-half - start) * inverse  # (m, R, 3) ray parameters of the slab planes
        far = (half - start) * inverse
        low, high = np.minimum(near, far), np.maximum(near, far)
        # Three-way max / min written out: a reduction over an axis of length 3 costs more than this.
        entry = np.maximum(np.maximum(low[..., 0], low[..., 1]), low[..., 2])
        leave = np.minimum(np.minimum(high[..., 0], high[..., 1]), high[..., 2])
        meets = (leave >= np.maximum(entry, 0.0)) & (entry <= self.config.max_range)
        return np.any(meets, axis=0)

    def scan(
        self,
        base_position: np.ndarray,
        base_orientation: np.ndarray,
        target_position: np.ndarray,
        target_orientation: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """``(H, 3)`` world-frame points of one scan (arguments as :meth:`cast`).

        :raises ScanDropout: if fewer than ``config.min_returns`` rays hit the target.
        """
        returns = self.cast(base_position, base_orientation, target_position, target_orientation, rng)
        check_returns(len(returns.points), self.config.min_returns, returns.num_rays)
        return returns.points

    def close(self) -> None:
        """Disconnect the private ray-casting client (idempotent)."""
        self._finalizer()


def check_returns(num_returns: int, min_returns: int, num_rays: int) -> None:
    """Raise :class:`ScanDropout` if a scan's ``num_returns`` hits are fewer than ``min_returns``."""
    if num_returns < min_returns:
        raise ScanDropout(
            f"LiDAR dropout: {num_returns} points returned by {num_rays} rays, at least {min_returns} "
            "needed (is the target in the field of view and within range?)",
            num_returns,
            min_returns,
        )


def _disconnect(client: int) -> None:
    try:
        pybullet.disconnect(physicsClientId=client)
    except pybullet.error:  # already disconnected (e.g. at interpreter shutdown)
        pass
