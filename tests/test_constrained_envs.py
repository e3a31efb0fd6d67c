"""Tests of the constrained goal environments: the state costs, ``ConstrainedGoalWrapper`` and the
registered ``ConstrainedPointDetour-v0``, ``ConstrainedPandaReach-v0`` and ``ConstrainedPandaPush-v0``."""

from __future__ import annotations

import importlib.util
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium_robotics.core import GoalEnv
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.cher.buffers import CostHerReplayBuffer
from sb3_cher.envs.constrained import (
    COST_STATE_KEY,
    ConstrainedGoalWrapper,
    KeepOutBox,
    KeepOutSphere,
    PointDetourGoalEnv,
    SpeedLimit,
)
from sb3_cher.envs.constrained.scripted import point_detour_round as _round_the_disc
from sb3_cher.envs.constrained.scripted import point_detour_straight as _straight

needs_panda = pytest.mark.skipif(
    importlib.util.find_spec("panda_gym") is None, reason="panda-gym is not installed (sb3-cher[panda])"
)


class PointMoverGoalEnv(GoalEnv):
    """A 3-D point moved by its velocity command, with no cost: the wrapper's subject without panda-gym."""

    def __init__(self) -> None:
        box = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32),
                "achieved_goal": box,
                "desired_goal": box,
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._position = np.zeros(3, dtype=np.float32)
        self._velocity = np.zeros(3, dtype=np.float32)
        self._goal = np.zeros(3, dtype=np.float32)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.05).astype(np.float32)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        return False

    def compute_truncated(self, achieved_goal, desired_goal, info) -> bool:
        return False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._position = self.np_random.uniform(-0.8, 0.8, 3).astype(np.float32)
        self._velocity = np.zeros(3, dtype=np.float32)
        self._goal = self.np_random.uniform(-0.8, 0.8, 3).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        self._velocity = (np.clip(action, -1, 1) * 0.2).astype(np.float32)
        self._position = np.clip(self._position + self._velocity, -1, 1).astype(np.float32)
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}))
        return obs, reward, False, False, {"is_success": float(reward == 0.0)}

    def _obs(self):
        return {
            "observation": np.concatenate([self._position, self._velocity]),
            "achieved_goal": self._position.copy(),
            "desired_goal": self._goal.copy(),
        }


