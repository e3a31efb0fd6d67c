"""A thin owner of one PyBullet physics client: zero gravity, fixed time step, TinyRenderer images."""

from __future__ import annotations

import atexit
import weakref

import numpy as np
import pybullet
from pybullet_utils import bullet_client

#: Sims still connected. PyBullet's ``BulletClient.__del__`` fails with a ``TypeError`` when it runs
#: during interpreter shutdown (after ``pybullet`` itself is torn down), so envs that were never
#: closed are disconnected before that.
_OPEN_SIMS: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_open_sims() -> None:
    for sim in list(_OPEN_SIMS):
        sim.close()


class PyBulletSim:
    """A headless (``DIRECT``) PyBullet world without gravity, stepped at a fixed rate.

    :param physics_hz: physics rate in Hz (one ``stepSimulation`` advances ``1 / physics_hz`` s).
    :param substeps: physics steps per :meth:`step` call (one control period).
    :param render_width: width in pixels of :meth:`render` images.
    :param render_height: height in pixels of :meth:`render` images.
    """

    def __init__(
        self, physics_hz: float = 240.0, substeps: int = 12, render_width: int = 480, render_height: int = 360
    ) -> None:
        if not np.isfinite(physics_hz) or physics_hz <= 0:
            raise ValueError(f"physics_hz must be a positive number, got {physics_hz!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        if render_width < 1 or render_height < 1:
            raise ValueError(f"render size must be positive, got {render_width}x{render_height}")
        self.physics_hz = float(physics_hz)
        self.substeps = int(substeps)
        self.render_width = int(render_width)
        self.render_height = int(render_height)
        self.bullet_client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        # the raw id for the per-step module-function calls (see the methods below)
        self._client_id = self.bullet_client._client
        self._cid = {"physicsClientId": self._client_id}
        _OPEN_SIMS.add(self)
        self.bullet_client.setGravity(0.0, 0.0, 0.0)
        self.bullet_client.setTimeStep(self.timestep)
        # Deterministic contact ordering so that identical seeds give identical trajectories.
        self.bullet_client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        #: markers painted over rendered images: body id -> (radius m, RGB uint8, position or None)
        self._markers: dict[int, tuple[float, np.ndarray, np.ndarray | None]] = {}

    @property
    def timestep(self) -> float:
        """Simulated seconds of one physics step."""
        return 1.0 / self.physics_hz

    @property
    def dt(self) -> float:
        """Simulated seconds of one :meth:`step` (one control period)."""
        return self.substeps / self.physics_hz

    def step(self) -> None:
        """Advance the physics by one control period (``substeps`` physics steps)."""
        client_id = self._client_id
        step_simulation = pybullet.stepSimulation
        for _ in range(self.substeps):
            step_simulation(physicsClientId=client_id)

    # ------------------------------------------------------------------ bodies and their set-up
    # The robot, the controllers and the tasks reach the engine through these methods only (as in
    # panda-gym). The per-step queries call PyBullet's module functions with the client id:
    # ``BulletClient.__getattr__`` builds a ``functools.partial`` on every call, which the per-step
    # path would pay a dozen times per step.

    def load_urdf(self, path: str, self_collision: bool, base_position=(0.0, 0.0, 0.0)) -> int:
        """Load a floating-base URDF with the file's inertias; return its body id.

        :param self_collision: let its links collide with each other (except parent-child pairs, which
            touch at every joint by construction).
        """
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        return self.bullet_client.loadURDF(
            path, basePosition=list(base_position), useFixedBase=False, flags=flags
        )

    def num_joints(self, body: int) -> int:
        """Number of joints (= links besides the base) of a body."""
        return self.bullet_client.getNumJoints(body)

    def joint_info(self, body: int, joint: int) -> tuple:
        """PyBullet's ``getJointInfo`` tuple (name at 1, type at 2, limits at 8-9, link name at 12)."""
        return self.bullet_client.getJointInfo(body, joint)

    def movable_joints(self, body: int) -> list[int]:
        """Indices of the joints that are not fixed, in PyBullet's degree-of-freedom order."""
        return [
            j for j in range(self.num_joints(body)) if self.joint_info(body, j)[2] != pybullet.JOINT_FIXED
        ]

    def change_dynamics(self, body: int, link: int, **parameters) -> None:
        """PyBullet's ``changeDynamics`` (``mass``, ``localInertiaDiagonal``, dampings, ...) of one link."""
        self.bullet_client.changeDynamics(body, link, **parameters)

    def dynamics_info(self, body: int, link: int) -> tuple:
        """PyBullet's ``getDynamicsInfo`` tuple of one link (mass at 0, local inertia diagonal at 2)."""
        return self.bullet_client.getDynamicsInfo(body, link)

    def create_visual_boxes(self, boxes: np.ndarray, colours: list[list[float]]) -> int:
        """A visual-only body (no collision shape, no mass) of boxes ``(k, 6)`` (centre, half extents)."""
        client = self.bullet_client
        visual = client.createVisualShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] * len(boxes),
            halfExtents=np.asarray(boxes)[:, 3:].tolist(),
            visualFramePositions=np.asarray(boxes)[:, :3].tolist(),
            rgbaColors=colours,
        )
        return client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=visual)

    # ------------------------------------------------------------------ teleports
    def set_base_pose(self, body: int, position, orientation) -> None:
        """Teleport a body's base to ``position`` (3,) and quaternion ``orientation`` (x, y, z, w)."""
        pybullet.resetBasePositionAndOrientation(body, list(position), list(orientation), **self._cid)

    def set_base_velocity(self, body: int, linear, angular) -> None:
        """Set a body's base linear (m/s) and angular (rad/s) velocity."""
        pybullet.resetBaseVelocity(body, list(linear), list(angular), **self._cid)

    def set_joint_angles(self, body: int, joints: list[int], angles: list[float]) -> None:
        """Teleport joints to ``angles`` (rad) with zero joint velocity."""
        for joint, angle in zip(joints, angles):
            pybullet.resetJointState(body, int(joint), float(angle), 0.0, **self._cid)

    def perform_collision_detection(self) -> None:
        """Update the contact points without stepping the physics (after a teleport)."""
        pybullet.performCollisionDetection(**self._cid)

    # ------------------------------------------------------------------ per-step actuation and state
    def set_joint_velocity_targets(
        self, body: int, joints: list[int], velocities: list[float], forces: list[float]
    ) -> None:
        """Velocity servos (``VELOCITY_CONTROL``) of ``joints`` to ``velocities`` with torques bounded by
        ``forces`` (plain lists: this runs every step)."""
        pybullet.setJointMotorControlArray(
            body, joints, pybullet.VELOCITY_CONTROL, targetVelocities=velocities, forces=forces, **self._cid
        )

    def joint_states(self, body: int, joints: list[int]) -> tuple:
        """PyBullet's ``getJointStates``: per joint (angle, speed, reaction forces, applied torque)."""
        return pybullet.getJointStates(body, joints, **self._cid)

    def link_states(self, body: int, links: list[int], velocities: bool = False) -> tuple:
        """PyBullet's ``getLinkStates`` with forward kinematics (centre of mass at 0-1, link frame at
        4-5, velocities at 6-7 with ``velocities=True``)."""
        return pybullet.getLinkStates(
            body, links, computeLinkVelocity=int(velocities), computeForwardKinematics=1, **self._cid
        )

    def base_pose(self, body: int) -> tuple:
        """A body's base position (3,) and orientation quaternion (x, y, z, w)."""
        return pybullet.getBasePositionAndOrientation(body, **self._cid)

    def base_velocity(self, body: int) -> tuple:
        """A body's base linear (m/s) and angular (rad/s) velocity, world frame."""
        return pybullet.getBaseVelocity(body, **self._cid)

    def contact_points(self, body_a: int, body_b: int) -> tuple:
        """Contact points between two bodies after the last step or collision detection (PyBullet's
        tuples: link indices at 3-4, distance at 8, negative when penetrating)."""
        return pybullet.getContactPoints(bodyA=body_a, bodyB=body_b, **self._cid)

    # ------------------------------------------------------------------ model queries (controllers)
    def closest_points(self, body_a: int, body_b: int, distance: float, link_a: int, link_b: int) -> tuple:
        """Closest points between two links closer than ``distance`` (point on A at 5, normal from B to
        A at 7, distance at 8)."""
        return pybullet.getClosestPoints(
            body_a, body_b, distance, linkIndexA=link_a, linkIndexB=link_b, **self._cid
        )

    def mass_matrix(self, body: int, positions: list[float]) -> np.ndarray:
        """The joint-space mass matrix at ``positions`` (base degrees of freedom first for a floating
        base)."""
        return np.asarray(pybullet.calculateMassMatrix(body, positions, **self._cid), dtype=np.float64)

    def jacobian(self, body: int, link: int, positions: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular Jacobians of a link's centre of mass at ``positions`` (zero velocities and
        accelerations)."""
        zeros = [0.0] * len(positions)
        linear, angular = pybullet.calculateJacobian(
            body, link, [0.0, 0.0, 0.0], positions, zeros, zeros, **self._cid
        )
        return np.asarray(linear, dtype=np.float64), np.asarray(angular, dtype=np.float64)

    def create_marker(self, radius: float, rgba: tuple[float, float, float, float]) -> int:
        """Create a visual-only sphere (no collision shape, no mass) and return its body id.

        :meth:`render` also paints each marker over the image as a flat disc of its colour with a dark
        rim, larger markers first: a sphere a few centimetres across is one or two pixels in a small
        image, is hidden by whatever lies between it and the camera (a grasp point on the far side of
        the satellite), and the renderer's shading changes its colour; the disc keeps it visible in
        the colour a legend names, and a smaller marker (a prediction) stays visible on a larger one.

        :param radius: sphere radius in m.
        :param rgba: colour.
        """
        client = self.bullet_client
        visual = client.createVisualShape(pybullet.GEOM_SPHERE, radius=radius, rgbaColor=rgba)
        body = client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=visual)
        rgb = np.clip(np.round(255 * np.asarray(rgba[:3], dtype=np.float64)), 0, 255).astype(np.uint8)
        self._markers[body] = (float(radius), rgb, None)
        return body

    def set_marker_position(self, body_id: int, position: np.ndarray) -> None:
        """Move a marker created by :meth:`create_marker`."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        self.set_base_pose(body_id, position.tolist(), [0, 0, 0, 1])
        radius, rgb, _ = self._markers[body_id]
        self._markers[body_id] = (radius, rgb, position)

    def _paint_markers(self, image: np.ndarray, view: list[float], projection: list[float]) -> None:
        """Paint the placed markers over ``image`` in place (see :meth:`create_marker`)."""
        height, width = image.shape[:2]
        # PyBullet's matrices are OpenGL's: 16 numbers in column-major order
        to_clip = np.asarray(projection).reshape(4, 4).T @ np.asarray(view).reshape(4, 4).T
        # focal length in pixels: the projection's [1, 1] entry is cot(fov / 2)
        focal = 0.5 * height * np.asarray(projection).reshape(4, 4).T[1, 1]
        placed = [m for m in self._markers.values() if m[2] is not None]
        if not placed:
            return
        # pixels of the largest marker at least, whatever the image size; the others in proportion
        min_radius = max(4.0, height / 30) / max(m[0] for m in placed)
        for radius, rgb, position in sorted(placed, key=lambda m: -m[0]):
            clip = to_clip @ np.append(position, 1.0)
            if clip[3] <= 1e-9:
                continue  # behind the camera
            u = (clip[0] / clip[3] + 1.0) * 0.5 * width
            v = (1.0 - clip[1] / clip[3]) * 0.5 * height
            r = max(min_radius * radius, radius * focal / clip[3])
            x0, x1 = max(0, int(u - r - 1)), min(width, int(u + r + 2))
            y0, y1 = max(0, int(v - r - 1)), min(height, int(v + r + 2))
            if x0 >= x1 or y0 >= y1:
                continue  # outside the image
            ys, xs = np.mgrid[y0:y1, x0:x1]
            d2 = (xs + 0.5 - u) ** 2 + (ys + 0.5 - v) ** 2
            window = image[y0:y1, x0:x1]
            window[d2 <= r * r] = (30, 30, 30)
            window[d2 <= (r - 1.0) ** 2] = rgb

    def render(
        self,
        target: tuple[float, float, float] = (0.7, 0.0, 0.0),
        distance: float = 2.6,
        yaw: float = 90.0,
        pitch: float = -35.0,
    ) -> np.ndarray:
        """Render an RGB image (``(height, width, 3)`` uint8) with the CPU TinyRenderer.

        :param target: point the camera looks at (world frame, m).
        :param distance: camera distance from the target in m.
        :param yaw: camera yaw in degrees (90: looking from +x, the side the arms reach to).
        :param pitch: camera pitch in degrees.
        """
        client = self.bullet_client
        view = client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(target),
            distance=distance,
            yaw=yaw,
            pitch=pitch,
            roll=0.0,
            upAxisIndex=2,
        )
        projection = client.computeProjectionMatrixFOV(
            fov=50.0, aspect=self.render_width / self.render_height, nearVal=0.05, farVal=20.0
        )
        _, _, rgba, _, _ = client.getCameraImage(
            self.render_width,
            self.render_height,
            viewMatrix=view,
            projectionMatrix=projection,
            renderer=pybullet.ER_TINY_RENDERER,
        )
        image = np.asarray(rgba, dtype=np.uint8).reshape(self.render_height, self.render_width, 4)
        image = np.ascontiguousarray(image[:, :, :3])
        self._paint_markers(image, view, projection)
        return image

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        client = getattr(self, "bullet_client", None)
        if client is not None:
            try:
                client.disconnect()
            except pybullet.error:
                pass  # already disconnected
            self.bullet_client = None
