"""The model-based JacobianController: generalized Jacobian frames, reaching, limits, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sb3_cher  # noqa: F401  (registers the envs)
from sb3_cher.controllers import JacobianController
from sb3_cher.controllers.generalized_jacobian import quaternion_to_matrix
from sb3_cher.controllers.jacobian import damped_least_squares
from sb3_cher.envs.space_robot_env import OBSERVATION_LAYOUT, SpaceRobotDualArmEnv
from sb3_cher.evaluation import evaluate, run_episode

ENV_ID = "SpaceRobotDualArm-v0"


@pytest.fixture(scope="module")
def env():
    environment = gym.make(ENV_ID)
    yield environment
    environment.close()


@pytest.fixture(scope="module")
def controller(env):
    return JacobianController(env)


def set_random_state(env: SpaceRobotDualArmEnv, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Teleport to a random configuration, a base turned by about 80 deg, and random joint speeds."""
    rng = np.random.default_rng(seed)
    client, robot = env.bullet_client, env.robot
    angles = env.nominal_joint_angles + rng.uniform(-0.5, 0.5, 12)
    speeds = rng.uniform(-1.0, 1.0, 12)
    quaternion = np.array(client.getQuaternionFromEuler([0.7, -0.4, 1.2]))
    client.resetBasePositionAndOrientation(robot.robot_id, [0.3, -0.2, 0.1], quaternion.tolist())
    for joint, angle, speed in zip(robot.joint_indices, angles, speeds):
        client.resetJointState(robot.robot_id, int(joint), float(angle), float(speed))
    return angles, speeds, quaternion


def tip_velocities(env: SpaceRobotDualArmEnv) -> np.ndarray:
    states = env.bullet_client.getLinkStates(
        env.robot_id, env.robot.ee_link_indices.tolist(), computeLinkVelocity=1, computeForwardKinematics=1
    )
    return np.concatenate([s[6] for s in states])


def test_generalized_jacobian_frames_match_pybullet(env, controller):
    """With the base twist set to the zero-momentum reaction, R_b J* qdot is PyBullet's tip velocity."""
    unwrapped = env.unwrapped
    unwrapped.reset(seed=0)
    angles, speeds, quaternion = set_random_state(unwrapped, seed=1)
    terms = controller.kinematics.terms(angles, quaternion)
    rotation = quaternion_to_matrix(quaternion)
    base_twist = terms.base_reaction @ speeds  # base frame: angular then linear
    unwrapped.bullet_client.resetBaseVelocity(
        unwrapped.robot_id, (rotation @ base_twist[3:]).tolist(), (rotation @ base_twist[:3]).tolist()
    )
    linear_momentum, angular_momentum = unwrapped.robot.momentum()
    arm_linear_momentum = 21.0 * np.abs(speeds).max()  # order of magnitude of one arm's momentum
    assert np.linalg.norm(linear_momentum) < 1e-9 * arm_linear_momentum
    assert np.linalg.norm(angular_momentum) < 1e-9 * arm_linear_momentum
    measured = tip_velocities(unwrapped)
    predicted = terms.generalized_jacobian() @ speeds
    np.testing.assert_allclose(predicted, measured, atol=1e-9 * np.linalg.norm(measured))
    # the fixed-base Jacobian misses the base reaction by a measurable amount on this state
    fixed = terms.fixed_base_jacobian() @ speeds
    assert np.linalg.norm(fixed - measured) > 0.02 * np.linalg.norm(measured)


def test_drift_velocity_matches_a_moving_base(env, controller):
    """Joints at rest on a drifting, turning base: the drift term is the tip velocity PyBullet reports."""
    unwrapped = env.unwrapped
    unwrapped.reset(seed=0)
    angles, _, quaternion = set_random_state(unwrapped, seed=2)
    for joint, angle in zip(unwrapped.robot.joint_indices, angles):
        unwrapped.bullet_client.resetJointState(unwrapped.robot_id, int(joint), float(angle), 0.0)
    linear, angular = np.array([0.02, -0.01, 0.03]), np.array([0.01, 0.02, -0.015])
    # a rigid system: the arms move with the base, so set every link's velocity through the base only
    unwrapped.bullet_client.resetBaseVelocity(unwrapped.robot_id, linear.tolist(), angular.tolist())
    terms = controller.kinematics.terms(angles, quaternion)
    momentum = terms.base_momentum(np.zeros(12), linear, angular)
    assert np.linalg.norm(momentum) > 1.0  # a 462 kg system at 0.04 m/s
    np.testing.assert_allclose(terms.drift_velocity(momentum), tip_velocities(unwrapped), atol=1e-9)