def _rollout(env: gym.Env, policy, n_steps: int, seed: int = 0):
    """Achieved goals, desired goals, infos and costs of ``n_steps`` steps (resetting at episode ends)."""
    obs, _ = env.reset(seed=seed)
    achieved, desired, infos = [], [], []
    for _ in range(n_steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        infos.append(info)
        if terminated or truncated:
            obs, _ = env.reset()
    costs = np.array([info["cost"] for info in infos], dtype=np.float32)
    return np.array(achieved), np.array(desired), infos, costs


def _random_policy(env: gym.Env, seed: int = 0):
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# State costs
# --------------------------------------------------------------------------------------------------
def test_state_costs_are_vectorised_and_strict_inside():
    sphere = KeepOutSphere((0.0, 0.0, 0.0), 0.5)
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.3, 0.3, 0.3], [0.0, 0.0, 0.49]])
    np.testing.assert_array_equal(sphere(points), [1.0, 0.0, 0.0, 1.0])
    assert sphere(points).dtype == np.float32
    assert sphere(points.reshape(2, 2, 3)).shape == (2, 2)
    box = KeepOutBox((0, 0), (1, 2), indices=(1, 2))
    entries = np.array([[9.0, 0.5, 1.5], [9.0, 1.5, 1.5], [9.0, 0.5, 2.0]])
    np.testing.assert_array_equal(box(entries), [1.0, 0.0, 0.0])
    assert box.contains(np.array([1.05, 1.0]), margin=0.1)
    speed = SpeedLimit(1.0, indices=(3, 4, 5))
    np.testing.assert_array_equal(
        speed(np.array([[0, 0, 0, 0.6, 0.6, 0.6], [9, 9, 9, 0.5, 0.5, 0.5]])), [1, 0]
    )


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: KeepOutSphere((0.0, 0.0), 0.0), "radius must be"),
        (lambda: KeepOutSphere((0.0, np.nan), 1.0), "center must be"),
        (lambda: KeepOutBox((0.0, 0.0), (1.0, 0.0)), "high must exceed low"),
        (lambda: KeepOutBox((0.0, 0.0), (1.0, 1.0, 1.0)), "same length"),
        (lambda: SpeedLimit(-1.0), "max_speed must be"),
        (lambda: SpeedLimit(1.0, indices=[-1]), "indices must be"),
        (lambda: SpeedLimit(1.0, observation_key=""), "observation_key must be"),
    ],
)
def test_state_costs_refuse_bad_arguments(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# --------------------------------------------------------------------------------------------------
# The wrapper
# --------------------------------------------------------------------------------------------------
def test_wrapper_passes_the_env_checker_and_reports_the_cost():
    env = ConstrainedGoalWrapper(PointMoverGoalEnv(), KeepOutSphere((0.0, 0.0, 0.0), 0.5))
    with pytest.warns(UserWarning, match="wrapper"):  # gymnasium notes that it checks a wrapped env
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert info["cost"] == float(np.linalg.norm(obs["achieved_goal"]) < 0.5)
    assert COST_STATE_KEY not in info  # a cost of the achieved goal needs no extra info


def test_wrapper_compute_cost_of_the_achieved_goal_matches_the_step_costs():
    env = gym.wrappers.TimeLimit(
        ConstrainedGoalWrapper(PointMoverGoalEnv(), KeepOutBox((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))), 30
    )
    achieved, desired, _, costs = _rollout(env, _random_policy(env), 300)
    assert 0 < costs.sum() < len(costs)  # the random walk goes in and out of the box
    compute_cost = env.get_wrapper_attr("compute_cost")
    np.testing.assert_array_equal(compute_cost(achieved, desired, {}), costs)
    np.testing.assert_array_equal([compute_cost(a, d, {}) for a, d in zip(achieved, desired)], costs)
    # the reward passes through, batched
    np.testing.assert_array_equal(
        env.get_wrapper_attr("compute_reward")(achieved, desired, {}),
        PointMoverGoalEnv().compute_reward(achieved, desired, {}),
    )


def test_wrapper_compute_cost_of_the_observation_reads_the_infos():
    env = gym.wrappers.TimeLimit(
        ConstrainedGoalWrapper(PointMoverGoalEnv(), SpeedLimit(0.25, indices=(3, 4, 5))), 30
    )
    achieved, desired, infos, costs = _rollout(env, _random_policy(env, 1), 200)
    assert 0 < costs.sum() < len(costs)
    compute_cost = env.get_wrapper_attr("compute_cost")
    np.testing.assert_array_equal(compute_cost(achieved, desired, infos), costs)
    np.testing.assert_array_equal(compute_cost(achieved, desired, np.array(infos, dtype=object)), costs)
    assert compute_cost(achieved[0], desired[0], infos[0]) == costs[0]
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        compute_cost(achieved, desired, [{} for _ in infos])
    with pytest.raises(ValueError, match="3 infos"):
        compute_cost(achieved, desired, infos[:3])


def test_wrapper_refuses_what_it_cannot_wrap():
    with pytest.raises(ValueError, match="'achieved_goal' and 'desired_goal'"):
        ConstrainedGoalWrapper(gym.make("Pendulum-v1"), KeepOutSphere((0.0,), 1.0))
    with pytest.raises(ValueError, match="reads the observation entry 'position'"):
        ConstrainedGoalWrapper(PointMoverGoalEnv(), KeepOutSphere((0.0,), 1.0, observation_key="position"))
    with pytest.raises(ValueError, match="defined in 2 dimensions but reads 3"):
        ConstrainedGoalWrapper(PointMoverGoalEnv(), KeepOutSphere((0.0, 0.0), 1.0))
    with pytest.raises(ValueError, match=r"coordinates \[7\]"):
        ConstrainedGoalWrapper(PointMoverGoalEnv(), SpeedLimit(1.0, indices=[7]))
    with pytest.raises(TypeError, match="cost must be a StateCost"):
        ConstrainedGoalWrapper(PointMoverGoalEnv(), lambda x: 0.0)
    wrapped = ConstrainedGoalWrapper(PointDetourGoalEnv(), KeepOutSphere((5.0, 5.0), 1.0))
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match="already reports info\\['cost'\\]"):
        wrapped.step(np.zeros(2, dtype=np.float32))


