"""CHER through the scenarios of Stable-Baselines3's own HER tests (``tests/test_her.py``).

SB3's TD3/SAC + ``HerReplayBuffer`` train on its ``BitFlippingEnv`` (continuous actions) with binary
goals (``MultiBinary``) and with images (``Box(0, 255, (1, 36, 36), uint8)``); CHER must accept the
same envs. Every scenario runs with a cost critic (``penalty``) and without one (``none``), the
cost coming from a wrapper that adds ``info["cost"]`` (the share of bits set), and ``none`` also
without any cost in the infos. Runs are a few hundred steps with small networks.
"""

from __future__ import annotations

import pathlib
import warnings
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_cher import CHER

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N_BITS = 4


class BitCostWrapper(gym.Wrapper):
    """``info["cost"]``: the share of bits that are set (a state cost, independent of the goal)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        state = np.asarray(self.env.unwrapped.state)
        info = {**info, "cost": float(state.sum()) / state.size}
        return obs, reward, terminated, truncated, info


def bit_flipping(image_obs_space: bool = False, with_cost: bool = True):
    def make() -> gym.Env:
        env = BitFlippingEnv(n_bits=N_BITS, continuous=True, image_obs_space=image_obs_space)
        return BitCostWrapper(env) if with_cost else env

    return make


#: (cost_method, whether the env reports a cost)
COST_CASES = [("penalty", True), ("none", True), ("none", False)]
COST_IDS = ["penalty", "none-with-cost", "none-no-cost"]


def _cher(env, cost_method: str, **kwargs) -> CHER:
    kwargs.setdefault("policy_kwargs", dict(net_arch=[32]))
    kwargs.setdefault("learning_starts", 100)
    kwargs.setdefault("batch_size", 32)
    kwargs.setdefault("train_freq", 4)
    kwargs.setdefault("buffer_size", 20_000)
    kwargs.setdefault("replay_buffer_kwargs", dict(n_sampled_goal=2, goal_selection_strategy="future"))
    return CHER("MultiInputPolicy", env, cost_method=cost_method, **kwargs)


@pytest.mark.parametrize("cost_method, with_cost", COST_CASES, ids=COST_IDS)
@pytest.mark.parametrize("image_obs_space", [False, True], ids=["bits", "images"])
def test_her(image_obs_space, cost_method, with_cost):
    """SB3's test_her: n_envs 1, copy_info_dict, then an evaluation."""
    env_fn = bit_flipping(image_obs_space, with_cost)
    env = make_vec_env(env_fn, 1)
    model = _cher(
        env,
        cost_method,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future", copy_info_dict=True),
        gradient_steps=1,
    )
    model.learn(total_timesteps=150)
    assert model.num_timesteps >= 150 and model._n_updates > 0
    # only the float vector entries are normalised: these envs have none
    assert model.policy.vector_keys == []
    if image_obs_space:
        assert model.policy.image_keys == ["achieved_goal", "desired_goal", "observation"]
        assert model.actor.image_extractor is not None and model.critic.image_extractor is not None
    else:
        assert model.policy.flat_keys == ["achieved_goal", "desired_goal", "observation"]
    for parameter in model.policy.parameters():
        assert th.isfinite(parameter).all()
    mean_reward, _ = evaluate_policy(model, Monitor(env_fn()), n_eval_episodes=2)
    assert -N_BITS <= mean_reward <= 0


@pytest.mark.parametrize(
    "image_obs_space, cost_method, with_cost",
    [(False, "penalty", True), (True, "none", False)],
    ids=["bits-penalty", "images-none-no-cost"],
)
def test_multiprocessing(image_obs_space, cost_method, with_cost):
    """SubprocVecEnv workers (two cases only: starting the workers is most of the time)."""
    env = make_vec_env(
        bit_flipping(image_obs_space, with_cost),
        n_envs=2,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs=dict(start_method="fork"),
    )
    try:
        model = _cher(env, cost_method)
        model.learn(total_timesteps=150)
        assert model.num_timesteps >= 150
    finally:
        env.close()


@pytest.mark.parametrize("cost_method, with_cost", COST_CASES, ids=COST_IDS)
@pytest.mark.parametrize("goal_selection_strategy", ["final", "episode", "future"])
def test_goal_selection_strategy(goal_selection_strategy, cost_method, with_cost):
    env = make_vec_env(bit_flipping(with_cost=with_cost), 2)
    model = _cher(
        env,
        cost_method,
        replay_buffer_kwargs=dict(goal_selection_strategy=goal_selection_strategy, n_sampled_goal=2),
        gradient_steps=2,
    )
    assert model.action_noise is not None
    model.learn(total_timesteps=150)
    assert model.replay_buffer.goal_selection_strategy.name.lower() == goal_selection_strategy