def jacobian_difference(base_mass: float) -> float:
    """Relative Frobenius norm of J* - J_m for both arms at the start of episode 0."""
    environment = gym.make(ENV_ID, base_mass=base_mass)
    try:
        obs, _ = environment.reset(seed=0)
        terms = JacobianController(environment).terms(obs["observation"].astype(np.float64))
        generalized, fixed = terms.generalized_jacobian(), terms.fixed_base_jacobian()
        return float(np.linalg.norm(generalized - fixed) / np.linalg.norm(fixed))
    finally:
        environment.close()


def test_momentum_aware_and_fixed_base_jacobians_differ():
    """On the 400 kg base J* differs from J_m by about 9 % (measured 0.087); on a 1e7 kg base by ~0."""
    on_satellite = jacobian_difference(400.0)
    assert 0.05 < on_satellite < 0.15
    # the base reaction scales with 1 / base mass: the difference must vanish on a huge base
    assert jacobian_difference(1e7) < 1e-3 * on_satellite


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_reaches_fixed_goals_within_threshold(env, controller, seed):
    """Goals of the first seeds are reached within 0.05 m per arm in at most 3 s of simulated time."""
    obs, _ = env.reset(seed=seed)
    steps_needed = None
    for step in range(1, int(round(3.0 / env.unwrapped.dt)) + 1):
        action, state = controller.predict(obs, deterministic=True)
        assert state is None
        assert action.shape == (12,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        obs, _, _, _, info = env.step(action)
        if info["is_success"]:
            steps_needed = step
            break
    assert steps_needed is not None, (
        f"goal of seed {seed} not reached in 3 s: e1={info['e1']}, e2={info['e2']}"
    )
    assert info["e1"] <= 0.05 and info["e2"] <= 0.05


def test_clearance_keeps_the_wrist_off_the_satellite(env):
    """Seed 430's goal folds the left wrist onto the base without clearance rows (measured: 32
    collision steps, 0.049 m short at the end); with the default 0.05 m clearance it never touches."""
    results = {}
    for clearance in (0.0, 0.05):
        ctl = JacobianController(env, clearance=clearance)
        try:
            results[clearance] = run_episode(ctl, env, 430)
        finally:
            ctl.close()
    assert results[0.0].collisions > 0
    assert results[0.05].collisions == 0
    assert results[0.05].success and max(results[0.05].e1, results[0.05].e2) < 0.005


def test_far_goals_saturate_at_the_action_bound(env, controller):
    """An unreachable goal 5 m away gives actions on the bound, never beyond it."""
    obs, _ = env.reset(seed=0)
    obs = dict(obs, desired_goal=obs["achieved_goal"] + np.array([5.0, 0, 0, 5.0, 0, 0], dtype=np.float32))
    action, _ = controller.predict(obs)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
    assert np.isclose(np.abs(action).max(), 1.0, atol=1e-6)
    speeds = controller.joint_speeds(
        obs["observation"].astype(float),
        obs["achieved_goal"].astype(float),
        obs["desired_goal"].astype(float),
    )
    assert np.all(np.abs(speeds) <= controller.max_joint_speeds * (1 + 1e-9))


def test_stretched_arm_singularity_stays_bounded(env, controller):
    """Arms stretched straight (a singular Jacobian): DLS bounds the speeds, no NaN."""
    unwrapped = env.unwrapped
    obs, _ = env.reset(seed=0)
    # upper arm, forearm and wrist in line (found by a grid search: the smallest singular value)
    stretched = np.tile([0.0, 0.0, 0.0, np.pi / 2, 0.0, 0.0], 2)
    unwrapped.robot.set_joint_angles(stretched)
    tips = unwrapped.robot.get_ee_positions().reshape(6)
    state = obs["observation"].astype(np.float64).copy()
    state[OBSERVATION_LAYOUT["joint_angles"]] = stretched
    state[OBSERVATION_LAYOUT["ee_positions"]] = tips
    terms = controller.terms(state)
    singular_values = np.linalg.svd(terms.generalized_jacobian(), compute_uv=False)
    # measured 0.0073 on arm 1 alone; below the damping, so damping is what bounds the speeds
    assert singular_values.min() < min(0.02 * singular_values.max(), controller.damping)
    # goal along the stretched (singular) direction, outwards, and a small one
    for offset in (np.array([0.0, 0.3, 0.0, 0.0, -0.3, 0.0]), np.full(6, 1e-3)):
        goal = tips + offset
        speeds = controller.joint_speeds(state, tips, goal)
        assert np.all(np.isfinite(speeds))
        # DLS bound: |J^T (J J^T + l^2)^-1 v| <= |v| / (2 l)
        assert (
            np.linalg.norm(speeds)
            <= controller.gain * np.linalg.norm(offset) / (2 * controller.damping) + 1e-12
        )
        action, _ = controller.predict({"observation": state, "achieved_goal": tips, "desired_goal": goal})
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)