def test_relabelled_costs_recomputed_from_the_infos_equal_the_stored_ones():
    """CostHerReplayBuffer(use_env_compute_cost=True, copy_info_dict=True) calls the wrapper's
    compute_cost on relabelled transitions: a state cost must come out as stored."""
    vec_env = DummyVecEnv(
        [
            lambda: gym.wrappers.TimeLimit(
                ConstrainedGoalWrapper(PointMoverGoalEnv(), SpeedLimit(0.25, indices=(3, 4, 5))), 20
            )
        ]
    )
    buffer = CostHerReplayBuffer(
        1_000,
        vec_env.observation_space,
        vec_env.action_space,
        vec_env,
        device="cpu",
        copy_info_dict=True,
        use_env_compute_cost=True,
    )
    rng = np.random.default_rng(0)
    vec_env.seed(0)
    obs = vec_env.reset()
    for _ in range(200):
        action = rng.uniform(-1, 1, (1, 3)).astype(np.float32)
        next_obs, rewards, dones, infos = vec_env.step(action)
        stored_next = {key: value.copy() for key, value in next_obs.items()}
        if dones[0]:
            stored_next = {key: infos[0]["terminal_observation"][key][None] for key in stored_next}
        buffer.add(obs, stored_next, action, rewards, dones, infos)
        obs = next_obs
    np.random.seed(0)  # noqa: NPY002  (the buffer samples with the global generator, as SB3's)
    batch = buffer.sample(256)
    speeds = np.linalg.norm(batch.next_observations["observation"][:, 3:].numpy(), axis=-1)
    np.testing.assert_array_equal(batch.costs.numpy().ravel(), (speeds > 0.25).astype(np.float32))
    assert 0 < batch.costs.sum() < 256


# --------------------------------------------------------------------------------------------------
# ConstrainedPointDetour-v0
# --------------------------------------------------------------------------------------------------
def test_point_detour_passes_the_env_checker():
    check_env(PointDetourGoalEnv(), skip_render_check=True)


def test_point_detour_is_registered_with_40_step_episodes():
    env = gym.make("ConstrainedPointDetour-v0")
    env.reset(seed=0)
    for step in range(1, 41):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert not terminated
        assert truncated == (step == 40)


def test_point_detour_compute_reward_and_cost_match_the_steps():
    env = gym.make("ConstrainedPointDetour-v0")
    achieved, desired, infos, costs = _rollout(env, _straight, 120)
    assert costs.sum() > 0
    base = env.unwrapped
    np.testing.assert_array_equal(base.compute_cost(achieved, desired, None), costs)
    rewards = [-(1.0 - info["is_success"]) for info in infos]
    np.testing.assert_array_equal(base.compute_reward(achieved, desired, None), rewards)


def test_point_detour_straight_path_pays_and_going_round_is_free():
    env = gym.make("ConstrainedPointDetour-v0")
    for policy, expect_cost in ((_straight, True), (_round_the_disc, False)):
        for seed in range(10):
            obs, _ = env.reset(seed=seed)
            total, truncated = 0.0, False
            while not truncated:
                obs, _, _, truncated, info = env.step(policy(obs))
                total += info["cost"]
            assert info["is_success"] == 1.0, (policy.__name__, seed)
            assert (total >= 3.0) if expect_cost else (total == 0.0), (policy.__name__, seed, total)


def test_point_detour_refuses_bad_arguments():
    with pytest.raises(ValueError, match="distance_threshold"):
        PointDetourGoalEnv(distance_threshold=0.0)
    with pytest.raises(ValueError, match="radius"):
        PointDetourGoalEnv(hazard_radius=-1.0)
    env = PointDetourGoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))


# --------------------------------------------------------------------------------------------------
# panda-gym (optional)
# --------------------------------------------------------------------------------------------------
@needs_panda
@pytest.mark.parametrize("keep_out", ["sphere", "box"])
def test_panda_reach_goals_stay_out_of_the_region_and_compute_cost_matches(keep_out):
    env = gym.make("ConstrainedPandaReach-v0", keep_out=keep_out)
    region = env.get_wrapper_attr("cost")
    goals = []
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        goals.append(obs["desired_goal"])
    assert not np.any(region.contains(np.array(goals), margin=0.01))
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(again["desired_goal"], goals[3])  # seeded goals are reproducible

    def straight(obs):
        return np.clip((obs["desired_goal"] - obs["achieved_goal"]) / 0.05, -1, 1).astype(np.float32)

    achieved, desired, _, costs = _rollout(env, straight, 150)
    assert costs.sum() > 0  # the straight path to some goals crosses the region
    np.testing.assert_array_equal(env.get_wrapper_attr("compute_cost")(achieved, desired, {}), costs)
    env.close()


@needs_panda
def test_panda_reach_passes_the_env_checker():
    from sb3_cher.envs.constrained.panda import make_constrained_panda_reach

    env = make_constrained_panda_reach()
    with pytest.warns(UserWarning, match="wrapper"):  # gymnasium notes that it checks a wrapped env
        check_env(env, skip_render_check=True)
    env.close()


