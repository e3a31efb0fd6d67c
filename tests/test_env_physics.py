"""Physics of the free-floating dual-arm robot: rest, momentum, base reaction, limits, collisions."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_cher.envs.robots.dual_ur5 import BASE_SIDE, NOMINAL_ARM_CONFIGURATION
from sb3_cher.envs.space_robot_env import OBSERVATION_LAYOUT, SpaceRobotDualArmEnv
from sb3_cher.urdf.generate_dual_ur5 import PLATE_MASS, UR5_MASSES


def random_motion(env: SpaceRobotDualArmEnv, n_steps: int, seed: int = 1, hold: int = 10):
    """Piecewise-constant random joint-speed commands; yields after each step."""
    rng = np.random.default_rng(seed)
    action = rng.uniform(-1, 1, 12)
    for step in range(n_steps):
        if step % hold == 0:
            action = rng.uniform(-1, 1, 12)
        yield env.step(action)


def base_momentum(env: SpaceRobotDualArmEnv) -> tuple[np.ndarray, np.ndarray]:
    """Linear momentum of the base alone, and its angular momentum about the world origin."""
    robot, client = env.robot, env.bullet_client
    linear, angular = robot.get_base_velocity()
    position, orientation = robot.get_base_pose()
    rotation = np.array(client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    inertia = np.array(client.getDynamicsInfo(robot.robot_id, -1)[2])
    spin = rotation @ (inertia * (rotation.T @ angular))
    return robot.base_mass * linear, spin + robot.base_mass * np.cross(position, linear)


def momentum_drift(physics_freq: float, action_scale: float) -> tuple[float, float]:
    """Max |total momentum| over 10 s of random motion, relative to the max momentum of the base.

    The base's momentum is minus that of the arms (the total starts at zero), so this is the drift
    relative to the arms' own momentum.
    """
    env = SpaceRobotDualArmEnv(physics_freq=physics_freq, action_scale=action_scale, max_episode_steps=1000)
    env.reset(seed=0)
    total_linear, total_angular, arm_linear, arm_angular = [], [], [], []
    for _ in random_motion(env, n_steps=int(round(10.0 / env.dt))):
        linear, angular = env.robot.momentum()
        base_linear, base_angular = base_momentum(env)
        total_linear.append(np.linalg.norm(linear))
        total_angular.append(np.linalg.norm(angular))
        arm_linear.append(np.linalg.norm(base_linear))
        arm_angular.append(np.linalg.norm(base_angular))
    env.close()
    return max(total_linear) / max(arm_linear), max(total_angular) / max(arm_angular)


def test_zero_action_keeps_rest():
    env = SpaceRobotDualArmEnv()
    obs0, _ = env.reset(seed=0)
    for _ in range(40):
        obs, _, _, _, info = env.step(np.zeros(12))
        assert not info["collision"]
    np.testing.assert_allclose(obs["observation"], obs0["observation"], atol=1e-6)
    linear, angular = env.robot.momentum()
    assert np.linalg.norm(linear) < 1e-9 and np.linalg.norm(angular) < 1e-9
    assert info["base_deviation"] < 1e-6 and info["cost"] < 1e-4
    env.close()


def test_momentum_is_conserved_during_10_s_of_random_motion():
    # Tolerance: 2 % of the arms' momentum at the default action scale (measured about 0.6 %).
    # The residual is the first-order time-integration error of PyBullet's semi-implicit Euler:
    # doubling the physics rate halves it, so it is not a force from outside.
    linear, angular = momentum_drift(240.0, 0.3)
    assert linear < 0.02 and angular < 0.02
    fast_linear, fast_angular = momentum_drift(240.0, 1.0)
    fine_linear, fine_angular = momentum_drift(480.0, 1.0)
    assert fast_linear < 0.05 and fast_angular < 0.05
    assert fine_linear < 0.65 * fast_linear and fine_angular < 0.65 * fast_angular


def base_reaction(base_mass: float) -> tuple[float, float]:
    """Base displacement (m) and rotation (rad) after 0.75 s of the same collision-free arm motion."""
    env = SpaceRobotDualArmEnv(base_mass=base_mass, action_scale=1.0)
    env.reset(seed=0)
    action = np.array([0.5, -0.5, -0.5, 0.5, 0.5, 0.5, -0.3, -0.5, -0.6, -0.5, 0.5, -0.5])
    for _ in range(15):
        obs, _, _, _, info = env.step(action)
        assert not info["collision"]
    position = obs["observation"][OBSERVATION_LAYOUT["base_position"]]
    w = obs["observation"][OBSERVATION_LAYOUT["base_quaternion"]][3]
    env.close()
    return float(np.linalg.norm(position)), float(2 * np.arccos(min(1.0, w)))


def test_base_reacts_to_arm_motion_and_mass_changes_the_reaction():
    shift_400, turn_400 = base_reaction(400.0)
    shift_800, turn_800 = base_reaction(800.0)
    assert shift_400 > 5e-3 and turn_400 > 5e-3, "a free-floating base must move and turn"
    # Conservation of linear momentum: the base shift scales about as 1 / (total mass),
    # (400 + 62) / (800 + 62) = 0.54 for the 62 kg of arms and plates.
    assert 0.4 < shift_800 / shift_400 < 0.7
    assert turn_800 < 0.8 * turn_400


def test_joint_angles_stay_within_pi_and_torques_within_limits():
    env = SpaceRobotDualArmEnv(action_scale=1.0, self_collision=False, max_episode_steps=1000)
    env.reset(seed=0)
    limits = env.robot.joint_torque_limits
    for sign in (1.0, -1.0):
        for _ in range(60):  # 3 s at full speed: every joint reaches its limit
            obs, _, _, _, info = env.step(np.full(12, sign))
            angles = obs["observation"][OBSERVATION_LAYOUT["joint_angles"]]
            assert np.all(np.abs(angles) <= np.pi + 1e-3)
            assert np.all(np.abs(info["joint_torques"]) <= limits + 1e-6)
        assert np.all(np.abs(angles) > np.pi - 0.05), "each joint should stop at its limit"
    env.close()


def test_one_step_lasts_dt():
    # With a free wrist joint, the servo reaches the commanded speed at once: q advances speed * dt.
    for control_freq in (20.0, 10.0):
        env = SpaceRobotDualArmEnv(control_freq=control_freq, self_collision=False)
        env.reset(seed=0)
        action = np.zeros(12)
        action[5] = 1.0  # left wrist 3
        obs, *_ = env.step(action)
        advance = obs["observation"][5] - NOMINAL_ARM_CONFIGURATION[5]
        assert env.dt == pytest.approx(1.0 / control_freq)
        assert advance == pytest.approx(0.3 * 3.14 * env.dt, rel=0.05)
        env.close()


def test_folding_an_arm_into_the_base_is_a_collision():
    env = SpaceRobotDualArmEnv()
    env.reset(seed=0)
    robot = env.robot
    assert not robot.tip_positions_at(env.nominal_joint_angles)[1]
    folded = env.nominal_joint_angles.copy()
    folded[1] = 1.6  # left shoulder lift: the upper arm points into the satellite
    _, collides = robot.tip_positions_at(folded)
    pairs = robot.get_collision_pairs()
    assert collides
    assert any(a in robot.base_link_indices and b in robot.arm_link_indices[0] for a, b in pairs)
    # and in the dynamics: driving the left shoulder down into the base is reported by step()
    env.reset(seed=0)
    action = np.zeros(12)
    action[1] = 1.0
    collided = [env.step(action)[4]["collision"] for _ in range(60)]
    assert any(collided) and not collided[0]
    env.close()


def test_random_start_is_collision_free_and_varies():
    env = SpaceRobotDualArmEnv(random_start=True)
    starts = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        starts.append(obs["observation"][OBSERVATION_LAYOUT["joint_angles"]])
        env.bullet_client.performCollisionDetection()
        assert not env.robot.in_collision()
        assert np.all(np.abs(starts[-1] - env.nominal_joint_angles) <= 0.6 + 1e-6)
    assert np.ptp(np.array(starts), axis=0).min() > 0.05
    env.close()


def test_goals_are_reachable_tip_positions_on_the_nominal_base():
    env = SpaceRobotDualArmEnv()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = env.task.sample_configuration(rng, env.task.goal_joint_range)
        tips, collides = env.robot.tip_positions_at(q)
        assert not collides
        assert np.all(np.abs(q - env.nominal_joint_angles) <= 0.6 + 1e-9)
    obs, _ = env.reset(seed=0)
    goals = obs["desired_goal"].reshape(2, 3)
    assert goals[0, 1] > 0.3 and goals[1, 1] < -0.3, "left goals on the +y side, right goals on -y"
    env.close()


def test_model_matches_the_reference_data():
    env = SpaceRobotDualArmEnv()
    client, robot = env.bullet_client, env.robot
    mass, _, inertia = client.getDynamicsInfo(robot.robot_id, -1)[:3]
    assert mass == pytest.approx(400.0)
    np.testing.assert_allclose(inertia, 400.0 * BASE_SIDE**2 / 6, rtol=1e-6)
    link_masses = {
        client.getJointInfo(robot.robot_id, j)[12].decode(): client.getDynamicsInfo(robot.robot_id, j)[0]
        for j in range(robot.num_links)
    }
    # the generator's masses (the authors' SpaceRobotEnv model) are what PyBullet loaded from the URDF
    expected = {"mounting_plate": PLATE_MASS, **UR5_MASSES}
    for arm in ("left", "right"):
        for link, value in expected.items():
            assert link_masses[f"{arm}_{link}"] == pytest.approx(value)
    np.testing.assert_allclose(robot.joint_lower_limits, -np.pi, atol=1e-6)
    np.testing.assert_allclose(robot.joint_upper_limits, np.pi, atol=1e-6)
    # UR5 forward kinematics at the zero configuration, in the left arm's base frame
    # (x = world +x, y = world -z, z = world +y, origin on the plate's outer face at (0.3, 0.6326, 0.08)):
    # reach a2 + a3 along x, the lateral offsets plus d6 and the tool along y, d1 - d5 along z.
    tips, _ = robot.tip_positions_at(np.zeros(12))
    relative = tips[0] - np.array([0.3, 0.5526 + 0.08, 0.08])
    in_arm_frame = np.array([relative[0], -relative[2], relative[1]])
    expected_tip = [0.425 + 0.39225, 0.13585 - 0.1197 + 0.093 + 0.0823 + 0.06, 0.089159 - 0.09465]
    np.testing.assert_allclose(in_arm_frame, expected_tip, atol=1e-6)
    env.close()


def test_committed_urdf_is_the_generator_output():
    from sb3_cher.urdf import generate_dual_ur5, urdf_path

    with open(urdf_path("dual_ur5_space_robot.urdf")) as handle:
        assert handle.read() == generate_dual_ur5.generate(), "run python urdf/generate_dual_ur5.py"