def test_damped_least_squares_on_an_exactly_singular_jacobian():
    jacobian = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # rank 1
    velocity = np.array([0.0, 0.0, 1.0])  # entirely in the lost direction
    np.testing.assert_array_equal(damped_least_squares(jacobian, velocity, 0.05), np.zeros(3))
    velocity = np.array([1.0, -1.0, 0.0])  # inconsistent rows
    speeds = damped_least_squares(jacobian, velocity, 0.05)
    assert np.all(np.isfinite(speeds)) and np.linalg.norm(speeds) <= np.linalg.norm(velocity) / 0.1
    # away from singularities DLS tends to the exact inverse
    regular = np.diag([1.0, 2.0, 0.5])
    np.testing.assert_allclose(damped_least_squares(regular, np.ones(3), 1e-6), [1.0, 0.5, 2.0], rtol=1e-9)


def test_batched_observations_match_single_ones(env, controller):
    obs_a, _ = env.reset(seed=4)
    obs_b, _ = env.reset(seed=5)
    batch = {key: np.stack([obs_a[key], obs_b[key]]) for key in obs_a}
    actions, _ = controller.predict(batch)
    assert actions.shape == (2, 12)
    np.testing.assert_array_equal(actions[0], controller.predict(obs_a)[0])
    np.testing.assert_array_equal(actions[1], controller.predict(obs_b)[0])


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda o: dict(o, observation=o["observation"][:40]), "shape"),
        (lambda o: dict(o, desired_goal=o["desired_goal"][:3]), "shape"),
        (lambda o: dict(o, achieved_goal=np.full(6, np.nan, dtype=np.float32)), "NaN"),
        (lambda o: dict(o, observation=np.where(np.arange(43) == 5, np.nan, o["observation"])), "NaN"),
        (lambda o: dict(o, desired_goal=np.full(6, np.inf)), "NaN or infinite"),
        (lambda o: {k: v for k, v in o.items() if k != "desired_goal"}, "lacks"),
        (lambda o: o["observation"], "dict"),
        (lambda o: dict(o, desired_goal=np.stack([o["desired_goal"]] * 2)), "batch shape"),
        (lambda o: dict(o, observation=np.where(np.arange(43) == 36, 3.0, o["observation"])), "quaternion"),
    ],
)
def test_bad_observations_raise_value_error(env, controller, corrupt, message):
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        controller.predict(corrupt(obs))


def test_bad_arguments_raise():
    point_env = gym.make("ConstrainedPointGoal-v0")
    with pytest.raises(TypeError, match="SpaceRobotDualArm"):
        JacobianController(point_env)
    point_env.close()
    space_env = gym.make(ENV_ID)
    try:
        with pytest.raises(ValueError, match="jacobian"):
            JacobianController(space_env, jacobian="analytic")
        with pytest.raises(ValueError, match="gain"):
            JacobianController(space_env, gain=-1.0)
        with pytest.raises(ValueError, match="damping"):
            JacobianController(space_env, damping=0.0)
        with pytest.raises(ValueError, match="clearance"):
            JacobianController(space_env, clearance=float("nan"))
    finally:
        space_env.close()


def test_controller_from_another_env_drives_evaluate(controller):
    """evaluate() steps its own env; the controller only needs the robot model (as in ``sb3-cher eval``)."""
    summary = evaluate(controller, ENV_ID, n_episodes=2, seed=100, progress=False)
    stats = summary.stats()
    assert stats["success_rate"] == 1.0
    assert stats["e1_mean"] < 0.01 and stats["e2_mean"] < 0.01


def test_cli_controller_entry(env):
    """``sb3-cher eval --model jacobian`` builds the controller through sb3_cher.controllers.CONTROLLERS."""
    from sb3_cher.controllers import CONTROLLERS

    policy = CONTROLLERS["jacobian"](gym.make(ENV_ID))
    assert isinstance(policy, JacobianController)
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (12,) and np.all(np.abs(action) <= 1.0)
