"""Tests of ``CostHerReplayBuffer``: costs stored, kept or recomputed on relabelling, pickled."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_cher  # noqa: F401
from sb3_cher.cher.buffers import CostDictReplayBufferSamples, CostHerReplayBuffer
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv


class GoalCostFromInfoEnv(ConstrainedPointGoalEnv):
    """The point env without ``compute_cost``: costs can only come from ``info['cost']``."""

    @property
    def compute_cost(self):
        raise AttributeError("this env has no compute_cost")

    def _get_info(self):
        inside = np.linalg.norm(self._position - self.hazard_center) < self.hazard_radius
        distance = float(np.linalg.norm(self._position - self._goal))
        return {"cost": float(inside), "is_success": float(distance <= self.distance_threshold)}


class NoCostEnv(ConstrainedPointGoalEnv):
    """The point env without ``info['cost']``."""

    def _get_info(self):
        info = super()._get_info()
        del info["cost"]
        return info


def _vec_env(env_class=ConstrainedPointGoalEnv, n_envs=1):
    return DummyVecEnv([lambda: gym.wrappers.TimeLimit(env_class(), 50) for _ in range(n_envs)])


def _fill(buffer, vec_env, n_steps, seed=0):
    rng = np.random.default_rng(seed)
    vec_env.seed(seed)
    obs = vec_env.reset()
    for _ in range(n_steps):
        actions = rng.uniform(-1, 1, (vec_env.num_envs, 2)).astype(np.float32)
        next_obs, rewards, dones, infos = vec_env.step(actions)
        stored_next = {key: value.copy() for key, value in next_obs.items()}
        for i, done in enumerate(dones):
            if done:
                for key in stored_next:
                    stored_next[key][i] = infos[i]["terminal_observation"][key]
        buffer.add(obs, stored_next, actions, rewards, dones, infos)
        obs = next_obs


def _make_buffer(vec_env, **kwargs):
    return CostHerReplayBuffer(
        2_000,
        vec_env.observation_space,
        vec_env.action_space,
        env=vec_env,
        n_envs=vec_env.num_envs,
        **kwargs,
    )


@pytest.mark.parametrize(
    "env_class, use_env_compute_cost",
    [(ConstrainedPointGoalEnv, True), (ConstrainedPointGoalEnv, False), (GoalCostFromInfoEnv, False)],
)
@pytest.mark.parametrize("n_envs", [1, 2])
def test_costs_are_those_of_the_next_state(env_class, use_env_compute_cost, n_envs):
    """Real and relabelled costs equal the cost of the next state (the point env's cost is state-only)."""
    vec_env = _vec_env(env_class, n_envs)
    buffer = _make_buffer(vec_env, use_env_compute_cost=use_env_compute_cost)
    assert buffer._uses_env_compute_cost() == use_env_compute_cost
    _fill(buffer, vec_env, 300)
    samples = buffer.sample(512)
    assert isinstance(samples, CostDictReplayBufferSamples)
    assert samples.discounts is None
    assert samples.costs.shape == (512, 1) and samples.costs.dtype == th.float32
    reference_env = ConstrainedPointGoalEnv()
    next_achieved = samples.next_observations["achieved_goal"].numpy()
    desired = samples.observations["desired_goal"].numpy()
    np.testing.assert_array_equal(
        samples.costs.numpy()[:, 0], reference_env.compute_cost(next_achieved, desired, {})
    )
    # every reward, real or relabelled, is that of the sampled goal
    np.testing.assert_array_equal(
        samples.rewards.numpy()[:, 0], reference_env.compute_reward(next_achieved, desired, {})
    )
    # a share n_sampled_goal / (n_sampled_goal + 1) is relabelled with achieved goals
    n_virtual = int(buffer.her_ratio * 512)
    assert n_virtual == int(0.8 * 512)
    np.testing.assert_array_equal(desired, samples.next_observations["desired_goal"].numpy())
    assert 0 < samples.costs.sum() < 512


def test_relabelled_transitions_keep_stored_cost_without_compute_cost():
    """With the env's compute_cost disabled, a relabelled transition keeps the cost stored for it."""
    vec_env = _vec_env()
    buffer = _make_buffer(vec_env)
    _fill(buffer, vec_env, 200)
    # overwrite the stored costs with a marker that no env would compute
    buffer.costs[: buffer.pos] = np.arange(buffer.pos, dtype=np.float32)[:, None] + 0.5
    np.random.seed(0)  # noqa: NPY002  (the buffer samples with the global generator, as SB3's)
    samples = buffer.sample(256)
    # recover the sampled indices from the stored actions, which are unique
    actions = samples.actions.numpy()
    stored_actions = buffer.actions[: buffer.pos, 0]
    for action, cost in zip(actions, samples.costs.numpy()[:, 0]):
        index = int(np.flatnonzero(np.all(stored_actions == action, axis=1))[0])
        assert cost == index + 0.5


def test_env_compute_cost_recomputes_relabelled_costs():
    vec_env = _vec_env()
    buffer = _make_buffer(vec_env, use_env_compute_cost=True)
    _fill(buffer, vec_env, 200)
    buffer.costs[:] = 7.0  # stored costs no env would produce
    samples = buffer.sample(100)
    n_virtual = int(buffer.her_ratio * 100)
    costs = samples.costs.numpy()[:, 0]
    assert np.all(costs[n_virtual:] == 7.0)  # real transitions: stored cost
    assert np.all(np.isin(costs[:n_virtual], [0.0, 1.0]))  # relabelled: recomputed by the env


def test_env_compute_cost_requested_but_missing_raises_at_construction():
    vec_env = _vec_env(GoalCostFromInfoEnv)
    with pytest.raises(ValueError, match="no compute_cost"):
        _make_buffer(vec_env, use_env_compute_cost=True)


def test_missing_cost_raises_clear_error():
    vec_env = _vec_env(NoCostEnv)
    buffer = _make_buffer(vec_env)
    with pytest.raises(ValueError, match=r"info\['cost'\]"):
        _fill(buffer, vec_env, 1)


def test_missing_cost_is_zero_when_not_required():
    vec_env = _vec_env(NoCostEnv)
    buffer = _make_buffer(vec_env, require_cost=False)
    _fill(buffer, vec_env, 120)
    assert np.all(buffer.costs == 0)
    assert buffer.sample(64).costs.sum() == 0


def test_sample_before_first_episode_end_raises():
    vec_env = _vec_env()
    buffer = _make_buffer(vec_env)
    _fill(buffer, vec_env, 10)
    with pytest.raises(RuntimeError, match="end of the first episode"):
        buffer.sample(8)


def test_valid_index_cache_follows_episode_ends():
    vec_env = _vec_env()
    buffer = _make_buffer(vec_env)
    _fill(buffer, vec_env, 60)
    buffer.sample(4)
    assert buffer._valid_indices is not None and buffer._valid_indices.size == 50
    # 10 steps of an unfinished episode, then (after a reset) 50 more that end it
    _fill(buffer, vec_env, 50, seed=1)
    assert buffer._valid_indices is None
    buffer.sample(4)
    assert buffer._valid_indices.size == 110


def test_pickle_round_trip_keeps_costs(tmp_path):
    vec_env = _vec_env()
    buffer = _make_buffer(vec_env)
    _fill(buffer, vec_env, 150)
    path = tmp_path / "buffer.pkl"
    save_to_pkl(path, buffer)
    loaded = load_from_pkl(path)
    assert loaded.env is None
    np.testing.assert_array_equal(loaded.costs, buffer.costs)
    np.testing.assert_array_equal(loaded.ep_length, buffer.ep_length)
    loaded.set_env(vec_env)
    assert loaded.sample(32).costs.shape == (32, 1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(goal_selection_strategy="nearest"), "goal_selection_strategy"),
        (dict(n_sampled_goal=-1), "n_sampled_goal"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make_buffer(_vec_env(), **kwargs)


def test_non_goal_observation_space_raises():
    vec_env = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    with pytest.raises(ValueError, match="achieved_goal"):
        CostHerReplayBuffer(100, vec_env.observation_space, vec_env.action_space, env=vec_env)
