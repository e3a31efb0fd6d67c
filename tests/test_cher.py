"""Smoke, save/load and error tests of the CHER algorithm (small networks, a few hundred steps)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

import sb3_cher
from sb3_cher import CHER, CostHerReplayBuffer
from sb3_cher.cher.policies import CHERPolicy, EnsembleLinear, EnsembleQNetwork
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv

ENV_ID = "ConstrainedPointGoal-v0"
SMALL = dict(net_arch=[16, 16])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _small_model(env=ENV_ID, **kwargs):
    kwargs.setdefault("policy_kwargs", SMALL)
    kwargs.setdefault("learning_starts", 100)
    kwargs.setdefault("batch_size", 32)
    kwargs.setdefault("buffer_size", 5_000)
    kwargs.setdefault("seed", 0)
    return CHER("MultiInputPolicy", env, **kwargs)


class NoCostEnv(ConstrainedPointGoalEnv):
    def _get_info(self):
        info = super()._get_info()
        del info["cost"]
        return info


def test_package_exports():
    assert sb3_cher.CHER is CHER
    assert sb3_cher.CostHerReplayBuffer is CostHerReplayBuffer


def test_defaults_work_without_arguments():
    model = CHER("MultiInputPolicy", ENV_ID, buffer_size=1_000)
    assert isinstance(model.replay_buffer, CostHerReplayBuffer)
    assert model.replay_buffer.n_sampled_goal == 4
    assert model.cost_method == "penalty" and model.penalty_coef == 0.5
    # the paper's networks: 3 hidden layers of 256 (4 fully connected layers), ReLU, tanh output
    linears = [m for m in model.actor.mu if isinstance(m, th.nn.Linear)]
    assert [linear.out_features for linear in linears] == [256, 256, 256, 2]
    assert isinstance(model.actor.mu[-1], th.nn.Tanh)
    # default critics: two reward networks of the same shape, each with a cost head (2 outputs)
    assert [layer.out_features for layer in model.critic.layers] == [256, 256, 256, 2]
    assert model.critic.share_cost_trunk and model.critic.n_members == 2
    assert model.critic.n_reward_critics == 2 and model.critic.n_cost_critics == 2
    # the paper's separate cost network on request
    separate = CHER("MultiInputPolicy", ENV_ID, buffer_size=1_000, policy_kwargs=dict(share_cost_trunk=False))
    assert [layer.out_features for layer in separate.critic.layers] == [256, 256, 256, 1]
    assert separate.critic.n_members == 3 and separate.critic.n_cost_critics == 1


@pytest.mark.parametrize("mode", ["td3", "ddpg"])
@pytest.mark.parametrize(
    "cost_kwargs",
    [
        dict(cost_method="penalty", penalty_coef=0.5),
        dict(cost_method="lagrangian", cost_limit=2.0, lagrangian_kwargs=dict(update="qc")),
        dict(cost_method="lagrangian", cost_limit=2.0, lagrangian_kwargs=dict(update="episodic")),
        dict(cost_method="lagrangian", cost_limit=2.0, lagrangian_kwargs=dict(update="pid")),
        dict(cost_method="none"),
        dict(cost_method="none", reward_plus_cost=True),
    ],
    ids=["penalty", "lagrangian-qc", "lagrangian-episodic", "lagrangian-pid", "her", "her-r+c"],
)
def test_every_cost_method_and_mode_learns_and_logs(mode, cost_kwargs):
    model = _small_model(mode=mode, **cost_kwargs)
    model.learn(250)
    assert model.num_timesteps == 250
    model.train(gradient_steps=2, batch_size=32)
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/critic_loss"]) and np.isfinite(logged["train/actor_loss"])
    if cost_kwargs["cost_method"] == "none":
        assert model.critic.n_cost_critics == 0
        assert "train/cost_critic_loss" not in logged
    else:
        assert np.isfinite(logged["train/cost_critic_loss"]) and np.isfinite(logged["train/qc_mean"])
        assert logged["train/lambda"] >= 0
    if mode == "ddpg":
        assert (
            model.policy_delay == 1 and model.target_policy_noise == 0 and model.critic.n_reward_critics == 1
        )
    else:
        assert (
            model.policy_delay == 2
            and model.target_policy_noise == 0.2
            and model.critic.n_reward_critics == 2
        )
    assert len(model.ep_cost_buffer) == 5


def test_rollout_logs_episode_cost_success_and_final_errors(tmp_path):
    class ErrorReportingEnv(ConstrainedPointGoalEnv):
        def _get_info(self):
            info = super()._get_info()
            info["e1"] = info["distance"]
            info["e2"] = 2 * info["distance"]
            return info

    env = gym.wrappers.TimeLimit(ErrorReportingEnv(), 50)
    model = _small_model(env)
    records = {}
    model.learn(200, log_interval=1)

    def capture(step=0):
        records.update(model.logger.name_to_value)

    model.logger.dump = capture
    model.dump_logs()
    assert records["rollout/ep_cost_mean"] == pytest.approx(np.mean(model.ep_cost_buffer))
    assert 0 <= records["rollout/success_rate"] <= 1
    assert records["rollout/e2_final"] == pytest.approx(2 * records["rollout/e1_final"], rel=1e-5)


def test_n_envs_2():
    vec_env = make_vec_env(ENV_ID, n_envs=2, seed=0)
    model = _small_model(vec_env, cost_method="lagrangian", cost_limit=1.0)
    model.learn(400)
    assert model.num_timesteps == 400
    assert model.replay_buffer.n_envs == 2
    assert len(model.ep_cost_buffer) == 8


def _assert_state_dicts_equal(first, second):
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def _assert_optimizer_states_equal(first, second):
    state_a, state_b = first.state_dict()["state"], second.state_dict()["state"]
    assert state_a.keys() == state_b.keys() and len(state_a) > 0
    for key in state_a:
        for name in state_a[key]:
            assert th.equal(th.as_tensor(state_a[key][name]), th.as_tensor(state_b[key][name]))


@pytest.mark.parametrize("cost_method", ["penalty", "lagrangian"])
def test_save_load_round_trips_everything(tmp_path, cost_method):
    env = gym.make(ENV_ID)
    kwargs = (
        dict(cost_limit=1.0, lagrangian_kwargs=dict(update="qc", initial_value=0.3))
        if cost_method == "lagrangian"
        else {}
    )
    model = _small_model(env, cost_method=cost_method, **kwargs)
    model.learn(300)
    model.save(tmp_path / "cher")
    loaded = CHER.load(tmp_path / "cher", env=env)

    _assert_state_dicts_equal(model.policy.state_dict(), loaded.policy.state_dict())
    _assert_optimizer_states_equal(model.actor.optimizer, loaded.actor.optimizer)
    _assert_optimizer_states_equal(model.critic.optimizer, loaded.critic.optimizer)
    normalizer = loaded.policy.obs_normalizer.stats["goal"]
    assert float(normalizer.count) > 300  # the statistics came back, not fresh ones
    assert loaded.cost_method == cost_method
    if cost_method == "lagrangian":
        assert model.lagrange.value != 0.3  # it was updated during learning
        assert loaded.lagrange.value == model.lagrange.value
        _assert_optimizer_states_equal(model.lagrange.optimizer, loaded.lagrange.optimizer)
    observations = [env.reset(seed=seed)[0] for seed in range(5)]
    for obs in observations:
        np.testing.assert_array_equal(model.predict(obs)[0], loaded.predict(obs)[0])


def test_predict_applies_observation_normalisation():
    model = _small_model()
    model.learn(200)
    obs, _ = gym.make(ENV_ID).reset(seed=0)
    before = model.predict(obs)[0]
    stats = model.policy.obs_normalizer.stats["goal"]
    with th.no_grad():
        stats.mean.add_(0.5)
    assert not np.allclose(before, model.predict(obs)[0])


def test_normaliser_statistics_match_collected_observations():
    model = _small_model(learning_starts=100)
    model.learn(300)
    model._flush_normalizer()
    buffer = model.replay_buffer
    observed = buffer.next_observations["observation"][: buffer.pos, 0]
    stats = model.policy.obs_normalizer.stats["observation"]
    np.testing.assert_allclose(stats.mean.numpy(), observed.mean(axis=0), atol=0.05)
    np.testing.assert_allclose(stats.var.numpy(), observed.var(axis=0), rtol=0.2)


def test_replay_buffer_save_load_and_resume(tmp_path):
    env = gym.make(ENV_ID)
    model = _small_model(env, cost_method="lagrangian", cost_limit=1.0)
    model.learn(300)
    model.save(tmp_path / "cher")
    model.save_replay_buffer(tmp_path / "buffer")

    resumed = CHER.load(tmp_path / "cher", env=env)
    resumed.load_replay_buffer(tmp_path / "buffer")
    assert isinstance(resumed.replay_buffer, CostHerReplayBuffer)
    np.testing.assert_array_equal(resumed.replay_buffer.costs, model.replay_buffer.costs)
    assert resumed.replay_buffer.pos == model.replay_buffer.pos
    resumed.learn(200, reset_num_timesteps=False)
    assert resumed.num_timesteps == 500
    assert resumed.replay_buffer.pos == 500
    assert resumed.replay_buffer.costs[:500].sum() > 0


def test_reward_plus_cost_subtracts_cost():
    """HER-R+C trains the reward critic on r - kappa c."""
    model = _small_model(cost_method="none", reward_plus_cost=True, reward_cost_coef=2.0, gamma=0.0, tau=1.0)
    model.learn(150)
    samples = model.replay_buffer.sample(32)
    seen = {}

    def fake_sample(batch_size, env=None):
        return samples

    model.replay_buffer.sample = fake_sample
    original_step = model.critic.optimizer.step

    def record_targets():
        seen["done"] = True
        original_step()

    model.critic.optimizer.step = record_targets
    # with gamma = 0 the reward target is exactly r - kappa c: check the loss the critic sees
    with th.no_grad():
        obs = model.policy.normalize_obs(samples.observations)
        q = model.critic(obs, samples.actions)
        target = samples.rewards - 2.0 * samples.costs
        expected = sum(th.nn.functional.mse_loss(q_head, target).item() for q_head in q)
    model.train(gradient_steps=1, batch_size=32)
    assert seen["done"]
    assert model.logger.name_to_value["train/critic_loss"] == pytest.approx(expected, rel=1e-4)
    assert samples.costs.sum() > 0


def test_ensemble_linear_matches_separate_linears():
    layer = EnsembleLinear(3, 5, 4)
    x = th.randn(7, 5)
    out = layer(x)
    for member in range(3):
        expected = x @ layer.weight[member] + layer.bias[member]
        th.testing.assert_close(out[member], expected)
    th.testing.assert_close(layer(x, members=slice(1, 3)), out[1:])


def test_actor_loss_does_not_touch_critic_weights():
    critic = EnsembleQNetwork(4, 2, n_reward_critics=2, n_cost_critics=1, net_arch=[8])
    features = th.randn(6, 4)
    actions = th.randn(6, 2, requires_grad=True)
    q = critic(features, actions, heads=critic.actor_heads, detach_params=True)
    assert q.shape == (2, 6, 1)
    q.sum().backward()
    assert actions.grad is not None and actions.grad.abs().sum() > 0
    assert all(parameter.grad is None for parameter in critic.parameters())
    th.testing.assert_close(q.detach(), critic(features, actions.detach())[1:])


def test_orthogonal_initialisation():
    policy = CHERPolicy(
        gym.make(ENV_ID).observation_space,
        gym.spaces.Box(-1, 1, (2,)),
        lambda _: 1e-3,
        net_arch=[8, 8],
        ortho_init=True,
    )
    weight = policy.critic.layers[1].weight[0]  # (in, out) = (8, 8): orthogonal up to the gain sqrt(2)
    th.testing.assert_close(weight.T @ weight, 2.0 * th.eye(8), atol=1e-5, rtol=1e-5)


# --------------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(cost_method="barrier"), "cost_method"),
        (dict(penalty_coef=-0.5), "penalty_coef"),
        (dict(mode="sac"), "mode"),
        (dict(cost_method="lagrangian"), "cost_limit"),
        (dict(cost_method="lagrangian", cost_limit=1.0, lagrangian_kwargs=dict(update="newton")), "update"),
        (dict(cost_limit=-1.0), "cost_limit"),
        (dict(random_exploration=1.5), "random_exploration"),
        (dict(lagrangian_kwargs=dict(learning_rate=0.0)), "learning_rate"),
        (dict(cost_gamma=1.0), "cost_gamma"),
        (dict(clip_reward_q=True, reward_plus_cost=True, cost_method="none"), "clip_reward_q"),
        (dict(replay_buffer_class=HerReplayBuffer), "CostHerReplayBuffer"),
        (dict(policy_kwargs=dict(n_cost_critics=0)), "n_cost_critics"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _small_model(**kwargs)


def test_non_dict_observation_space_raises():
    with pytest.raises(ValueError, match="Dict observation space"):
        CHER("MultiInputPolicy", "Pendulum-v1")


def test_missing_info_cost_raises_on_first_step():
    env = gym.wrappers.TimeLimit(NoCostEnv(), 50)
    model = _small_model(env)
    with pytest.raises(ValueError, match=r"info\['cost'\]"):
        model.learn(5)


def test_missing_info_cost_is_fine_for_plain_her():
    env = gym.wrappers.TimeLimit(NoCostEnv(), 50)
    model = _small_model(env, cost_method="none")
    model.learn(150)
    assert model.num_timesteps == 150


def test_load_without_env_raises_clear_error(tmp_path):
    model = _small_model()
    model.save(tmp_path / "cher")
    with pytest.raises(ValueError, match="env=env"):
        CHER.load(tmp_path / "cher")


def test_discounted_cost_limit_conversion():
    model = _small_model(cost_method="lagrangian", cost_limit=5.0, gamma=0.98)
    horizon = 50
    expected = 5.0 * (1 - 0.98**horizon) / ((1 - 0.98) * horizon)
    assert model.discounted_cost_limit == pytest.approx(expected)


def test_shared_cost_trunk_layout_and_learning():
    critic = EnsembleQNetwork(4, 2, n_reward_critics=2, n_cost_critics=2, net_arch=[8], share_cost_trunk=True)
    assert critic.n_members == 2 and critic.layers[-1].out_features == 2
    features, actions = th.randn(5, 4), th.randn(5, 2)
    q = critic(features, actions)
    assert q.shape == (4, 5, 1)
    x = th.relu(critic.layers[0](th.cat([features, actions], 1)))
    raw = critic.layers[1](x)  # (members, batch, [reward, cost])
    th.testing.assert_close(q[:, :, 0], th.cat([raw[..., 0], raw[..., 1]], 0))
    th.testing.assert_close(critic(features, actions, heads=critic.actor_heads), q[1:])
    with pytest.raises(ValueError, match="n_cost_critics must equal"):
        EnsembleQNetwork(4, 2, n_reward_critics=2, n_cost_critics=1, net_arch=[8], share_cost_trunk=True)
    model = _small_model(policy_kwargs=dict(net_arch=[16], share_cost_trunk=True))
    assert model.critic.n_cost_critics == 2
    model.learn(250)
    assert np.isfinite(model.logger.name_to_value["train/cost_critic_loss"])


def _strip_critic_layout(path):
    """Rewrite a saved model as a file from before the layout was recorded (no share_cost_trunk)."""
    import json
    import zipfile

    with zipfile.ZipFile(path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    assert "share_cost_trunk" in data["policy_kwargs"]
    del data["policy_kwargs"]["share_cost_trunk"]
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)


@pytest.mark.parametrize("share_cost_trunk", [False, True])
def test_load_infers_critic_layout_of_files_without_it(tmp_path, share_cost_trunk):
    model = _small_model(policy_kwargs=dict(net_arch=[16], share_cost_trunk=share_cost_trunk))
    model.learn(150)
    path = tmp_path / "model.zip"
    model.save(path)
    _strip_critic_layout(path)
    loaded = CHER.load(path, env=gym.make(ENV_ID))
    assert loaded.policy.share_cost_trunk is share_cost_trunk
    assert loaded.policy_kwargs["share_cost_trunk"] is share_cost_trunk
    obs = loaded.get_env().reset()
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], atol=1e-6
    )
    # a file object is read twice (layout, then the model) from where it stood
    with open(path, "rb") as stream:
        assert CHER.load(stream, env=gym.make(ENV_ID)).policy.share_cost_trunk is share_cost_trunk