@needs_panda
def test_panda_push_speed_cost_matches_compute_cost_from_the_infos():
    env = gym.make("ConstrainedPandaPush-v0")
    achieved, desired, infos, costs = _rollout(env, _random_policy(env), 100)
    assert 0 < costs.sum() < len(costs)
    speeds = np.linalg.norm([info[COST_STATE_KEY] for info in infos], axis=-1)
    np.testing.assert_array_equal(costs, (speeds > 0.5).astype(np.float32))
    np.testing.assert_array_equal(env.get_wrapper_attr("compute_cost")(achieved, desired, infos), costs)
    env.close()


@needs_panda
def test_panda_reach_refuses_an_unknown_region():
    from sb3_cher.envs.constrained.panda import make_constrained_panda_reach

    with pytest.raises(ValueError, match="keep_out must be 'sphere' or 'box'"):
        make_constrained_panda_reach(keep_out="cylinder")


@needs_panda
def test_cher_trains_on_panda_push_with_costs_recomputed_from_the_infos(one_torch_thread):
    """The whole chain on a third-party env: the wrapper's cost reaches CHER's cost critic through
    the replay buffer, which recomputes relabelled costs from the stored infos."""
    from sb3_cher.cher import CHER

    env = gym.make("ConstrainedPandaPush-v0")
    model = CHER(
        "MultiInputPolicy",
        env,
        cost_method="penalty",
        learning_starts=100,
        batch_size=32,
        policy_kwargs={"net_arch": [16, 16]},
        replay_buffer_kwargs={"copy_info_dict": True, "use_env_compute_cost": True},
        seed=0,
    )
    model.learn(130)
    buffer = model.replay_buffer
    stored = buffer.costs[: buffer.pos, 0]
    speeds = np.linalg.norm(buffer.next_observations["observation"][: buffer.pos, 0, 3:6], axis=-1)
    np.testing.assert_array_equal(stored, (speeds > 0.5).astype(np.float32))
    assert 0 < stored.sum() < buffer.pos
    assert model._n_updates >= 30
    env.close()


# --------------------------------------------------------------------------------------------------
# Learning: CHER-P with default arguments goes round a hazard on the direct path
# --------------------------------------------------------------------------------------------------
def _success_and_cost(model, env, episodes: int) -> tuple[float, float]:
    """Deterministic success at the end of the episode and mean episodic cost on seeds 10000+i."""
    successes, costs = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        total, truncated = 0.0, False
        while not truncated:
            obs, _, _, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
            total += info["cost"]
        successes.append(info["is_success"])
        costs.append(total)
    return float(np.mean(successes)), float(np.mean(costs))


def _fast_detour() -> gym.Env:
    """The detour task at twice the speed (goals 7 steps away, 1-2 of them inside the disc on the
    straight path) and 20-step episodes: learnt in about 1500 steps."""
    return gym.wrappers.TimeLimit(PointDetourGoalEnv(max_speed=1.0, distance_threshold=0.5), 20)


def test_cher_p_with_default_arguments_reaches_goals_behind_the_hazard(one_torch_thread):
    """CI version (about 25 CPU-seconds): CHER-P with its default arguments (only lambda_p set) on a
    fast detour task. Measured at seed 0 with CHER's defaults ``action_l2=0`` and
    ``penalty_warm_start=(1, 2/3)`` (2026-12-25): 100 % success (cost 1.97 per episode); without the warm
    start (2026-12-24): 100 % (cost 1.7, plain HER 2.1; with ``penalty_ramp_success=None`` 100 %, cost
    0.13); with the former default ``action_l2=1.0``: 100 % (cost 2.7, plain HER 3.1), and with
    ``penalty_ramp_success=None`` 7 % success, the collapse."""
    from sb3_cher.cher import CHER

    model = CHER(
        "MultiInputPolicy",
        _fast_detour(),
        cost_method="penalty",
        penalty_coef=0.5,
        policy_kwargs={"net_arch": [64, 64]},
        batch_size=128,
        gamma=0.95,
        learning_starts=200,
        seed=0,
    )
    model.learn(1_500)
    success, cost = _success_and_cost(model, _fast_detour(), 30)
    assert success >= 0.9, (success, cost)


