"""Tests of the Lagrange multiplier of CHER-L (gradient rule of Eq. 15 and PID rule)."""

import math

import numpy as np
import pytest
import torch as th

from sb3_cher.cher.lagrange import LagrangeMultiplier


def test_sgd_rule_is_eq15_exactly():
    """With SGD, each update is lambda <- max(0, lambda + zeta (J_c - d))."""
    zeta = 0.05
    multiplier = LagrangeMultiplier(initial_value=0.2, learning_rate=zeta, optimizer_class=th.optim.SGD)
    expected = 0.2
    for signal in [3.0, 2.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]:
        expected = max(0.0, expected + zeta * (signal - 1.0))
        assert multiplier.update(signal, cost_limit=1.0) == pytest.approx(expected, abs=1e-6)
    assert int(multiplier.n_updates) == 10


def test_weighted_sgd_update_is_weight_times_the_step():
    """With SGD, an update of weight n is lambda <- max(0, lambda + n zeta (J_c - d))."""
    zeta = 0.05
    multiplier = LagrangeMultiplier(initial_value=0.2, learning_rate=zeta, optimizer_class=th.optim.SGD)
    assert multiplier.update(3.0, cost_limit=1.0, weight=4.0) == pytest.approx(0.2 + 4 * zeta * 2.0)
    # the learning rate itself is unchanged afterwards
    assert multiplier.update(3.0, cost_limit=1.0) == pytest.approx(0.2 + 5 * zeta * 2.0)


def test_weighted_adam_update_moves_weight_times_as_far():
    """Adam's first step is about its learning rate whatever the gradient: weight n moves n times as far."""
    single = LagrangeMultiplier(learning_rate=0.01)
    weighted = LagrangeMultiplier(learning_rate=0.01)
    for _ in range(5):
        single.update(5.0, cost_limit=1.0)
        weighted.update(5.0, cost_limit=1.0, weight=4.0)
    assert single.value == pytest.approx(0.05, rel=1e-3)
    assert weighted.value == pytest.approx(4 * single.value, rel=1e-3)
    assert weighted.optimizer.param_groups[0]["lr"] == 0.01


def test_weighted_pid_update_adds_weight_times_the_error_to_the_integral():
    multiplier = LagrangeMultiplier(rule="pid", pid_kp=0.0, pid_ki=0.1, pid_kd=0.0)
    assert multiplier.update(3.0, cost_limit=1.0, weight=3.0) == pytest.approx(0.1 * 3 * 2.0)
    assert float(multiplier.pid_integral) == pytest.approx(6.0)


@pytest.mark.parametrize("weight", [0.0, -1.0, math.nan, math.inf])
def test_bad_update_weight_raises(weight):
    with pytest.raises(ValueError, match="weight of a Lagrange multiplier update"):
        LagrangeMultiplier().update(2.0, 1.0, weight=weight)


@pytest.mark.parametrize("rule", ["gradient", "pid"])
def test_multiplier_rises_while_violated_and_falls_once_met(rule):
    multiplier = LagrangeMultiplier(initial_value=0.0, rule=rule, learning_rate=0.05)
    values = [multiplier.update(5.0, cost_limit=2.0) for _ in range(30)]  # constraint violated
    assert values[-1] > 0.5
    assert all(later >= earlier - 1e-7 for earlier, later in zip(values, values[1:]))
    peak = values[-1]
    values = [multiplier.update(0.0, cost_limit=2.0) for _ in range(300)]  # constraint met
    assert values[-1] < 0.1 * peak
    assert min(values) >= 0.0


@pytest.mark.parametrize("rule", ["gradient", "pid"])
def test_upper_bound_is_respected(rule):
    multiplier = LagrangeMultiplier(initial_value=0.0, upper_bound=0.3, rule=rule, learning_rate=0.5)
    for _ in range(50):
        multiplier.update(100.0, cost_limit=0.0)
    assert multiplier.value == pytest.approx(0.3)


def test_pid_starts_from_initial_value_and_derivative_reacts_to_increase():
    multiplier = LagrangeMultiplier(initial_value=0.5, rule="pid", pid_kp=0.0, pid_ki=0.1, pid_kd=0.0)
    # zero error keeps the integral, hence the value
    assert multiplier.update(1.0, cost_limit=1.0) == pytest.approx(0.5)
    derivative_only = LagrangeMultiplier(rule="pid", pid_kp=0.0, pid_ki=0.0, pid_kd=1.0, pid_ema_alpha=0.0)
    derivative_only.update(1.0, cost_limit=5.0)
    assert derivative_only.update(3.0, cost_limit=5.0) == pytest.approx(2.0)  # cost rose by 2
    assert derivative_only.update(2.0, cost_limit=5.0) == pytest.approx(0.0)  # falls: no D term


