"""The free-floating dual-UR5 space robot: URDF loading, joint actuation, state reading, momentum."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sb3_cher.envs.core.pybullet_sim import PyBulletSim
from sb3_cher.urdf import urdf_path
from sb3_cher.urdf.generate_dual_ur5 import BASE_SIDE, JOINT_NAMES, TORQUE_LIMITS, VELOCITY_LIMITS

URDF_NAME = "dual_ur5_space_robot.urdf"
ARM_NAMES = ("left", "right")
#: Joint names of one UR5, joints 1-6 (as the URDF generator names them, prefixed by the arm name).
UR5_JOINTS = JOINT_NAMES
#: Joint speed limits (rad/s) and torque limits (N m) of one UR5, joints 1-6 (the authors' SpaceRobotEnv
#: MuJoCo model), as the URDF generator writes them into the model; ``BASE_SIDE`` (m, the cube's edge)
#: likewise comes from the generator, the one definition of the robot's physical parameters.
UR5_VELOCITY_LIMITS = np.array(VELOCITY_LIMITS)
UR5_TORQUE_LIMITS = np.array(TORQUE_LIMITS)
#: Nominal ("ready") configuration of each arm (rad): shoulder lifted away from the satellite,
#: elbow bent, wrist turned so the tool points forward (+x). Tool tips at (1.012, +-0.651, -0.029 / 0.189) m.
NOMINAL_ARM_CONFIGURATION = np.array([0.0, -0.8, 1.6, -0.8, np.pi / 2, 0.0])


class DualUR5SpaceRobot:
    """A 400 kg cube satellite (free-floating base, PyBullet link -1) carrying two UR5 arms.

    Joints are driven by PyBullet's implicit velocity motors (``VELOCITY_CONTROL``): each motor is a
    constraint that drives the joint to the commanded speed within one physics step, with the joint
    torque bounded by the UR5 torque limits (150 N m joints 1-3, 28 N m joints 4-6). This is the
    velocity-tracking controller of the paper's Eq. 6 in its stiff limit; being implicit, it is stable
    on the 0.19 kg wrist link at any physics rate, where an explicit torque PD at 240 Hz is not.

    All linear and angular damping of PyBullet (0.04 by default) is switched off on every link, so
    nothing but internal forces acts on the system and its momentum is conserved.

    :param sim: the simulator owning the PyBullet client.
    :param base_mass: mass of the cube base in kg (its inertia is scaled as a uniform cube).
    :param self_collision: let the arms collide with the base and with each other (physical contact).
    """

    def __init__(self, sim: PyBulletSim, base_mass: float = 400.0, self_collision: bool = True) -> None:
        if not np.isfinite(base_mass) or base_mass <= 0:
            raise ValueError(f"base_mass must be a positive number of kg, got {base_mass!r}")
        self.sim = sim
        self.base_mass = float(base_mass)
        self.robot_id = sim.load_urdf(urdf_path(URDF_NAME), self_collision=self_collision)
        self.num_links = sim.num_joints(self.robot_id)
        names = {}
        for j in range(self.num_links):
            info = sim.joint_info(self.robot_id, j)
            names[info[1].decode()] = j
            names[info[12].decode()] = j  # link name -> same index as its parent joint
        #: PyBullet joint indices, shape (2, 6): row 0 left arm, row 1 right arm.
        self.arm_joint_indices = np.array([[names[f"{arm}_{j}"] for j in UR5_JOINTS] for arm in ARM_NAMES])
        self.joint_indices = self.arm_joint_indices.reshape(-1)
        #: Tool-tip link indices (0.06 m beyond each flange), the end effectors of the task.
        self.ee_link_indices = np.array([names[f"{arm}_tool_tip"] for arm in ARM_NAMES])
        self.joint_velocity_limits = np.tile(UR5_VELOCITY_LIMITS, 2)
        self.joint_torque_limits = np.tile(UR5_TORQUE_LIMITS, 2)
        # plain lists for the per-step PyBullet calls (converting arrays every step costs time)
        self._joint_index_list = self.joint_indices.tolist()
        self._torque_limit_list = self.joint_torque_limits.tolist()
        self._ee_link_list = self.ee_link_indices.tolist()
        self.joint_lower_limits = np.array([sim.joint_info(self.robot_id, j)[8] for j in self.joint_indices])
        self.joint_upper_limits = np.array([sim.joint_info(self.robot_id, j)[9] for j in self.joint_indices])
        # Links rigidly attached to the satellite (mounting plates, arm base links) belong to the base.
        self.base_link_indices = {-1} | {
            names[f"{arm}_{part}"] for arm in ARM_NAMES for part in ("mounting_plate", "base_link")
        }
        self.arm_link_indices = [
            set(range(names[f"{arm}_shoulder_link"], names[f"{arm}_tool_tip"] + 1)) for arm in ARM_NAMES
        ]
        for link in range(-1, self.num_links):
            sim.change_dynamics(self.robot_id, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        self.set_base_mass(base_mass)
        self._link_masses = np.array([sim.dynamics_info(self.robot_id, j)[0] for j in range(self.num_links)])
        self._link_inertias = np.array(
            [sim.dynamics_info(self.robot_id, j)[2] for j in range(self.num_links)]
        )
        self._all_links = list(range(self.num_links))

    def set_base_mass(self, base_mass: float) -> None:
        """Change the base mass (kg), scaling its inertia as a uniform cube of the same edge."""
        if not np.isfinite(base_mass) or base_mass <= 0:
            raise ValueError(f"base_mass must be a positive number of kg, got {base_mass!r}")
        self.base_mass = float(base_mass)
        inertia = base_mass * BASE_SIDE**2 / 6.0
        self.sim.change_dynamics(
            self.robot_id, -1, mass=self.base_mass, localInertiaDiagonal=[inertia, inertia, inertia]
        )

    # ------------------------------------------------------------------ resets
    def reset_base(self) -> None:
        """Put the base at the world origin, axes aligned with the world, at rest."""
        self.sim.set_base_pose(self.robot_id, [0, 0, 0], [0, 0, 0, 1])
        self.sim.set_base_velocity(self.robot_id, [0, 0, 0], [0, 0, 0])

    def set_joint_angles(self, joint_angles: np.ndarray) -> None:
        """Reset the 12 joint angles (rad) with zero joint velocities (teleport, no dynamics).

        :param joint_angles: (12,) left arm joints 1-6 then right arm joints 1-6.
        """
        joint_angles = np.asarray(joint_angles, dtype=np.float64).reshape(-1)
        if joint_angles.shape != (12,) or not np.all(np.isfinite(joint_angles)):
            raise ValueError(f"joint_angles must be 12 finite values, got {joint_angles!r}")
        self.sim.set_joint_angles(self.robot_id, self._joint_index_list, joint_angles.tolist())

    def tip_positions_at(self, joint_angles: np.ndarray) -> tuple[np.ndarray, bool]:
        """Tool-tip positions (2, 3) and collision flag of a configuration on the nominal base pose.

        Teleports the robot (base to the origin, joints to ``joint_angles``): use it while resetting.

        :param joint_angles: (12,) joint angles in rad.
        """
        self.reset_base()
        self.set_joint_angles(joint_angles)
        self.sim.perform_collision_detection()
        return self.get_ee_positions(), self.in_collision()

    # ------------------------------------------------------------------ actuation
    def set_joint_velocity_targets(
        self, velocities: np.ndarray, control_dt: float, joint_angles: np.ndarray | None = None
    ) -> np.ndarray:
        """Command joint speeds (rad/s) to the velocity servos, for one control period.

        Commands are clipped to the speed limits and so that no joint passes its angle limit
        (+-pi) within ``control_dt``.

        :param velocities: (12,) desired joint speeds.
        :param control_dt: length of the control period in s.
        :param joint_angles: current joint angles (12,) if the caller has just read them (saves a query).
        :return: the commanded (clipped) speeds.
        """
        angles = self.get_joint_angles() if joint_angles is None else joint_angles
        if not np.isfinite(angles).all():
            # never hand a non-finite command to PyBullet (it would poison the whole simulation)
            angles = np.nan_to_num(angles, nan=0.0, posinf=np.pi, neginf=-np.pi)
        lower = np.maximum(-self.joint_velocity_limits, (self.joint_lower_limits - angles) / control_dt)
        upper = np.minimum(self.joint_velocity_limits, (self.joint_upper_limits - angles) / control_dt)
        velocities = np.minimum(np.maximum(velocities, lower), upper)
        self.sim.set_joint_velocity_targets(
            self.robot_id, self._joint_index_list, velocities.tolist(), self._torque_limit_list
        )
        return velocities

    # ------------------------------------------------------------------ state
    def get_joint_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint angles (rad), speeds (rad/s) and applied motor torques (N m), each (12,), in one call."""
        angles, speeds, _, torques = zip(*self.sim.joint_states(self.robot_id, self._joint_index_list))
        return np.array(angles), np.array(speeds), np.array(torques)

    def get_joint_angles(self) -> np.ndarray:
        """Joint angles (12,) in rad."""
        return self.get_joint_states()[0]

    def get_ee_positions(self) -> np.ndarray:
        """Tool-tip positions (2, 3) in the world frame (m)."""
        left, right = self.sim.link_states(self.robot_id, self._ee_link_list)
        return np.array((left[4], right[4]), dtype=np.float64)

    def get_base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Base centre position (3,) in m and orientation quaternion (x, y, z, w) (4,)."""
        position, orientation = self.sim.base_pose(self.robot_id)
        return np.array(position, dtype=np.float64), np.array(orientation, dtype=np.float64)

    def get_base_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Base linear (m/s) and angular (rad/s) velocity, each (3,), world frame."""
        linear, angular = self.sim.base_velocity(self.robot_id)
        return np.array(linear, dtype=np.float64), np.array(angular, dtype=np.float64)

    def get_collision_pairs(self) -> list[tuple[int, int]]:
        """Pairs of link indices in contact (penetration) after the last physics step or collision query.

        Parent-child pairs are excluded (they touch at their joint by construction).
        """
        contacts = self.sim.contact_points(self.robot_id, self.robot_id)
        return sorted({(min(c[3], c[4]), max(c[3], c[4])) for c in contacts if c[8] < 0.0})

    def in_collision(self) -> bool:
        """Whether an arm touches the base, the other arm, or a non-adjacent link of itself."""
        contacts = self.sim.contact_points(self.robot_id, self.robot_id)
        return any(c[8] < 0.0 for c in contacts)

    def momentum(self) -> tuple[np.ndarray, np.ndarray]:
        """Total linear momentum (kg m/s) and angular momentum about the world origin (kg m^2/s).

        Sums :math:`m_i v_i` and :math:`m_i r_i \\times v_i + R_i I_i R_i^T \\omega_i` over the base and
        every link, with centre-of-mass positions and velocities from PyBullet.
        """
        position, orientation = self.sim.base_pose(self.robot_id)
        linear, angular = self.sim.base_velocity(self.robot_id)
        base_inertia = np.array(self.sim.dynamics_info(self.robot_id, -1)[2])
        positions = [position]
        orientations = [orientation]
        velocities = [linear]
        omegas = [angular]
        states = self.sim.link_states(self.robot_id, self._all_links, velocities=True)
        for s in states:
            positions.append(s[0])
            orientations.append(s[1])
            velocities.append(s[6])
            omegas.append(s[7])
        masses = np.concatenate([[self.base_mass], self._link_masses])
        inertias = np.vstack([base_inertia, self._link_inertias])
        positions, velocities, omegas = map(np.asarray, (positions, velocities, omegas))
        linear_momentum = (masses[:, None] * velocities).sum(axis=0)
        angular_momentum = (masses[:, None] * np.cross(positions, velocities)).sum(axis=0)
        for rotation, inertia, omega in zip(Rotation.from_quat(orientations).as_matrix(), inertias, omegas):
            angular_momentum += rotation @ (inertia * (rotation.T @ omega))
        return linear_momentum, angular_momentum
