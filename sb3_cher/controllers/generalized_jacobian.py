"""Generalized Jacobian of the free-floating dual-arm robot (the paper's Eq. 4), from PyBullet.

For a free-floating robot with no external forces, the total linear and angular momentum is
conserved. Writing the base twist :math:`\\dot x_b` and the joint speeds :math:`\\dot q`,

.. math::

    \\begin{bmatrix} \\mathcal{L} \\\\ \\mathcal{P} \\end{bmatrix} = H_b \\dot x_b + H_{bm} \\dot q ,
    \\qquad
    \\dot x_e = J_b \\dot x_b + J_m \\dot q ,

so with zero momentum (the robot starts at rest) the base reacts as
:math:`\\dot x_b = -H_b^{-1} H_{bm} \\dot q` and the end effector moves as
:math:`\\dot x_e = J^* \\dot q` with the generalized Jacobian (Umetani and Yoshida 1989)

.. math::

    J^* = J_m - J_b H_b^{-1} H_{bm} .

How it is computed here: PyBullet's ``calculateMassMatrix`` returns the :math:`(6 + n) \\times (6 + n)`
joint-space inertia matrix of a floating-base body, whose first six rows are the momentum map
:math:`[H_b \\; H_{bm}]`, and ``calculateJacobian`` returns :math:`[J_b \\; J_m]` with the same six
leading base columns. Both evaluate PyBullet's inverse-dynamics tree with the base at the identity
pose, i.e. **in the base frame**: the six base coordinates are the base angular velocity then its
linear velocity, both in base coordinates, and the rows of the Jacobian are base-frame velocities.
The world-frame generalized Jacobian is therefore :math:`R_b J^*`, with :math:`R_b` the base
orientation. The base-coordinate choice cancels in :math:`J_b H_b^{-1} H_{bm}`; that the two calls
agree on it, and the frame, were checked numerically (``tests/test_controllers.py``: with the base
turned by about 80 degrees and random joint speeds, setting the base twist to
:math:`-H_b^{-1} H_{bm} \\dot q` zeroes the momentum and :math:`R_b J^* \\dot q` equals the tool-tip
velocity PyBullet reports).

Neither call reads the simulator's current state (only the joint angles passed in), so one model
(one PyBullet client with the robot loaded) serves any number of simulated robots of the same build.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sb3_cher.envs.core.pybullet_sim import PyBulletSim

#: Number of base degrees of freedom PyBullet puts first in floating-base Jacobians and mass matrices.
BASE_DOFS = 6


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w); normalises it first.

    :param quaternion: (4,) quaternion in PyBullet's (x, y, z, w) order.
    """
    x, y, z, w = np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class FreeFloatingKinematics:
    """Momentum-aware (generalized) and fixed-base Jacobians of the tool tips of a floating-base body.

    :param sim: the simulator (:class:`~sb3_cher.envs.core.pybullet_sim.PyBulletSim`) in which
        ``robot_id`` is loaded with a floating base.
    :param robot_id: PyBullet body id.
    :param joint_indices: PyBullet joint indices of the actuated joints, in action order (n,).
    :param ee_link_indices: link indices of the end effectors (tool tips), one per arm (k,).
    """

    def __init__(
        self, sim: PyBulletSim, robot_id: int, joint_indices: np.ndarray, ee_link_indices: np.ndarray
    ):
        self.sim = sim
        self.robot_id = int(robot_id)
        self.joint_indices = np.asarray(joint_indices, dtype=int).reshape(-1)
        self.ee_link_indices = np.asarray(ee_link_indices, dtype=int).reshape(-1)
        # PyBullet orders the degrees of freedom by joint index over the movable joints only.
        movable = sim.movable_joints(self.robot_id)
        if not set(self.joint_indices) <= set(movable):
            raise ValueError(f"joint_indices {self.joint_indices.tolist()} include non-movable joints")
        if len(movable) != len(self.joint_indices):
            raise ValueError(
                f"the body has {len(movable)} movable joints but {len(self.joint_indices)} joint indices "
                "were given; all must be controlled"
            )
        #: column of each actuated joint (in ``joint_indices`` order) among PyBullet's joint columns
        self._dof_columns = np.array([movable.index(j) for j in self.joint_indices])

    @property
    def num_joints(self) -> int:
        """Number of actuated joints n."""
        return len(self.joint_indices)

    def _pybullet_positions(self, joint_angles: np.ndarray) -> list[float]:
        positions = np.zeros(self.num_joints)
        positions[self._dof_columns] = joint_angles
        return positions.tolist()

    def base_frame_terms(
        self, joint_angles: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Base-frame :math:`H_b` (6, 6), :math:`H_{bm}` (6, n), :math:`J_b` (3k, 6), :math:`J_m` (3k, n).

        Jacobian rows are the tool tips' linear velocities, arm after arm; joint columns follow
        ``joint_indices``.

        :param joint_angles: (n,) joint angles in rad, in ``joint_indices`` order.
        """
        positions = self._pybullet_positions(joint_angles)
        mass_matrix = self.sim.mass_matrix(self.robot_id, positions)
        expected = BASE_DOFS + self.num_joints
        if mass_matrix.shape != (expected, expected):
            raise RuntimeError(
                f"calculateMassMatrix returned shape {mass_matrix.shape}, expected {(expected, expected)}: "
                "is the body loaded with a floating base?"
            )
        columns = np.concatenate([np.arange(BASE_DOFS), BASE_DOFS + self._dof_columns])
        mass_matrix = mass_matrix[np.ix_(columns, columns)]
        rows = []
        for link in self.ee_link_indices:
            # the tool-tip links have their centre of mass at the link origin, so localPosition = 0
            linear, _ = self.sim.jacobian(self.robot_id, int(link), positions)
            rows.append(linear[:, columns])
        jacobian = np.vstack(rows)
        return (
            mass_matrix[:BASE_DOFS, :BASE_DOFS],
            mass_matrix[:BASE_DOFS, BASE_DOFS:],
            jacobian[:, :BASE_DOFS],
            jacobian[:, BASE_DOFS:],
        )

    def terms(self, joint_angles: np.ndarray, base_quaternion: np.ndarray) -> FreeFloatingTerms:
        """All momentum and Jacobian terms at one configuration (one mass-matrix and k Jacobian calls).

        :param joint_angles: (n,) joint angles in rad, in ``joint_indices`` order.
        :param base_quaternion: (4,) base orientation (x, y, z, w).
        """
        h_b, h_bm, j_b, j_m = self.base_frame_terms(joint_angles)
        return FreeFloatingTerms(h_b, h_bm, j_b, j_m, quaternion_to_matrix(base_quaternion))


@dataclass(frozen=True)
class FreeFloatingTerms:
    """Base-frame momentum and Jacobian blocks at one configuration, and the world-frame maps built on them.

    :param h_b: base inertia :math:`H_b` (6, 6), base coordinates (angular then linear).
    :param h_bm: coupling inertia :math:`H_{bm}` (6, n).
    :param j_b: tool-tip Jacobian of the base coordinates :math:`J_b` (3k, 6).
    :param j_m: tool-tip Jacobian of the joints :math:`J_m` (3k, n), base held still.
    :param rotation: base orientation :math:`R_b` (3, 3), base to world.
    """

    h_b: np.ndarray
    h_bm: np.ndarray
    j_b: np.ndarray
    j_m: np.ndarray
    rotation: np.ndarray

    def _to_world(self, matrix: np.ndarray) -> np.ndarray:
        arms = matrix.shape[0] // 3
        return (self.rotation @ matrix.reshape(arms, 3, -1)).reshape(matrix.shape)

    @property
    def base_reaction(self) -> np.ndarray:
        """:math:`-H_b^{-1} H_{bm}` (6, n): base twist (base frame) per unit joint speed at zero momentum."""
        return -np.linalg.solve(self.h_b, self.h_bm)

    def generalized_jacobian(self) -> np.ndarray:
        """World-frame generalized Jacobian :math:`R_b (J_m - J_b H_b^{-1} H_{bm})` (3k, n)."""
        return self._to_world(self.j_m + self.j_b @ self.base_reaction)

    def fixed_base_jacobian(self) -> np.ndarray:
        """World-frame Jacobian :math:`R_b J_m` (3k, n) of the same arms on a base held fixed in space."""
        return self._to_world(self.j_m)

    def base_momentum(
        self,
        joint_velocities: np.ndarray,
        base_linear_velocity: np.ndarray,
        base_angular_velocity: np.ndarray,
    ) -> np.ndarray:
        """Generalized momentum of the base coordinates, :math:`H_b \\dot x_b + H_{bm} \\dot q` (6,).

        The system's angular (about the base centre of mass) then linear momentum, in base
        coordinates; zero for a robot that started at rest, and conserved while no external force acts.

        :param joint_velocities: (n,) rad/s.
        :param base_linear_velocity: (3,) world frame, m/s.
        :param base_angular_velocity: (3,) world frame, rad/s.
        """
        rt = self.rotation.T
        base_twist = np.concatenate([rt @ base_angular_velocity, rt @ base_linear_velocity])
        return self.h_b @ base_twist + self.h_bm @ joint_velocities

    def drift_velocity(self, momentum: np.ndarray) -> np.ndarray:
        """World-frame tool-tip velocities (3k,) that a base momentum causes with the joints at rest.

        :param momentum: (6,) base-frame generalized momentum (see :meth:`base_momentum`).
        """
        return self._to_world((self.j_b @ np.linalg.solve(self.h_b, momentum))[:, None])[:, 0]


def skew(vector: np.ndarray) -> np.ndarray:
    """Cross-product matrix :math:`[v]_\\times` (3, 3) of a 3-vector."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class ClearanceModel:
    """Distances from arm links to the satellite, and their rates, on a private copy of the robot.

    The copy lives in its own PyBullet client (it is teleported to each queried configuration, so it
    must not be the simulated robot). It is posed with the base at the identity, so that positions,
    normals and Jacobians are in the base frame, like :class:`FreeFloatingTerms`.

    :param kinematics: the Jacobians of the private copy (its client and body).
    :param arm_links: PyBullet link indices of the arm links to keep clear (e.g. forearm to tool tip).
    :param obstacle_links: link indices rigidly attached to the base (the base is -1).
    """

    def __init__(self, kinematics: FreeFloatingKinematics, arm_links: list[int], obstacle_links: list[int]):
        self.kinematics = kinematics
        self.arm_links = [int(link) for link in arm_links]
        self.obstacle_links = sorted({int(link) for link in obstacle_links})

    def _pose(self, joint_angles: np.ndarray) -> None:
        sim, body = self.kinematics.sim, self.kinematics.robot_id
        sim.set_base_pose(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        sim.set_joint_angles(body, self.kinematics.joint_indices.tolist(), list(joint_angles))

    def constraints(
        self, joint_angles: np.ndarray, base_reaction: np.ndarray, margin: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows :math:`n^T J^*_p` (m, n) and distances (m,) of arm points closer than ``margin`` to the base.

        For each arm link within ``margin`` of a base link, the closest point :math:`p` on the arm link
        and the unit normal :math:`n` from the base towards it: :math:`n^T J^*_p \\dot q` is the rate at
        which that distance grows, with :math:`J^*_p` the point's generalized Jacobian (base frame).

        :param joint_angles: (n,) rad.
        :param base_reaction: :math:`-H_b^{-1} H_{bm}` (6, n) at the same configuration.
        :param margin: distance (m) below which a pair is returned.
        """
        self._pose(joint_angles)
        kin = self.kinematics
        sim, body = kin.sim, kin.robot_id
        positions = kin._pybullet_positions(joint_angles)
        columns = np.concatenate([np.arange(BASE_DOFS), BASE_DOFS + kin._dof_columns])
        rows, distances = [], []
        for link in self.arm_links:
            # one query per (arm link, obstacle link) pair: a query against the whole body would also
            # return the arm's own touching neighbours and costs about 5x more
            closest = [
                c
                for obstacle in self.obstacle_links
                for c in sim.closest_points(body, body, margin, link, obstacle)
            ]
            if not closest:
                continue
            nearest = min(closest, key=lambda c: c[8])
            point, normal = np.asarray(nearest[5]), np.asarray(nearest[7])  # on A; normal from B to A
            centre = np.asarray(sim.link_states(body, [link])[0][0])
            linear, angular = sim.jacobian(body, link, positions)
            linear, angular = linear[:, columns], angular[:, columns]
            # velocity of a point off the centre of mass: v_p = v_c + w x (p - c)
            point_jacobian = linear - skew(point - centre) @ angular
            generalized = point_jacobian[:, BASE_DOFS:] + point_jacobian[:, :BASE_DOFS] @ base_reaction
            rows.append(normal @ generalized)
            distances.append(nearest[8])
        if not rows:
            return np.zeros((0, kin.num_joints)), np.zeros(0)
        return np.vstack(rows), np.asarray(distances, dtype=np.float64)
