"""CostTD3 / CostDDPG on envs without goals, and how CHER derives from them."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3

import sb3_cher
from sb3_cher import CHER, CostDDPG, CostTD3
from sb3_cher.cher.buffers import CostDictReplayBuffer, CostReplayBuffer, CostReplayBufferSamples

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class PendulumSpeedCost(gym.Wrapper):
    """Pendulum with ``info["cost"]`` = 1 when the angular speed exceeds 4 rad/s."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "cost": float(abs(obs[2]) > 4.0)}


class DictPendulum(gym.ObservationWrapper):
    """The same with a ``Dict`` observation (no goals)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {"angle": gym.spaces.Box(-1, 1, (2,)), "speed": gym.spaces.Box(-8, 8, (1,))}
        )

    def observation(self, obs):
        return {"angle": obs[:2].astype(np.float32), "speed": obs[2:].astype(np.float32)}


def _pendulum(dict_obs: bool = False) -> gym.Env:
    env = PendulumSpeedCost(gym.make("Pendulum-v1", max_episode_steps=50))
    return DictPendulum(env) if dict_obs else env


def test_top_level_exports_and_lineage():
    assert sb3_cher.CostTD3 is CostTD3 and sb3_cher.CostDDPG is CostDDPG
    assert issubclass(CostTD3, TD3) and issubclass(CostDDPG, CostTD3) and issubclass(CHER, CostTD3)


@pytest.mark.parametrize("algo", [CostTD3, CostDDPG])
@pytest.mark.parametrize(
    "cost_kwargs",
    [
        dict(cost_method="penalty", penalty_coef=1.0),
        dict(cost_method="lagrangian", cost_limit=2.0, lagrangian_kwargs=dict(update="qc")),
        dict(cost_method="none", reward_plus_cost=True),
    ],
    ids=["penalty", "lagrangian", "reward-plus-cost"],
)
@pytest.mark.parametrize("dict_obs", [False, True], ids=["box", "dict"])
def test_cost_algorithms_learn_on_an_env_without_goals(algo, cost_kwargs, dict_obs):
    policy = "MultiInputPolicy" if dict_obs else "MlpPolicy"
    model = algo(
        policy,
        _pendulum(dict_obs),
        learning_starts=60,
        batch_size=16,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        **cost_kwargs,
    )
    assert isinstance(model.replay_buffer, CostDictReplayBuffer if dict_obs else CostReplayBuffer)
    model.learn(160)
    samples = model.replay_buffer.sample(32)
    assert samples.costs.shape == (32, 1)
    if not dict_obs:
        assert isinstance(samples, CostReplayBufferSamples)
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/critic_loss"]) and np.isfinite(logged["train/actor_loss"])
    assert (model.critic.n_cost_critics > 0) == (cost_kwargs["cost_method"] != "none")
    assert len(model.ep_cost_buffer) == 3  # 160 steps of 50-step episodes
    # CostTD3 does not normalise by default (as SB3's TD3); CHER does
    assert model.policy.normalize_observations is False


def test_cost_ddpg_is_cost_td3_without_td3s_tricks():
    td3 = CostTD3("MlpPolicy", _pendulum(), buffer_size=100)
    ddpg = CostDDPG("MlpPolicy", _pendulum(), buffer_size=100)
    assert (td3.policy_delay, td3.target_policy_noise, td3.critic.n_reward_critics) == (2, 0.2, 2)
    assert (ddpg.policy_delay, ddpg.target_policy_noise, ddpg.critic.n_reward_critics) == (1, 0.0, 1)
    sb3_ddpg = DDPG("MlpPolicy", _pendulum(), buffer_size=100)
    assert ddpg.policy_delay == sb3_ddpg.policy_delay and sb3_ddpg.critic.n_critics == 1
    # CHER's mode="ddpg" takes the same settings
    cher = CHER("MultiInputPolicy", "ConstrainedPointGoal-v0", mode="ddpg", buffer_size=100)
    assert (cher.policy_delay, cher.target_policy_noise, cher.critic.n_reward_critics) == (1, 0.0, 1)


def test_cost_td3_saves_and_loads(tmp_path):
    model = CostTD3(
        "MlpPolicy",
        _pendulum(),
        learning_starts=60,
        batch_size=16,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16]),
        cost_method="lagrangian",
        cost_limit=1.0,
        seed=0,
    )
    model.learn(120)
    obs = np.array([1.0, 0.0, 0.5], dtype=np.float32)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "cost_td3")
    loaded = CostTD3.load(tmp_path / "cost_td3", env=_pendulum())
    np.testing.assert_array_equal(action, loaded.predict(obs, deterministic=True)[0])
    assert loaded.lagrange is not None and loaded.lagrange.value == model.lagrange.value
    assert loaded.lagrangian_kwargs == model.lagrangian_kwargs


def test_old_lagrangian_keywords_still_work_with_a_deprecation_warning():
    with pytest.warns(DeprecationWarning, match="lagrangian_kwargs=dict\\(learning_rate"):
        model = CHER(
            "MultiInputPolicy",
            "ConstrainedPointGoal-v0",
            cost_method="lagrangian",
            cost_limit=1.0,
            lagrangian_lr=0.2,
            multiplier_update="qc",
            buffer_size=100,
        )
    assert model.lagrangian_kwargs["learning_rate"] == 0.2 and model.multiplier_update == "qc"
    assert model.lagrange.learning_rate == 0.2
    with pytest.raises(TypeError, match="lagrangian_rate"):
        CHER("MultiInputPolicy", "ConstrainedPointGoal-v0", lagrangian_rate=0.2, buffer_size=100)
    with pytest.raises(ValueError, match="both given"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        CHER(
            "MultiInputPolicy",
            "ConstrainedPointGoal-v0",
            lagrangian_lr=0.2,
            lagrangian_kwargs=dict(learning_rate=0.1),
            buffer_size=100,
        )


def test_files_saved_with_the_old_keywords_load_their_multiplier(tmp_path):
    """A file of before lagrangian_kwargs holds lagrangian_lr etc. as attributes: they are adopted."""
    model = CHER(
        "MultiInputPolicy",
        "ConstrainedPointGoal-v0",
        cost_method="lagrangian",
        cost_limit=1.0,
        buffer_size=100,
        policy_kwargs=dict(net_arch=[8]),
    )
    # what a file of before held: no lagrangian_kwargs, the options as attributes
    del model.lagrangian_kwargs
    model.__dict__.update(lagrangian_lr=0.3, multiplier_update="pid")
    model.save(tmp_path / "old")
    loaded = CHER.load(tmp_path / "old", env=gym.make("ConstrainedPointGoal-v0"))
    assert loaded.lagrangian_kwargs["learning_rate"] == 0.3 and loaded.multiplier_update == "pid"
    assert loaded.lagrange.rule == "pid"
    assert th.isfinite(th.tensor(loaded.lagrange.value))


def test_cost_td3_collects_with_two_envs():
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(lambda: _pendulum(), n_envs=2)
    model = CostTD3(
        "MlpPolicy",
        env,
        learning_starts=60,
        batch_size=16,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(200)
    assert model.num_timesteps == 200 and len(model.ep_cost_buffer) == 4


def test_policy_reads_every_entry_kind_sb3_preprocesses():
    """Box vectors normalised; Discrete / MultiDiscrete one-hot, MultiBinary as floats, not normalised."""
    from sb3_cher.cher.policies import CHERPolicy

    space = gym.spaces.Dict(
        {
            "position": gym.spaces.Box(-1, 1, (3,)),
            "mode": gym.spaces.Discrete(3),
            "switches": gym.spaces.MultiDiscrete([2, 3]),
            "bits": gym.spaces.MultiBinary(4),
        }
    )
    policy = CHERPolicy(space, gym.spaces.Box(-1, 1, (2,)), lambda _: 1e-3, net_arch=[8])
    assert policy.vector_keys == ["position"] and policy.flat_keys == ["bits", "mode", "switches"]
    assert policy.actor.mu[0].in_features == 3 + 4 + 3 + 5
    obs = {
        "position": np.zeros(3, np.float32),
        "mode": 2,
        "switches": np.array([1, 2]),
        "bits": np.array([1, 0, 1, 1], np.int8),
    }
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    features = policy.normalize_obs(policy.obs_to_tensor(obs)[0])
    # the flat part: bits as they are, then the one-hots of mode (2) and switches (1, 2)
    np.testing.assert_array_equal(features[0, 3:].numpy(), [1, 0, 1, 1, 0, 0, 1, 0, 1, 0, 0, 1])


def test_non_box_actions_and_unreadable_entries_are_refused():
    from sb3_cher.cher.policies import CHERPolicy

    with pytest.raises(ValueError, match="Box action space"):
        CHERPolicy(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Discrete(2), lambda _: 1e-3)
    nested = gym.spaces.Dict({"inner": gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (1,))})})
    with pytest.raises(ValueError, match="observation entry 'inner' is a Dict"):
        CHERPolicy(nested, gym.spaces.Box(-1, 1, (2,)), lambda _: 1e-3)
