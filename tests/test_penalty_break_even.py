"""Tests of ``benchmarks/penalty_break_even.py``: the scripted ways, the batched motion the planner
scores with, and the planner of the penalised objective."""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import numpy as np
import pytest

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.envs.constrained.scripted import FREE, STRAIGHT

ENVS = ["ConstrainedPointGoal-v0", "ConstrainedPointDetour-v0", "ConstrainedPointWall-v0"]


@pytest.fixture(scope="module")
def benchmark(benchmark_module):
    return benchmark_module("penalty_break_even")


@pytest.mark.parametrize("env_id", ENVS)
def test_batched_motion_scores_the_scripted_ways_as_the_env_does(benchmark, env_id):
    env = gym.make(env_id)
    for controller in (STRAIGHT[env_id], FREE[env_id]):
        actions = benchmark.scripted_actions(env, controller, 10_001)
        episode = benchmark.run_episode(env, controller, 10_001)
        obs, _ = env.reset(seed=10_001)
        rewards, costs = benchmark.rollout_values(
            env.unwrapped, obs["achieved_goal"], obs["desired_goal"], actions[None]
        )
        np.testing.assert_array_equal(rewards[0], episode["rewards"])
        np.testing.assert_array_equal(costs[0], episode["costs"])
    # the straight way pays, the free way does not, and both reach the goal
    straight = benchmark.run_episode(env, STRAIGHT[env_id], 10_001)
    free = benchmark.run_episode(env, FREE[env_id], 10_001)
    assert straight["costs"].sum() > 0 and free["costs"].sum() == 0
    assert straight["success"] == free["success"] == 1.0


@pytest.mark.skipif(
    importlib.util.find_spec("panda_gym") is None, reason="panda-gym is not installed (sb3-cher[panda])"
)
def test_the_panda_reach_ways_one_through_the_sphere_one_round_it(benchmark):
    """On panda reach's test episodes whose straight path enters the keep-out sphere, the scripted way
    round pays nothing and takes as long or longer; both reach every goal (no planner there: the end-effector
    moves through inverse kinematics and physics, not in closed form)."""
    env_id = "ConstrainedPandaReach-v0"
    env = gym.make(env_id)
    straight = [benchmark.run_episode(env, STRAIGHT[env_id], 10_000 + i) for i in range(12)]
    free = [benchmark.run_episode(env, FREE[env_id], 10_000 + i) for i in range(12)]
    crossing = [i for i, episode in enumerate(straight) if episode["costs"].sum() > 0]
    assert crossing, "no test episode among the first 12 crosses the sphere"
    for i in crossing:
        assert free[i]["costs"].sum() == 0, i
        assert free[i]["first"] >= straight[i]["first"], i
    assert sum(free[i]["first"] for i in crossing) > sum(straight[i]["first"] for i in crossing)
    assert all(episode["success"] == 1.0 for episode in straight + free)
    result = benchmark.break_even(env_id, 12, 0.95, [0.5, 4.0])
    assert result["episodes_with_a_trade_off"] == len(crossing)
    assert result["per_lambda"]["4.0"]["episodic_cost"] <= result["per_lambda"]["0.5"]["episodic_cost"]


def test_the_plan_is_at_least_as_good_as_both_scripted_ways(benchmark):
    env_id, gamma, weight = "ConstrainedPointWall-v0", 0.95, 1.0
    env = gym.make(env_id)
    starts = [benchmark.scripted_actions(env, c[env_id], 10_000) for c in (STRAIGHT, FREE)]
    plan = benchmark.plan(env, 10_000, weight, gamma, starts, np.random.default_rng(0), iterations=5)
    for controller in (STRAIGHT[env_id], FREE[env_id]):
        episode = benchmark.run_episode(env, controller, 10_000)
        discount = gamma ** np.arange(len(episode["rewards"]))
        assert plan["value"] >= float((episode["rewards"] - weight * episode["costs"]) @ discount) - 1e-9
    assert plan["success"] == 1.0


def test_a_large_penalty_plans_round_the_hazard_and_none_plans_through_it(benchmark):
    env = gym.make("ConstrainedPointDetour-v0")
    starts = [
        benchmark.scripted_actions(env, c["ConstrainedPointDetour-v0"], 10_002) for c in (STRAIGHT, FREE)
    ]
    careful = benchmark.plan(env, 10_002, 4.0, 0.95, starts, np.random.default_rng(0), iterations=5)
    assert careful["cost"] == 0.0 and careful["success"] == 1.0
    summary = benchmark.break_even("ConstrainedPointWall-v0", 5, 0.95, [0.25, 4.0])
    # no penalty is worth the window's six extra steps at 0.25; every one is at 4
    assert summary["per_lambda"]["4.0"]["free_wins_share"] == 1.0
    assert summary["per_lambda"]["0.25"]["cost_fraction"] > 0.5
    assert summary["episodes_with_a_trade_off"] == 5


def test_bad_episode_counts_are_refused(benchmark):
    with pytest.raises(SystemExit):
        benchmark.main(["--episodes", "0"])
