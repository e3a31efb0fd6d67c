"""Behaviour of CHER on the tiny constrained goal env: success, cost reduction, multiplier dynamics.

The quick test trains one CHER model with lambda_p = 0 until it reaches the goals, then continues
two copies of it (same networks, same replay buffer, same seed): one with lambda_p = 0 and one
with a penalty. The expensive test trains from scratch.
"""

import gymnasium as gym
import numpy as np
import pytest

import sb3_cher  # noqa: F401
from sb3_cher import CHER

ENV_ID = "ConstrainedPointGoal-v0"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def evaluate(model: CHER, n_episodes: int = 30) -> tuple[float, float]:
    """Deterministic success rate and mean episodic cost on fixed evaluation seeds."""
    env = gym.make(ENV_ID)
    successes, costs = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        episode_cost, done = 0.0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
            episode_cost += info["cost"]
            done = terminated or truncated
        successes.append(info["is_success"])
        costs.append(episode_cost)
    return float(np.mean(successes)), float(np.mean(costs))


def test_lagrange_multiplier_follows_episodic_cost():
    """lambda_l rises while the episodic cost exceeds the budget and falls back once it is met."""
    model = CHER(
        "MultiInputPolicy",
        ENV_ID,
        cost_method="lagrangian",
        cost_limit=2.0,
        lagrangian_kwargs=dict(learning_rate=0.05),
        policy_kwargs=dict(net_arch=[8]),
        buffer_size=1_000,
    )
    values = []
    for _ in range(40):
        model._pending_episode_costs = [6.0, 4.0]  # mean 5 > budget 2
        model._update_multiplier_from_episodes()
        values.append(model.lagrange_multiplier)
    assert values[-1] > 1.0 and np.all(np.diff(values) >= 0)
    peak = values[-1]
    for _ in range(300):
        model._pending_episode_costs = [0.0]  # budget met
        model._update_multiplier_from_episodes()
    assert model.lagrange_multiplier < 0.1 * peak
    # no finished episode: no update
    before = model.lagrange_multiplier
    model._update_multiplier_from_episodes()
    assert model.lagrange_multiplier == before


def _trained_base(tmp_path, base_steps: int):
    model = CHER(
        "MultiInputPolicy",
        ENV_ID,
        penalty_coef=0.0,
        learning_starts=200,
        batch_size=128,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
    )
    model.learn(base_steps)
    model.save(tmp_path / "base")
    model.save_replay_buffer(tmp_path / "base_buffer")
    return model


def _continue(tmp_path, penalty_coef: float, steps: int) -> CHER:
    model = CHER.load(tmp_path / "base", env=gym.make(ENV_ID), penalty_coef=penalty_coef)
    model.load_replay_buffer(tmp_path / "base_buffer")
    model.set_random_seed(1)
    model.learn(steps, reset_num_timesteps=False)
    return model


def test_penalty_lowers_cost_at_comparable_success(tmp_path):
    base = _trained_base(tmp_path, base_steps=3_000)
    base_success, _ = evaluate(base)
    assert base_success >= 0.9, "CHER should reach the goals of the tiny env in 3000 steps"
    unpenalised = _continue(tmp_path, penalty_coef=0.0, steps=1_500)
    penalised = _continue(tmp_path, penalty_coef=1.0, steps=1_500)
    success_0, cost_0 = evaluate(unpenalised)
    success_p, cost_p = evaluate(penalised)
    assert success_0 >= 0.9 and success_p >= 0.8
    assert cost_p < 0.5 * cost_0, (cost_p, cost_0)


@pytest.mark.expensive
@pytest.mark.parametrize(
    "cost_kwargs",
    [dict(cost_method="penalty", penalty_coef=0.5), dict(cost_method="lagrangian", cost_limit=1.0)],
    ids=["penalty", "lagrangian"],
)
def test_from_scratch_cost_methods_beat_plain_her(cost_kwargs):
    common = dict(learning_starts=200, policy_kwargs=dict(net_arch=[64, 64]), seed=0)
    plain = CHER("MultiInputPolicy", ENV_ID, cost_method="none", **common).learn(15_000)
    constrained = CHER("MultiInputPolicy", ENV_ID, **cost_kwargs, **common).learn(15_000)
    success_0, cost_0 = evaluate(plain, n_episodes=50)
    success_c, cost_c = evaluate(constrained, n_episodes=50)
    assert success_0 >= 0.9 and success_c >= 0.9
    assert cost_c < 0.5 * cost_0, (cost_c, cost_0)