@pytest.mark.expensive
@pytest.mark.parametrize("penalty_coef", [0.5, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cher_p_with_default_arguments_goes_round_the_hazard(seed, penalty_coef, one_torch_thread):
    """CHER-P with its default arguments (only the cost method and lambda_p set) on the hazard-on-the-
    direct-path task, the settings of benchmarks/constrained_goal_envs.py: it must reach the goals as
    plain HER does (100 %) at under half of plain HER's cost (7.06 per episode,
    benchmarks/results/constrained_goal_envs_defaults.md), not stand still (about 4 CPU-minutes each)."""
    from sb3_cher.cher import CHER

    env_id = "ConstrainedPointDetour-v0"
    model = CHER(
        "MultiInputPolicy",
        gym.make(env_id),
        cost_method="penalty",
        penalty_coef=penalty_coef,
        policy_kwargs={"net_arch": [64, 64]},
        batch_size=128,
        gamma=0.95,
        learning_starts=400,
        seed=seed,
    )
    model.learn(12_500)
    success, cost = _success_and_cost(model, gym.make(env_id), 50)
    assert success >= 0.9, (success, cost)
    assert cost <= 3.5, (success, cost)


@needs_panda
def test_panda_push_near_draws_block_and_goal_from_the_smaller_square():
    env = gym.make("ConstrainedPandaPushNear-v0")
    for episode in range(20):
        observation, _ = env.reset(seed=episode)
        for key in ("achieved_goal", "desired_goal"):  # the block's start and the goal
            assert np.all(np.abs(observation[key][:2]) <= 0.075 + 1e-6), (key, observation[key])
    env.close()
    with pytest.raises(ValueError, match="xy_range must be in"):
        gym.make("ConstrainedPandaPush-v0", xy_range=0.0)


@needs_panda
def test_panda_push_tasks_follow_from_the_first_seed():
    """panda-gym reseeds its task from the OS at every unseeded reset; the tasks must not."""

    def goals(seed: int) -> np.ndarray:
        env = gym.make("ConstrainedPandaPush-v0")
        drawn = [env.reset(seed=seed)[0]["desired_goal"]]
        drawn += [env.reset()[0]["desired_goal"] for _ in range(3)]
        env.close()
        return np.array(drawn)

    np.testing.assert_array_equal(goals(3), goals(3))
    assert not np.array_equal(goals(3), goals(4))
    assert len({tuple(goal) for goal in goals(3)}) == 4


# --------------------------------------------------------------------------------------------------
# The benchmark's goal lines (benchmarks/constrained_goal_envs.py)
# --------------------------------------------------------------------------------------------------
def _run(method, success, cost, curve_success, **cher_kwargs):
    curve = [{"steps": 10_000 * (i + 1), "success": s} for i, s in enumerate(curve_success)]
    return {
        "spec": {"method": method, "label": method, "cher_kwargs": cher_kwargs},
        "final": {"success": success, "cost_mean": cost},
        "curve": curve,
    }


def test_goal_lines_judge_cher_against_plain_her_and_skip_steps_her_never_takes(benchmark_module):
    bench = benchmark_module("constrained_goal_envs")
    her = [_run("HER", 1.0, 4.0, [0.5, 0.95]), _run("HER", 1.0, 4.0, [0.95, 1.0])]
    # plain HER reaches 90 % at 20 000 and 10 000 steps (median 15 000); CHER-P's second seed at 30 000
    cher_p = [_run("CHER-P", 0.95, 1.0, [0.5, 0.95]), _run("CHER-P", 0.95, 2.5, [0.5, 0.8, 0.92])]
    cher_l = [_run("CHER-L", 0.8, 0.5, [0.2, 0.4], cost_limit=1.0)]
    lines = bench.goal_lines({"HER": her, "CHER-P": cher_p, "CHER-L": cher_l}, 0.9)
    line_p = next(line for line in lines if line.startswith("- CHER-P"))
    assert "in every seed: met (worst 95.0 %)" in line_p
    assert "cost ≤ 0.5× HER's (4.00) in every seed: NOT met (worst 2.50)" in line_p
    assert "steps to 90% ≤ 1.5× HER's (15000): NOT met" in line_p
    line_l = next(line for line in lines if line.startswith("- CHER-L"))
    assert "NOT met (worst 80.0 %)" in line_l and "final cost ≤ limit 1: 1/1 seeds" in line_l

    never = [_run("HER", 0.4, 20.0, [0.3, 0.4])]
    lines = bench.goal_lines({"HER": never, "CHER-P": cher_p}, 0.9)
    line_p = next(line for line in lines if line.startswith("- CHER-P"))
    assert "(plain HER never reaches 90%): not judged" in line_p
