"""Cost of the engine gateway: the robot's per-step PyBullet calls through ``PyBulletSim``'s methods
against the same calls made directly (PyBullet's module functions with the client id), alternating in
one process. Usage::

    python benchmarks/engine_gateway.py --calls 5000 --repeats 7

The six calls are those of one ``SpaceRobotDualArm-v0`` step besides ``stepSimulation``: the motor
command, the joint states, the tool-tip link states, the base pose and velocity, and the contacts.
Times are CPU microseconds (``time.process_time``) per set of six calls, median of the repetitions.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet

from sb3_cher.envs.space_robot_env import SpaceRobotDualArmEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000, help="sets of six calls per measurement")
    parser.add_argument("--repeats", type=int, default=7, help="alternating repetitions (median kept)")
    args = parser.parse_args()

    env = SpaceRobotDualArmEnv(max_episode_steps=None)
    env.reset(seed=0)
    robot, sim = env.robot, env.sim
    cid = {"physicsClientId": sim.bullet_client._client}
    body, joints, tips = robot.robot_id, robot._joint_index_list, robot._ee_link_list
    forces, speeds = robot._torque_limit_list, [0.0] * len(robot._joint_index_list)

    def direct() -> None:
        pybullet.setJointMotorControlArray(
            body, joints, pybullet.VELOCITY_CONTROL, targetVelocities=speeds, forces=forces, **cid
        )
        pybullet.getJointStates(body, joints, **cid)
        pybullet.getLinkStates(body, tips, computeForwardKinematics=1, **cid)
        pybullet.getBasePositionAndOrientation(body, **cid)
        pybullet.getBaseVelocity(body, **cid)
        pybullet.getContactPoints(bodyA=body, bodyB=body, **cid)

    def gateway() -> None:
        sim.set_joint_velocity_targets(body, joints, speeds, forces)
        sim.joint_states(body, joints)
        sim.link_states(body, tips)
        sim.base_pose(body)
        sim.base_velocity(body)
        sim.contact_points(body, body)

    times: dict[str, list[float]] = {"direct": [], "through the sim": []}
    for _ in range(args.repeats):
        for name, calls in (("direct", direct), ("through the sim", gateway)):
            start = time.process_time()
            for _ in range(args.calls):
                calls()
            times[name].append((time.process_time() - start) / args.calls * 1e6)
    env.close()
    for name, values in times.items():
        runs = ", ".join(f"{v:.1f}" for v in values)
        print(f"{name:16s} median {np.median(values):6.1f} us CPU per step's six engine calls (runs: {runs})")


if __name__ == "__main__":
    main()
