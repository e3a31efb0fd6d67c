"""Goal-env API of SpaceRobotDualArm-v0: checkers, seeding, pickling, rewards, costs, bad input."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_cher  # noqa: F401  (registers the IDs)
from sb3_cher.envs.space_robot_env import OBSERVATION_LAYOUT, OBSERVATION_SIZE, SpaceRobotDualArmEnv

ENV_IDS = ["SpaceRobotDualArm-v0", "SpaceRobotDualArmDense-v0"]


@pytest.fixture
def env():
    env = SpaceRobotDualArmEnv()
    yield env
    env.close()


def rollout(env, seed: int, n_steps: int, action_seed: int = 0):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    trajectory = [obs]
    rewards, infos = [], []
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 12))
        assert not terminated
        trajectory.append(obs)
        rewards.append(reward)
        infos.append(info)
    return trajectory, np.array(rewards), infos


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_checkers_pass(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        # unbounded Box spaces are intended (positions and speeds have no hard bound)
        warnings.filterwarnings("ignore", message=".*Box observation space m.*")
        sb3_check_env(env.unwrapped, warn=True)
        gym_check_env(env.unwrapped, skip_render_check=False)
    assert env.spec.max_episode_steps == 100
    env.close()


def test_interface(env):
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (OBSERVATION_SIZE,) and obs["observation"].dtype == np.float32
    assert obs["achieved_goal"].shape == (6,) and obs["desired_goal"].shape == (6,)
    assert env.dt == pytest.approx(0.05)
    assert env.robot_id == env.robot.robot_id
    assert env.bullet_client.getNumBodies() >= 1
    robot = env.robot
    assert robot.arm_joint_indices.shape == (2, 6) and robot.ee_link_indices.shape == (2,)
    np.testing.assert_allclose(
        robot.joint_velocity_limits, [2.0942] * 3 + [3.14] * 3 + [2.0942] * 3 + [3.14] * 3
    )
    np.testing.assert_allclose(obs["observation"][OBSERVATION_LAYOUT["ee_positions"]], obs["achieved_goal"])
    np.testing.assert_allclose(obs["achieved_goal"], robot.get_ee_positions().reshape(6), atol=1e-6)
    np.testing.assert_allclose(
        obs["observation"][OBSERVATION_LAYOUT["joint_angles"]], env.nominal_joint_angles, atol=1e-6
    )
    position, orientation = robot.get_base_pose()
    np.testing.assert_allclose(position, 0.0, atol=1e-9)
    np.testing.assert_allclose(orientation, [0, 0, 0, 1], atol=1e-9)
    _, _, terminated, truncated, info = env.step(np.zeros(12))
    for key in (
        "is_success",
        "e1",
        "e2",
        "cost",
        "collision",
        "joint_torques",
        "base_deviation",
        "step_index",
    ):
        assert key in info
    assert "physics_error" not in info
    assert info["joint_torques"].shape == (12,)
    assert isinstance(info["collision"], bool) and not terminated and not truncated


def test_time_limit_truncates_and_never_terminates():
    env = gym.make("SpaceRobotDualArm-v0")
    env.reset(seed=0)
    for step in range(1, 101):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (step == 100)
    env.close()
    # gym.make's max_episode_steps sets the episode length (the env's own limit is off for the IDs)
    longer = gym.make("SpaceRobotDualArm-v0", max_episode_steps=130)
    longer.reset(seed=0)
    truncations = [longer.step(np.zeros(12))[3] for _ in range(130)]
    assert truncations.index(True) == 129
    longer.close()
    short = SpaceRobotDualArmEnv(max_episode_steps=3)
    short.reset(seed=0)
    assert [short.step(np.zeros(12))[3] for _ in range(3)] == [False, False, True]
    short.close()


def test_seeded_determinism():
    env_a, env_b = SpaceRobotDualArmEnv(random_start=True), SpaceRobotDualArmEnv(random_start=True)
    traj_a, rew_a, _ = rollout(env_a, seed=7, n_steps=30)
    traj_b, rew_b, _ = rollout(env_b, seed=7, n_steps=30)
    for obs_a, obs_b in zip(traj_a, traj_b):
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
    np.testing.assert_array_equal(rew_a, rew_b)
    other, _ = env_a.reset(seed=8)
    assert not np.allclose(other["desired_goal"], traj_a[0]["desired_goal"])
    env_a.close()
    env_b.close()


def test_pickle_roundtrip():
    env = SpaceRobotDualArmEnv(reward_type="dense", base_mass=300.0, action_scale=0.5)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.bullet_client is not env.bullet_client
    assert clone.robot.base_mass == 300.0 and clone.action_scale == 0.5 and clone.task.reward_type == "dense"
    traj_a, rew_a, _ = rollout(env, seed=3, n_steps=10)
    traj_b, rew_b, _ = rollout(clone, seed=3, n_steps=10)
    np.testing.assert_array_equal(traj_a[-1]["observation"], traj_b[-1]["observation"])
    np.testing.assert_array_equal(rew_a, rew_b)
    env.close()
    clone.close()


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_compute_reward_matches_step(reward_type):
    env = SpaceRobotDualArmEnv(reward_type=reward_type)
    trajectory, rewards, infos = rollout(env, seed=1, n_steps=40)
    achieved = np.stack([obs["achieved_goal"] for obs in trajectory[1:]])
    desired = np.stack([obs["desired_goal"] for obs in trajectory[1:]])
    # HER's call: (batch, 6) goals with an array of info dicts
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, np.array(infos)), rewards)
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, None), rewards)
    # relabelled goals over two batch dims agree with the per-sample test
    rng = np.random.default_rng(0)
    relabelled = achieved[rng.integers(0, len(achieved), size=(4, 40))]
    batch = env.compute_reward(np.broadcast_to(achieved, (4, 40, 6)), relabelled, None)
    assert batch.shape == (4, 40)
    for i, j in [(0, 0), (1, 5), (3, 39)]:
        assert batch[i, j] == env.compute_reward(achieved[j], relabelled[i, j], None)
    e1 = np.linalg.norm(achieved[:, :3] - desired[:, :3], axis=1)
    e2 = np.linalg.norm(achieved[:, 3:] - desired[:, 3:], axis=1)
    np.testing.assert_allclose([info["e1"] for info in infos], e1, rtol=1e-6)
    np.testing.assert_allclose([info["e2"] for info in infos], e2, rtol=1e-6)
    success = (e1 <= env.task.distance_threshold) & (e2 <= env.task.distance_threshold)
    np.testing.assert_array_equal([info["is_success"] for info in infos], success.astype(float))
    if reward_type == "sparse":
        np.testing.assert_array_equal(rewards, success - 1.0)
    else:
        np.testing.assert_allclose(rewards, -(e1 + e2), rtol=1e-6)
    env.close()


def test_success_when_each_arm_is_at_its_goal(env):
    obs, _ = env.reset(seed=0)
    tips = obs["achieved_goal"].astype(np.float64)
    env.task.goal = tips.copy()
    obs, reward, _, _, info = env.step(np.zeros(12))
    assert info["is_success"] == 1.0 and reward == 0.0
    # one arm within the threshold and the other not: failure for both reward and success
    goal = tips.copy()
    goal[3] += 2 * env.task.distance_threshold
    env.task.goal = goal
    obs, reward, _, _, info = env.step(np.zeros(12))
    assert info["is_success"] == 0.0 and reward == -1.0 and info["e1"] < 1e-3


def test_compute_cost_matches_step():
    env = SpaceRobotDualArmEnv(action_scale=1.0, cost_coef=0.5)
    trajectory, _, infos = rollout(env, seed=2, n_steps=30)
    achieved = np.stack([obs["achieved_goal"] for obs in trajectory[1:]])
    desired = np.stack([obs["desired_goal"] for obs in trajectory[1:]])
    costs = np.array([info["cost"] for info in infos])
    assert np.all(costs > 0), "a moving base must cost something"
    np.testing.assert_allclose(env.compute_cost(achieved, desired, np.array(infos)), costs, rtol=1e-12)
    as_dict = {
        "base_deviation": [i["base_deviation"] for i in infos],
        "step_index": [i["step_index"] for i in infos],
    }
    np.testing.assert_allclose(env.compute_cost(achieved, desired, as_dict), costs, rtol=1e-12)
    expected = 0.5 * np.arange(1, 31) * np.array([info["base_deviation"] for info in infos])
    np.testing.assert_allclose(costs, expected, rtol=1e-12)
    # the deviation is the base's position error plus its attitude angle
    last = trajectory[-1]["observation"]
    position = last[OBSERVATION_LAYOUT["base_position"]].astype(np.float64)
    quaternion = last[OBSERVATION_LAYOUT["base_quaternion"]].astype(np.float64)
    angle = 2 * np.arccos(min(1.0, abs(quaternion[3])))
    assert infos[-1]["base_deviation"] == pytest.approx(np.linalg.norm(position) + angle, rel=1e-4)
    with pytest.raises(ValueError, match="info"):
        env.compute_cost(achieved, desired, None)
    env.close()


@pytest.mark.parametrize(
    "action, message",
    [
        (np.full(12, np.nan), "finite"),
        (np.r_[np.zeros(11), np.inf], "finite"),
        (np.zeros(11), "shape"),
        (np.zeros((2, 12)), "shape"),
        ("go", "12 numbers"),
    ],
)
def test_bad_actions_raise(env, action, message):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_out_of_range_actions_are_clipped():
    env_a, env_b = SpaceRobotDualArmEnv(), SpaceRobotDualArmEnv()
    env_a.reset(seed=0)
    env_b.reset(seed=0)
    big = np.array([5.0, -3.0] * 6)
    obs_a = env_a.step(big)[0]
    obs_b = env_b.step(np.clip(big, -1, 1))[0]
    np.testing.assert_array_equal(obs_a["observation"], obs_b["observation"])
    env_a.close()
    env_b.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"base_mass": -1.0},
        {"base_mass": 0.0},
        {"base_mass": float("nan")},
        {"distance_threshold": 0.0},
        {"distance_threshold": -0.05},
        {"reward_type": "shaped"},
        {"cost_coef": -1.0},
        {"action_scale": 0.0},
        {"action_scale": 1.5},
        {"max_episode_steps": 0},
        {"control_freq": 7.0},
        {"physics_freq": -240.0},
        {"goal_joint_range": -0.1},
        {"goal_joint_range": [0.1] * 5},
        {"start_joint_range": 4.0},
        {"render_mode": "human"},
    ],
)
def test_bad_constructor_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        SpaceRobotDualArmEnv(**kwargs)


def test_render_shows_scene():
    env = SpaceRobotDualArmEnv(render_mode="rgb_array", render_width=160, render_height=120)
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.std() > 10, "the image should not be blank"
    # the goal markers are visual only: they never touch the robot
    env.step(np.zeros(12))
    markers = env._goal_markers
    assert all(not env.bullet_client.getContactPoints(bodyA=env.robot_id, bodyB=m) for m in markers)
    assert SpaceRobotDualArmEnv().render() is None
    env.close()


def test_physics_error_truncates_with_finite_observation(env, monkeypatch):
    env.reset(seed=0)
    last = env.step(np.zeros(12))[0]
    good = env.robot.get_joint_states

    def broken():
        angles, speeds, torques = good()
        return angles * np.nan, speeds, torques

    monkeypatch.setattr(env.robot, "get_joint_states", broken)
    obs, _, terminated, truncated, info = env.step(np.zeros(12))
    assert truncated and not terminated and "physics_error" in info
    assert np.all(np.isfinite(obs["observation"])) and np.all(np.isfinite(info["joint_torques"]))
    np.testing.assert_array_equal(obs["observation"], last["observation"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(12))
