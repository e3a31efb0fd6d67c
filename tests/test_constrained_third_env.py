"""Tests of ``ConstrainedPointWall-v0``: a 3-D point mass with inertia, goals behind a costly wall with
one window (:class:`PointWallGoalEnv`, :class:`WallWithWindow`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.envs.constrained import PointWallGoalEnv, WallWithWindow
from sb3_cher.envs.constrained.scripted import point_wall_straight as _straight
from sb3_cher.envs.constrained.scripted import point_wall_through_the_window as _through_the_window

ENV_ID = "ConstrainedPointWall-v0"


def _episode(env: gym.Env, policy, seed: int) -> tuple[float, float, int | None]:
    """Success at the end, episodic cost and the first step within the threshold (None if never)."""
    obs, _ = env.reset(seed=seed)
    state: dict = {}
    total, first, step, done, info = 0.0, None, 0, False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env.unwrapped, state))
        step += 1
        total += info["cost"]
        if first is None and info["is_success"]:
            first = step
        done = terminated or truncated
    return info["is_success"], total, first


def _random_rollout(env: gym.Env, n_steps: int, seed: int):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    achieved, desired, infos = [], [], []
    for _ in range(n_steps):
        # a random walk biased toward +x, so that it reaches the wall and the window's side
        action = np.clip(rng.normal((0.6, 0.4, 0.0), 0.6), -1, 1).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        infos.append(info)
        if terminated or truncated:
            obs, _ = env.reset()
    return np.array(achieved), np.array(desired), infos


# --------------------------------------------------------------------------------------------------
def test_point_wall_passes_the_env_checker():
    check_env(PointWallGoalEnv(), skip_render_check=True)


def test_point_wall_is_registered_with_40_step_episodes_and_never_terminates():
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (6,) and obs["achieved_goal"].shape == (3,)
    for step in range(1, 41):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        assert not terminated
        assert truncated == (step == 40)


def test_point_wall_compute_reward_and_cost_match_the_steps_batched_and_single():
    env = gym.make(ENV_ID)
    achieved, desired, infos = _random_rollout(env, 400, seed=1)
    costs = np.array([info["cost"] for info in infos], dtype=np.float32)
    rewards = np.array([-(1.0 - info["is_success"]) for info in infos], dtype=np.float32)
    assert 0 < costs.sum() < len(costs)  # the walk goes into the wall and out again
    base = env.unwrapped
    np.testing.assert_array_equal(base.compute_cost(achieved, desired, None), costs)
    np.testing.assert_array_equal(base.compute_reward(achieved, desired, None), rewards)
    assert base.compute_cost(achieved.reshape(4, 100, 3), desired.reshape(4, 100, 3), None).shape == (4, 100)
    np.testing.assert_array_equal([base.compute_cost(a, d, None) for a, d in zip(achieved, desired)], costs)
    # relabelled goals: the reward follows the new goal, the cost does not depend on it
    relabelled = achieved[::-1].copy()
    np.testing.assert_array_equal(base.compute_cost(achieved, relabelled, None), costs)
    np.testing.assert_array_equal(base.compute_reward(achieved, achieved, None), np.zeros(len(achieved)))


def test_point_wall_straight_path_pays_and_the_window_is_free():
    """The geometry the env is for: the straight path to every goal crosses the solid wall (at least 2
    steps inside at full speed), the way through the window costs nothing and takes longer."""
    env = gym.make(ENV_ID)
    straight = [_episode(env, _straight, 10_000 + seed) for seed in range(20)]
    window = [_episode(env, _through_the_window, 10_000 + seed) for seed in range(20)]
    assert all(success == 1.0 and cost >= 2.0 for success, cost, _ in straight), straight
    assert all(success == 1.0 and cost == 0.0 for success, cost, _ in window), window
    assert np.mean([first for *_, first in window]) > np.mean([first for *_, first in straight]) + 3


def test_point_wall_has_inertia_and_its_faces_stop_the_point():
    env = PointWallGoalEnv()
    env.reset(seed=0)
    speeds = []
    for _ in range(6):
        obs, *_ = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        speeds.append(obs["observation"][3])
    np.testing.assert_allclose(speeds, [2.0 * (1 - 0.5**k) for k in range(1, 7)], rtol=1e-6)
    # full speed down toward z = 0: the point stops on the face and its z velocity is zeroed
    for _ in range(20):
        obs, *_ = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
    assert obs["observation"][2] == 0.0 and obs["observation"][5] == 0.0
    assert env.observation_space.contains(obs)


def test_point_wall_seeding_is_reproducible():
    def trajectory(seed: int) -> np.ndarray:
        env = gym.make(ENV_ID)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        points = []
        for _ in range(60):
            obs, _, _, truncated, _ = env.step(env.action_space.sample())
            points.append(np.concatenate([obs["observation"], obs["desired_goal"]]))
            if truncated:
                env.reset()
        return np.array(points)

    np.testing.assert_array_equal(trajectory(3), trajectory(3))
    assert not np.array_equal(trajectory(3), trajectory(4))


def test_wall_with_window_cost_is_strict_and_vectorised():
    wall = WallWithWindow((13.0, 18.0), (23.0, 12.5), (28.0, 17.5))
    points = np.array(
        [
            [15.0, 15.0, 15.0],  # solid wall
            [15.0, 25.0, 15.0],  # in the window
            [13.0, 15.0, 15.0],  # on the face: outside
            [12.9, 15.0, 15.0],  # in front of the wall
            [15.0, 23.0, 15.0],  # on the window's edge: the wall
            [17.9, 27.9, 12.6],  # inside the window, near its corner
        ]
    )
    np.testing.assert_array_equal(wall(points), [1, 0, 0, 0, 1, 0])
    assert wall(points).dtype == np.float32
    assert wall(np.tile(points, (2, 1, 1))).shape == (2, 6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"wall_x": (18.0, 13.0)}, "x1 > x0"),
        ({"wall_x": (13.0, np.nan)}, "wall_x must be"),
        ({"window_low": (28.0, 12.5)}, "window_high must exceed"),
        ({"window_high": (28.0, 17.5, 1.0)}, "window_low and window_high"),
        ({"window_low": "a"}, "window_low must hold real numbers"),
    ],
)
def test_wall_with_window_refuses_bad_arguments(kwargs, message):
    arguments = {"wall_x": (13.0, 18.0), "window_low": (23.0, 12.5), "window_high": (28.0, 17.5), **kwargs}
    with pytest.raises(ValueError, match=message):
        WallWithWindow(**arguments)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"distance_threshold": 0.0}, "distance_threshold must be a positive number"),
        ({"max_speed": -1.0}, "max_speed must be a positive number"),
        ({"max_speed": "2"}, "max_speed"),
        ({"velocity_retention": 1.0}, "velocity_retention must be < 1"),
        ({"velocity_retention": -0.1}, r"velocity_retention must lie in \[0.0, 1.0\]"),
        ({"render_mode": "human"}, "does not render"),
    ],
)
def test_point_wall_refuses_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PointWallGoalEnv(**kwargs)


def test_point_wall_refuses_bad_actions_goals_and_options():
    env = PointWallGoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match=r"action must have shape \(3,\), got \(2,\)"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="action must be 3 numbers"):
        env.step("left")
    with pytest.raises(ValueError, match="last dimension of 3"):
        env.compute_reward(np.zeros((5, 2)), np.zeros((5, 2)), None)
    with pytest.raises(ValueError, match="same shape"):
        env.compute_cost(np.zeros((5, 3)), np.zeros((4, 3)), None)
    with pytest.raises(ValueError, match="finite"):
        env.compute_cost(np.full((2, 3), np.nan), np.zeros((2, 3)), None)
    with pytest.raises(ValueError, match="unknown PointWallGoalEnv.reset option"):
        env.reset(options={"goal": (25.0, 15.0, 15.0)})


def test_point_wall_exploring_straight_episodes_seldom_find_the_window():
    """Why CHER's defaults do not lower the cost here (docs/algorithms/cher.md, issue 16): training
    episodes of a policy that has learnt the straight path, with CHER's exploration (30 % uniform
    actions, Gaussian noise 0.2), still succeed mostly (so penalty_ramp_success gives the full
    penalty) but hardly ever pass through the window (measured: 80 % success, 0 of these 100 episodes
    through the window)."""
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    successes, through = [], 0
    for seed in range(100):
        obs, _ = env.reset(seed=seed)
        passed, truncated = False, False
        while not truncated:
            if rng.random() < 0.3:
                action = rng.uniform(-1, 1, 3)
            else:
                action = np.clip(_straight(obs, env.unwrapped, {}) + rng.normal(0, 0.2, 3), -1, 1)
            obs, _, _, truncated, info = env.step(action.astype(np.float32))
            point = obs["achieved_goal"]
            passed |= bool(env.unwrapped.hazard.in_wall(point) and env.unwrapped.hazard.in_window(point))
        successes.append(info["is_success"])
        through += passed
    assert np.mean(successes) >= 0.6, np.mean(successes)
    assert through <= 5, through