def test_state_dict_round_trip():
    source = LagrangeMultiplier(initial_value=0.1, rule="pid")
    for signal in [3.0, 4.0, 1.0]:
        source.update(signal, cost_limit=2.0)
    target = LagrangeMultiplier(initial_value=0.1, rule="pid")
    target.load_state_dict(source.state_dict())
    assert target.value == source.value
    assert float(target.pid_integral) == float(source.pid_integral)
    assert source.update(2.5, 2.0) == target.update(2.5, 2.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(rule="newton"),
        dict(initial_value=-1.0),
        dict(initial_value=math.inf),
        dict(initial_value=1.0, upper_bound=0.5),
        dict(learning_rate=0.0),
        dict(pid_kp=-1.0),
        dict(pid_ema_alpha=1.0),
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        LagrangeMultiplier(**kwargs)


def test_non_finite_signal_raises():
    with pytest.raises(ValueError, match="not finite"):
        LagrangeMultiplier().update(float("nan"), 1.0)


# --------------------------------------------------------------------------------------------------
# greedy_every: the episodic signal from deterministic episodes only
# --------------------------------------------------------------------------------------------------
def _greedy_model(greedy_every, lagrangian_kwargs_extra=None, **kwargs):
    import gymnasium as gym

    import sb3_cher  # noqa: F401  (registers the environments)
    from sb3_cher.cher import CHER

    env = gym.make("ConstrainedPointGoal-v0")
    model = CHER(
        "MultiInputPolicy",
        env,
        cost_method="lagrangian",
        cost_limit=1.0,
        learning_starts=100,
        batch_size=32,
        random_exploration=1.0,  # every step off the greedy episodes is a random action
        policy_kwargs={"net_arch": [16, 16]},
        lagrangian_kwargs={"greedy_every": greedy_every, **(lagrangian_kwargs_extra or {})},
        seed=0,
        **kwargs,
    )
    # no updates: the policy stays what it was, so its actions can be checked afterwards, and the
    # costs the multiplier would read stay pending
    model.train = lambda gradient_steps, batch_size=256: None
    return model


def _episodes(buffer):
    """(start, length) of every complete episode in a one-env HerReplayBuffer."""
    starts, lengths = buffer.ep_start[: buffer.pos, 0], buffer.ep_length[: buffer.pos, 0]
    return sorted({(int(s), int(n)) for s, n in zip(starts, lengths) if n > 0})


def test_greedy_every_runs_every_nth_episode_deterministically_and_feeds_only_those_to_the_multiplier(
    one_torch_thread,
):
    model = _greedy_model(3)
    model.learn(1000)  # 20 episodes of 50 steps; the first two start before learning_starts
    buffer = model.replay_buffer
    episodes = _episodes(buffer)
    assert len(episodes) == 20
    greedy = []
    for index, (start, length) in enumerate(episodes):
        observations = {key: value[start : start + length, 0] for key, value in buffer.observations.items()}
        policy_actions, _ = model.predict(observations, deterministic=True)
        stored = buffer.actions[start : start + length, 0]
        deterministic = np.allclose(stored, model.policy.scale_action(policy_actions), atol=1e-6)
        greedy.append(deterministic)
        costs = float(buffer.costs[start : start + length, 0].sum())
        if deterministic:
            assert index % 3 == 0 and index > 0, index  # every third, none before learning_starts
            assert costs in model._pending_episode_costs
    assert greedy == [index % 3 == 0 and index > 0 for index in range(20)]
    # the multiplier's signal: the greedy episodes' costs only; the log still sees every episode
    assert len(model._pending_episode_costs) == sum(greedy) == 6
    assert len(model.ep_cost_buffer) == 20


def test_greedy_every_weights_each_multiplier_update_by_n(one_torch_thread):
    """One update from greedy_every=n's signal moves the multiplier as n updates would."""
    model = _greedy_model(3, lagrangian_kwargs_extra={"optimizer_class": th.optim.SGD, "learning_rate": 0.01})
    model._pending_episode_costs = [4.0]
    model._update_multiplier_from_episodes()
    assert model.lagrange_multiplier == pytest.approx(3 * 0.01 * (4.0 - 1.0))


def test_without_greedy_every_every_episode_feeds_the_multiplier(one_torch_thread):
    model = _greedy_model(None)
    model.learn(500)
    assert len(model._pending_episode_costs) == 10


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"greedy_every": 0}, "greedy_every must be an integer >= 1"),
        ({"greedy_every": 2.5}, "greedy_every must be an integer >= 1"),
        ({"greedy_every": True}, "greedy_every must be a finite number"),
        ({"greedy_every": 2, "update": "qc"}, "the 'qc' signal reads the cost critic"),
    ],
)
def test_bad_greedy_every_is_refused(options, match):
    from sb3_cher.cher.cost_td3 import _lagrangian_options

    with pytest.raises(ValueError, match=match):
        _lagrangian_options(options)


def test_greedy_every_survives_save_and_load(tmp_path, one_torch_thread):
    from sb3_cher.cher import CHER

    model = _greedy_model(4)
    model.learn(200)
    model.save(tmp_path / "model")
    loaded = CHER.load(tmp_path / "model", env=model.get_env())
    assert loaded.greedy_every == 4
    assert loaded.lagrangian_kwargs["greedy_every"] == 4