@pytest.mark.parametrize("cost_method, with_cost", COST_CASES, ids=COST_IDS)
def test_save_load(tmp_path, cost_method, with_cost):
    """SB3's test_save_load: weights and actions survive, custom_objects and load-time kwargs apply."""
    n_envs = 2
    env = make_vec_env(bit_flipping(with_cost=with_cost), n_envs)
    model = _cher(env, cost_method, tau=0.05, learning_rate=0.001, gamma=0.98, gradient_steps=n_envs)
    model.learn(total_timesteps=150)

    env.reset()
    observations = env.step(np.array([env.action_space.sample() for _ in range(n_envs)]))[0]
    params = deepcopy(model.policy.state_dict())
    # random weights (statistics of the normaliser too), so a load that kept defaults would show
    random_params = {name: th.rand_like(param.float()).to(param.dtype) for name, param in params.items()}
    model.policy.load_state_dict(random_params)
    params = deepcopy(model.policy.state_dict())
    selected_actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "test_save.zip")
    del model

    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    loaded = CHER.load(str(tmp_path / "test_save.zip"), env=env, custom_objects=custom_objects, verbose=2)
    assert loaded.verbose == 2
    assert loaded.learning_rate == custom_objects["learning_rate"]
    assert not hasattr(loaded, "dummy")

    model = CHER.load(str(tmp_path / "test_save.zip"), env=env)
    for key, value in params.items():
        assert th.allclose(value, model.policy.state_dict()[key]), key
    new_actions, _ = model.predict(observations, deterministic=True)
    assert np.allclose(selected_actions, new_actions, 1e-4)
    model.learn(total_timesteps=150)

    model = CHER.load(str(tmp_path / "test_save.zip"), env=env, verbose=3, learning_rate=2.0)
    assert model.learning_rate == 2.0 and model.verbose == 3


@pytest.mark.parametrize("cost_method, with_cost", COST_CASES, ids=COST_IDS)
@pytest.mark.parametrize("truncate_last_trajectory", [False, True])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_save_load_replay_buffer(tmp_path, n_envs, truncate_last_trajectory, cost_method, with_cost):
    path = pathlib.Path(tmp_path / "replay_buffer.pkl")
    env = make_vec_env(bit_flipping(with_cost=with_cost), n_envs)
    model = _cher(env, cost_method, gradient_steps=n_envs, seed=1)
    model.learn(200)
    old = deepcopy(model.replay_buffer)
    # SB3 warns (and truncates) only where an episode was still running when the buffer was saved
    unfinished = bool((old._current_ep_start != old.pos).any())
    model.save_replay_buffer(path)
    del model.replay_buffer
    with pytest.raises(AttributeError):
        model.replay_buffer  # noqa: B018

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.load_replay_buffer(path, truncate_last_traj=truncate_last_trajectory)
    truncation = [
        w for w in caught if "last trajectory in the replay buffer will be truncated" in str(w.message)
    ]
    assert len(truncation) == int(truncate_last_trajectory and unfinished)

    buffer = model.replay_buffer
    pos = buffer.pos
    for key in ["observation", "desired_goal", "achieved_goal"]:
        np.testing.assert_array_equal(old.observations[key][:pos], buffer.observations[key][:pos])
        np.testing.assert_array_equal(old.next_observations[key][:pos], buffer.next_observations[key][:pos])
    np.testing.assert_array_equal(old.actions[:pos], buffer.actions[:pos])
    np.testing.assert_array_equal(old.rewards[:pos], buffer.rewards[:pos])
    np.testing.assert_array_equal(old.costs[:pos], buffer.costs[:pos])
    if with_cost:
        assert buffer.costs[:pos].sum() > 0
    np.testing.assert_array_equal(old.dones[: pos - 1], buffer.dones[: pos - 1])
    model.learn(200, reset_num_timesteps=truncate_last_trajectory)


@pytest.mark.parametrize("cost_method, with_cost", COST_CASES, ids=COST_IDS)
def test_full_replay_buffer(cost_method, with_cost):
    """A buffer smaller than the run: the unfinished episode is never sampled."""
    n_envs = 2
    env = make_vec_env(bit_flipping(with_cost=with_cost), n_envs)
    model = _cher(
        env,
        cost_method,
        gradient_steps=1,
        learning_starts=N_BITS * n_envs,
        buffer_size=20 * n_envs,
        seed=757,
    )
    model.learn(total_timesteps=100)
    assert model.replay_buffer.full


def test_penalty_without_a_cost_in_info_is_refused_clearly():
    env = make_vec_env(bit_flipping(with_cost=False), 1)
    model = _cher(env, "penalty", learning_starts=10)
    with pytest.raises(ValueError, match=r"info\['cost'\]"):
        model.learn(20)
