"""Ground-truth kinematics of a torque-free object spinning about a fixed axis, and its point clouds.

The object is a box (a failed satellite's bus, or the paper's cube) whose centre stays at rest and
which turns at a constant rate about a fixed axis through its centre. Target points are fixed in
the body, so each moves on a circle about the axis. This is the ground truth the tracking
environment and the prediction benchmark compare against.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sb3_cher.common.so3 import (
    exp_map,
    minimal_rotation,
    validate_points,
    validate_rotation,
    validate_vector,
)

#: Spin speeds of the paper's tracking experiment (Section 8, Fig. 5b), rad/s.
PAPER_SPIN_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5)
#: Radius of the target points' circles in the paper (m).
PAPER_TARGET_RADIUS = 0.15


@dataclass
class SpinningObject:
    """An object made of boxes spinning at ``spin_rate`` about ``axis`` through ``center``, with
    body-fixed target points.

    :param center: (3,) centre of the box and of the rotation (world frame, m).
    :param axis: (3,) spin axis (normalised here).
    :param spin_rate: spin rate (rad/s); negative turns the other way.
    :param boxes: (m, 6) boxes making up the object's shape, each ``[cx, cy, cz, hx, hy, hz]``: the
        box centre in the body frame relative to the rotation centre, and its half sizes (m). A
        single row of shape (6,) or half sizes of shape (3,) (one box at the centre) are accepted.
    :param target_offsets: (k, 3) target points in the body frame, relative to the centre (m).
    :param initial_orientation: (3, 3) body-to-world rotation at ``t = 0``.
    """

    center: np.ndarray
    axis: np.ndarray
    spin_rate: float
    boxes: np.ndarray
    target_offsets: np.ndarray
    initial_orientation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        self.center = validate_vector(self.center, "center").copy()
        axis = validate_vector(self.axis, "axis")
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise ValueError("axis must be a non-zero vector")
        self.axis = axis / norm
        if not np.isfinite(self.spin_rate):
            raise ValueError(f"spin_rate must be finite, got {self.spin_rate}")
        self.spin_rate = float(self.spin_rate)
        boxes = np.asarray(self.boxes, dtype=np.float64)
        if boxes.shape == (3,):
            boxes = np.concatenate([np.zeros(3), boxes])
        boxes = np.atleast_2d(boxes)
        if boxes.ndim != 2 or boxes.shape[1] != 6 or not np.all(np.isfinite(boxes)):
            raise ValueError(
                f"boxes must be a finite (m, 6) array of [centre, half sizes], got shape {boxes.shape}"
            )
        if np.any(boxes[:, 3:] <= 0):
            raise ValueError(f"box half sizes must be positive, got {boxes[:, 3:].tolist()}")
        self.boxes = boxes.copy()
        self.target_offsets = validate_points(self.target_offsets, "target_offsets").copy()
        self.initial_orientation = validate_rotation(self.initial_orientation, "initial_orientation")

    @classmethod
    def with_two_targets(
        cls,
        center: Sequence[float],
        axis: Sequence[float],
        spin_rate: float,
        radius: float = PAPER_TARGET_RADIUS,
        half_extents: Sequence[float] = (0.2, 0.15, 0.2),
        phases: tuple[float, float] = (0.0, 0.0),
        initial_angle: float = 0.0,
    ) -> SpinningObject:
        """A box whose body ``y`` axis is the spin axis, with one target on each ``y`` face.

        Target ``i`` sits on face ``(-1)^i y`` at distance ``radius`` from the axis, at angle
        ``phases[i]`` about it, so the two targets move on two parallel circles of radius ``radius``,
        one on each side of the object (one per arm of the dual-arm robot).

        :param initial_angle: rotation (rad) of the object about the axis at ``t = 0``.
        """
        half = validate_vector(half_extents, "half_extents")
        if not (0 < radius <= min(half[0], half[2]) + 1e-12):
            raise ValueError(
                f"radius must be in (0, {min(half[0], half[2])}] so the targets lie on the y faces, "
                f"got {radius}"
            )
        offsets = np.array(
            [[radius * np.cos(p), sign * half[1], radius * np.sin(p)] for p, sign in zip(phases, (1.0, -1.0))]
        )
        axis = validate_vector(axis, "axis")
        unit = axis / np.linalg.norm(axis)
        orientation = exp_map(unit * initial_angle) @ minimal_rotation(np.array([0.0, 1.0, 0.0]), unit)
        return cls(
            np.asarray(center), unit, spin_rate, np.concatenate([np.zeros(3), half]), offsets, orientation
        )

    @classmethod
    def satellite(
        cls,
        center: Sequence[float],
        axis: Sequence[float],
        spin_rate: float,
        target_axial_offset: float,
        radius: float = PAPER_TARGET_RADIUS,
        bus_half_size: float = 0.175,
        plate_half_size: float = 0.2,
        phases: tuple[float, float] = (0.0, 0.0),
        initial_angle: float = 0.0,
    ) -> SpinningObject:
        """A small failed satellite spinning about its body ``y`` axis, with a target on each end.

        The shape: a cubic bus of half size ``bus_half_size``, two booms along ``+-y`` ending in square
        grasp plates (half size ``plate_half_size``) whose outer faces are ``target_axial_offset``
        from the centre, and an antenna on the ``+x`` face that breaks the symmetries of the cube.
        Target ``i`` lies on the outer face of plate ``(-1)^i y`` at ``radius`` from the axis, so the
        two targets move on two circles of radius ``radius`` a distance ``2 target_axial_offset``
        apart, one facing each arm.
        """
        plate_thickness = 0.02
        if not (0 < radius <= plate_half_size):
            raise ValueError(f"radius must be in (0, plate_half_size={plate_half_size}], got {radius}")
        if target_axial_offset <= bus_half_size + 2 * plate_thickness:
            raise ValueError(
                "target_axial_offset must exceed the bus and plate "
                f"({bus_half_size + 2 * plate_thickness:.3f} m), got {target_axial_offset}"
            )
        boom_length = target_axial_offset - 2 * plate_thickness - bus_half_size
        boxes = [[0.0, 0.0, 0.0, bus_half_size, bus_half_size, bus_half_size]]
        for sign in (1.0, -1.0):
            boxes.append([0.0, sign * (bus_half_size + boom_length / 2), 0.0, 0.025, boom_length / 2, 0.025])
            boxes.append(
                [
                    0.0,
                    sign * (target_axial_offset - plate_thickness),
                    0.0,
                    plate_half_size,
                    plate_thickness,
                    plate_half_size,
                ]
            )
        boxes.append([bus_half_size + 0.1, 0.0, 0.6 * bus_half_size, 0.1, 0.03, 0.03])  # antenna
        offsets = np.array(
            [
                [radius * np.cos(p), sign * target_axial_offset, radius * np.sin(p)]
                for p, sign in zip(phases, (1.0, -1.0))
            ]
        )
        axis = validate_vector(axis, "axis")
        unit = axis / np.linalg.norm(axis)
        orientation = exp_map(unit * initial_angle) @ minimal_rotation(np.array([0.0, 1.0, 0.0]), unit)
        return cls(np.asarray(center), unit, spin_rate, np.array(boxes), offsets, orientation)

    # ------------------------------------------------------------- kinematics
    def orientation(self, t: float) -> np.ndarray:
        """Body-to-world rotation at time ``t`` (s): ``exp([n]_x omega t) R_0``."""
        return exp_map(self.axis * self.spin_rate * float(t)) @ self.initial_orientation

    def relative_rotation(self, t0: float, t1: float) -> np.ndarray:
        """World-frame rotation of the object from time ``t0`` to time ``t1``."""
        return exp_map(self.axis * self.spin_rate * (float(t1) - float(t0)))

    def target_positions(self, t: float) -> np.ndarray:
        """(k, 3) world positions of the target points at time ``t``."""
        return self.center + self.target_offsets @ self.orientation(t).T

    def target_velocities(self, t: float) -> np.ndarray:
        """(k, 3) world velocities of the target points at time ``t`` (m/s)."""
        omega = self.axis * self.spin_rate
        return np.cross(omega, self.target_positions(t) - self.center)

    @property
    def target_radii(self) -> np.ndarray:
        """Distance of each target point from the spin axis (m)."""
        offsets = self.target_offsets @ self.initial_orientation.T
        return np.linalg.norm(offsets - np.outer(offsets @ self.axis, self.axis), axis=1)

    @property
    def target_speeds(self) -> np.ndarray:
        """Speed of each target point (m/s): ``|omega| r``."""
        return abs(self.spin_rate) * self.target_radii

    # ------------------------------------------------------------ point cloud
    def sample_surface(
        self,
        t: float,
        num_points: int = 128,
        noise_std: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Points and outward normals sampled uniformly on the boxes' surfaces at time ``t``.

        Each call samples new surface points (a LiDAR never returns the same points twice).

        :param num_points: number of points.
        :param noise_std: standard deviation (m) of Gaussian noise added to the point coordinates
            (the normals stay exact, as in the paper's training data).
        :param rng: random generator (a fresh unseeded one if omitted).
        :return: (num_points, 6) array of ``[x, y, z, nx, ny, nz]`` in the world frame.
        """
        if num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {num_points}")
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be a non-negative number, got {noise_std}")
        rng = np.random.default_rng() if rng is None else rng
        # Area-weighted choice of a box face (faces of overlapping boxes are sampled too; the shapes
        # built here only touch, so almost no sampled point is hidden inside another box).
        half = self.boxes[:, 3:]
        face_areas = np.stack(
            [half[:, 1] * half[:, 2], half[:, 0] * half[:, 2], half[:, 0] * half[:, 1]], axis=1
        ).repeat(2, axis=1)  # (m, 6): +x, -x, +y, -y, +z, -z
        flat = rng.choice(face_areas.size, size=num_points, p=(face_areas / face_areas.sum()).reshape(-1))
        box, faces = np.divmod(flat, 6)
        body = rng.uniform(-1.0, 1.0, size=(num_points, 3)) * half[box]
        normals = np.zeros((num_points, 3))
        face_axis = faces // 2
        face_sign = np.where(faces % 2 == 0, 1.0, -1.0)
        rows = np.arange(num_points)
        body[rows, face_axis] = face_sign * half[box, face_axis]
        normals[rows, face_axis] = face_sign
        body += self.boxes[box, :3]
        rot = self.orientation(t)
        points = self.center + body @ rot.T
        if noise_std > 0:
            points = points + rng.normal(scale=noise_std, size=points.shape)
        return np.hstack([points, normals @ rot.T])
