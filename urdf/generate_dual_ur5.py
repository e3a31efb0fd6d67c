"""Generate ``dual_ur5_space_robot.urdf``: a free-floating cube satellite carrying two UR5 arms.

Run ``python urdf/generate_dual_ur5.py`` from the repository root; the generated file is committed,
so users never need to run this script. Every number comes from one of two sources:

* the authors' MuJoCo model (SpaceRobotEnv, their published environment): a 0.9452 m, 400 kg
  cube base, two 10 kg mounting plates centred at (0.3, +-0.5526, 0.08) m, the UR5 link masses;
* Universal Robots' UR5 kinematics (``ur_description``): d1 0.089159, shoulder offset 0.13585,
  elbow offset -0.1197, a2 0.425, a3 0.39225, d4 = 0.13585 - 0.1197 + 0.093 = 0.10915, d5 0.09465,
  d6 0.0823, plus a tool tip 0.06 m beyond the flange.

Link inertias are those of solid cylinders (or boxes) with the collision shape's dimensions and the
link's real mass, about the link's centre of mass. (UR's published wrist inertias, about 0.11 kg m^2
for a 1.2 kg link, imply a 0.3 m radius of gyration and are known to be wrong.)

Mounting: plate ``i`` sits on the base face y = +-0.4726 m (the plate is 0.16 m thick, so its
outer face is at y = +-0.6326 m). Each arm's base z axis points out of that face (world +-y) and its
x axis along world +x, so the arms reach forward (+x) from opposite sides of the satellite and
their workspaces (about 0.9 m reach each, 1.27 m apart) overlap only near the front centre line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

BASE_SIDE = 0.9452
BASE_MASS = 400.0
PLATE_MASS = 10.0
PLATE_SIZE = (0.2, 0.16, 0.2)  # x, y (thickness), z in m
PLATE_CENTRE = (0.3, 0.5526, 0.08)  # y is mirrored for the right arm

UR5_D1 = 0.089159
UR5_SHOULDER_OFFSET = 0.13585
UR5_ELBOW_OFFSET = -0.1197
UR5_A2 = 0.425
UR5_A3 = 0.39225
UR5_WRIST2_OFFSET = 0.093
UR5_D5 = 0.09465
UR5_D6 = 0.0823
TOOL_TIP = 0.06

# (mass kg) from the authors' model (SpaceRobotEnv)
UR5_MASSES = {
    "base_link": 4.0,
    "shoulder_link": 3.7,
    "upper_arm_link": 8.393,
    "forearm_link": 2.275,
    "wrist_1_link": 1.219,
    "wrist_2_link": 1.219,
    "wrist_3_link": 0.1879,
}
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
VELOCITY_LIMITS = (2.0942, 2.0942, 2.0942, 3.14, 3.14, 3.14)


@dataclass
class Cylinder:
    """A cylinder (``capsule=False``) or capsule along axis ``axis`` ("x", "y" or "z") of a link frame."""

    radius: float
    length: float
    centre: tuple[float, float, float]
    axis: str = "z"
    capsule: bool = False


def _fmt(values) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def _axis_rpy(axis: str) -> tuple[float, float, float]:
    # URDF cylinders and capsules lie along their local z axis.
    return {"z": (0.0, 0.0, 0.0), "y": (math.pi / 2, 0.0, 0.0), "x": (0.0, math.pi / 2, 0.0)}[axis]


def _cylinder_inertia(mass: float, shape: Cylinder) -> tuple[float, float, float]:
    axial = 0.5 * mass * shape.radius**2
    # capsules are approximated as cylinders of their total length
    length = shape.length + (2 * shape.radius if shape.capsule else 0.0)
    transverse = mass * (3 * shape.radius**2 + length**2) / 12.0
    inertia = {"x": [axial, transverse, transverse], "y": [transverse, axial, transverse]}
    return tuple(inertia.get(shape.axis, [transverse, transverse, axial]))


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    x, y, z = size
    return (mass * (y**2 + z**2) / 12, mass * (x**2 + z**2) / 12, mass * (x**2 + y**2) / 12)


def _inertial(mass: float, centre, diag) -> str:
    return (
        f'    <inertial>\n      <origin xyz="{_fmt(centre)}" rpy="0 0 0"/>\n'
        f'      <mass value="{mass:.6g}"/>\n'
        f'      <inertia ixx="{diag[0]:.6g}" ixy="0" ixz="0" iyy="{diag[1]:.6g}" iyz="0"'
        f' izz="{diag[2]:.6g}"/>\n'
        "    </inertial>\n"
    )


def _geometry_cylinder(shape: Cylinder) -> str:
    tag = "capsule" if shape.capsule else "cylinder"
    return f'<{tag} radius="{shape.radius:.6g}" length="{shape.length:.6g}"/>'


def _visual_collision(geometry: str, xyz, rpy, colour: str) -> str:
    return (
        f'    <visual>\n      <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n'
        f'      <geometry>{geometry}</geometry>\n      <material name="{colour}"/>\n    </visual>\n'
        f'    <collision>\n      <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n'
        f"      <geometry>{geometry}</geometry>\n    </collision>\n"
    )


# Collision shapes in each UR5 link frame (UR's URDF frames). Radii follow the real UR5 housings
# (about 0.06 m at the shoulder, 0.045 m at the wrists); lengths stop short of the next joint so
# that no two links that are not parent and child overlap in any configuration of a single joint.
UR5_SHAPES = {
    "base_link": Cylinder(0.075, 0.08, (0.0, 0.0, 0.04)),
    "shoulder_link": Cylinder(0.06, 0.12, (0.0, 0.06, 0.0), axis="y"),
    "upper_arm_link": Cylinder(0.05, 0.29, (0.0, 0.0, 0.215), capsule=True),
    "forearm_link": Cylinder(0.04, 0.26, (0.0, 0.0, 0.19), capsule=True),
    "wrist_1_link": Cylinder(0.045, 0.09, (0.0, 0.0, 0.0), axis="y"),
    "wrist_2_link": Cylinder(0.045, 0.09, (0.0, 0.0, 0.0), axis="z"),
    # the flange plus a 0.06 m tool stub ending at the tool tip
    "wrist_3_link": Cylinder(
        0.035, UR5_D6 + TOOL_TIP - 0.02, (0.0, 0.02 + (UR5_D6 + TOOL_TIP - 0.02) / 2, 0.0), axis="y"
    ),
}

# Joint origins (parent frame -> child frame) from UR's ur5.urdf.xacro.
UR5_JOINT_ORIGINS = (
    ((0.0, 0.0, UR5_D1), (0.0, 0.0, 0.0), "z"),
    ((0.0, UR5_SHOULDER_OFFSET, 0.0), (0.0, math.pi / 2, 0.0), "y"),
    ((0.0, UR5_ELBOW_OFFSET, UR5_A2), (0.0, 0.0, 0.0), "y"),
    ((0.0, 0.0, UR5_A3), (0.0, math.pi / 2, 0.0), "y"),
    ((0.0, UR5_WRIST2_OFFSET, 0.0), (0.0, 0.0, 0.0), "z"),
    ((0.0, 0.0, UR5_D5), (0.0, 0.0, 0.0), "y"),
)
AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def _arm(prefix: str, side: float) -> str:
    """Plate, six UR5 links and the tool-tip frame of one arm (``side`` +1 left, -1 right)."""
    out = []
    plate = f"{prefix}_mounting_plate"
    px, py, pz = PLATE_CENTRE
    out.append(f'  <link name="{plate}">\n')
    out.append(_inertial(PLATE_MASS, (0, 0, 0), _box_inertia(PLATE_MASS, PLATE_SIZE)))
    out.append(_visual_collision(f'<box size="{_fmt(PLATE_SIZE)}"/>', (0, 0, 0), (0, 0, 0), "grey"))
    out.append("  </link>\n")
    out.append(
        f'  <joint name="{plate}_joint" type="fixed">\n    <parent link="base"/>\n'
        f'    <child link="{plate}"/>\n'
        f'    <origin xyz="{_fmt((px, side * py, pz))}" rpy="0 0 0"/>\n  </joint>\n'
    )
    # arm base frame: on the plate's outer face, z out of the satellite (world +-y), x along world +x
    names = list(UR5_MASSES)
    for i, link in enumerate(names):
        shape = UR5_SHAPES[link]
        mass = UR5_MASSES[link]
        colour = "blue" if link in ("shoulder_link", "wrist_1_link", "wrist_3_link") else "silver"
        out.append(f'  <link name="{prefix}_{link}">\n')
        out.append(_inertial(mass, shape.centre, _cylinder_inertia(mass, shape)))
        out.append(_visual_collision(_geometry_cylinder(shape), shape.centre, _axis_rpy(shape.axis), colour))
        out.append("  </link>\n")
        if i == 0:
            out.append(
                f'  <joint name="{prefix}_base_joint" type="fixed">\n    <parent link="{plate}"/>\n'
                f'    <child link="{prefix}_{link}"/>\n'
                f'    <origin xyz="{_fmt((0, side * PLATE_SIZE[1] / 2, 0))}"'
                f' rpy="{_fmt((-side * math.pi / 2, 0, 0))}"/>\n'
                "  </joint>\n"
            )
        else:
            xyz, rpy, axis = UR5_JOINT_ORIGINS[i - 1]
            j = i - 1
            out.append(
                f'  <joint name="{prefix}_{JOINT_NAMES[j]}" type="revolute">\n'
                f'    <parent link="{prefix}_{names[i - 1]}"/>\n    <child link="{prefix}_{link}"/>\n'
                f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n    <axis xyz="{_fmt(AXES[axis])}"/>\n'
                f'    <limit lower="{-math.pi:.6f}" upper="{math.pi:.6f}" effort="{TORQUE_LIMITS[j]:g}" '
                f'velocity="{VELOCITY_LIMITS[j]:g}"/>\n'
                '    <dynamics damping="0" friction="0"/>\n  </joint>\n'
            )
    # the tool tip (the end effector of the reward): massless frame 0.06 m beyond the flange
    out.append(
        f'  <link name="{prefix}_tool_tip">\n'
        + _inertial(1e-4, (0, 0, 0), (1e-9, 1e-9, 1e-9))
        + "  </link>\n"
        f'  <joint name="{prefix}_tool_tip_joint" type="fixed">\n    <parent link="{prefix}_wrist_3_link"/>\n'
        f'    <child link="{prefix}_tool_tip"/>\n'
        f'    <origin xyz="{_fmt((0, UR5_D6 + TOOL_TIP, 0))}" rpy="0 0 0"/>\n'
        "  </joint>\n"
    )
    return "".join(out)


def generate() -> str:
    """Return the URDF text of the dual-arm space robot."""
    side = BASE_SIDE
    base_inertia = _box_inertia(BASE_MASS, (side, side, side))
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by urdf/generate_dual_ur5.py; do not edit by hand. -->\n",
        '<robot name="dual_ur5_space_robot">\n',
        '  <material name="gold"><color rgba="0.85 0.65 0.2 1"/></material>\n',
        '  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>\n',
        '  <material name="silver"><color rgba="0.8 0.8 0.82 1"/></material>\n',
        '  <material name="blue"><color rgba="0.25 0.45 0.8 1"/></material>\n',
        '  <link name="base">\n',
        _inertial(BASE_MASS, (0, 0, 0), base_inertia),
        _visual_collision(f'<box size="{_fmt((side, side, side))}"/>', (0, 0, 0), (0, 0, 0), "gold"),
        "  </link>\n",
        _arm("left", +1.0),
        _arm("right", -1.0),
        "</robot>\n",
    ]
    return "".join(parts)


def main() -> None:
    path = Path(__file__).with_name("dual_ur5_space_robot.urdf")
    path.write_text(generate())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
