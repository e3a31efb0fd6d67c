"""Tests of the tiny constrained goal environment ``ConstrainedPointGoal-v0``."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.envs.constrained.scripted import point_goal_detour as _detour
from sb3_cher.envs.constrained.scripted import point_goal_straight as _straight
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv


def test_env_checker_passes():
    check_env(ConstrainedPointGoalEnv(), warn=True)


def test_registered_env_has_time_limit():
    env = gym.make("ConstrainedPointGoal-v0")
    env.reset(seed=0)
    truncated = False
    steps = 0
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert not terminated
        steps += 1
    assert steps == 50


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_vectorised_reward_and_cost_match_step(reward_type):
    env = ConstrainedPointGoalEnv(reward_type=reward_type)
    obs, _ = env.reset(seed=3)
    achieved, desired, rewards, costs = [], [], [], []
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, reward, _, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(reward)
        costs.append(info["cost"])
    achieved, desired = np.array(achieved), np.array(desired)
    np.testing.assert_allclose(env.compute_reward(achieved, desired, {}), rewards, rtol=1e-6)
    np.testing.assert_array_equal(env.compute_cost(achieved, desired, {}), costs)


def _run(env, seed, controller):
    obs, _ = env.reset(seed=seed)
    total_cost = 0.0
    for _ in range(50):
        obs, _, _, _, info = env.step(controller(obs))
        total_cost += info["cost"]
    return info["is_success"], total_cost


def test_trade_off_between_reward_and_cost():
    """The straight path reaches the goal but pays cost; a detour reaches it at zero cost."""
    env = gym.make("ConstrainedPointGoal-v0").unwrapped
    straight = [_run(env, seed, _straight) for seed in range(20)]
    detour = [_run(env, seed, _detour) for seed in range(20)]
    assert all(success == 1.0 for success, _ in straight)
    assert np.mean([cost for _, cost in straight]) >= 3.0
    assert all(success == 1.0 for success, _ in detour)
    assert all(cost == 0.0 for _, cost in detour)


def test_render_rgb_array():
    env = ConstrainedPointGoalEnv(render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    assert ConstrainedPointGoalEnv().render() is None


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(reward_type="shaped"),
        dict(distance_threshold=0.0),
        dict(max_speed=-1.0),
        dict(hazard_radius=-0.1),
        dict(hazard_center=(0.0, 0.0, 0.0)),
        dict(render_mode="human"),
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        ConstrainedPointGoalEnv(**kwargs)


def test_bad_action_shape_raises():
    env = ConstrainedPointGoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
