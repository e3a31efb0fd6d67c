"""The "never approach" collapse check: success 0 while actions and episodic cost fall toward 0."""

from __future__ import annotations

import warnings

import pytest

from sb3_cher import CHER
from sb3_cher.cher.collapse import CollapseMonitor

pytestmark = pytest.mark.usefixtures("one_torch_thread")

POINT = "ConstrainedPointGoal-v0"


def _feed(monitor: CollapseMonitor, episodes: list[tuple[float, float]], action: float) -> list[bool]:
    declared = []
    for success, cost in episodes:
        monitor.add_action_magnitude(action)
        declared.append(monitor.add_episode(success, cost))
    return declared


def test_monitor_declares_a_sustained_collapse_once():
    monitor = CollapseMonitor(window=4)
    # the policy used to enter the hazard (cost 3 per episode), then stands still: no cost, no success
    declared = _feed(monitor, [(0.0, 3.0)] * 4 + [(0.0, 0.0)] * 12, action=0.01)
    # the window first holds only cost-free episodes at episode 4 + 4 - 1 (counted from 0); the
    # signature must then hold for 4 checks: declared at episode 7 + 3
    assert declared.index(True) == 10
    assert declared.count(True) == 1


@pytest.mark.parametrize(
    "episodes, action, why",
    [
        ([(0.0, 3.0)] * 4 + [(0.0, 0.0)] * 6 + [(1.0, 0.0)] + [(0.0, 0.0)] * 5, 0.01, "a success resets it"),
        ([(0.0, 3.0)] * 20, 0.01, "the cost has not fallen"),
        ([(0.0, 3.0)] * 4 + [(0.0, 0.0)] * 16, 0.5, "the actions are not small"),
        ([(None, 0.0)] * 20, 0.01, "the env reports no success"),
    ],
    ids=lambda value: value if isinstance(value, str) else "",
)
def test_monitor_stays_quiet_without_the_whole_signature(episodes, action, why):
    assert not any(_feed(CollapseMonitor(window=4), episodes, action)), why


def test_monitor_declares_a_policy_that_never_approaches_with_large_actions():
    """Pushing against a wall: the actions are large, the episodes end as far from the goal as they began."""
    monitor = CollapseMonitor(window=4)
    declared = []
    for success, cost in [(0.0, 3.0)] * 4 + [(0.0, 0.0)] * 12:
        monitor.add_action_magnitude(0.9)
        declared.append(monitor.add_episode(success, cost, progress=0.02))
    assert declared.index(True) == 10
    approaching = CollapseMonitor(window=4)
    for success, cost in [(0.0, 3.0)] * 4 + [(0.0, 0.0)] * 12:
        approaching.add_action_magnitude(0.9)
        assert not approaching.add_episode(success, cost, progress=0.6)


def test_goal_progress_of_an_episode():
    from sb3_cher.cher.collapse import goal_distance, goal_progress

    start = {"achieved_goal": [[0.0, 0.0]], "desired_goal": [[3.0, 4.0]]}
    assert goal_distance(start, 0) == 5.0 and goal_distance([0.0, 1.0]) is None
    assert goal_progress(5.0, 1.0) == pytest.approx(0.8)
    assert goal_progress(5.0, 6.0) == pytest.approx(-0.2)  # moved away
    assert goal_progress(0.0, 1.0) is None and goal_progress(None, 1.0) is None


def test_monitor_refuses_a_bad_window():
    with pytest.raises(ValueError, match="collapse window"):
        CollapseMonitor(window=0)


def _point_model(env=POINT, **kwargs) -> CHER:
    return CHER(
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(net_arch=[16]),
        learning_starts=100,
        batch_size=32,
        buffer_size=5_000,
        train_freq=(1, "episode"),
        gradient_steps=10,
        collapse_window=5,
        seed=0,
        **kwargs,
    )


def test_a_collapsed_run_warns_naming_the_arguments_to_look_at():
    """Constructed: an action penalty 100x the default and no random actions drive the actor to 0."""
    model = _point_model(cost_method="penalty", penalty_coef=4.0, action_l2=100.0, random_exploration=0.0)
    with pytest.warns(UserWarning, match="never approach") as caught:
        model.learn(1_500)
    message = str(next(w.message for w in caught if "never approach" in str(w.message)))
    assert "action_l2 and penalty_coef" in message and "action_l2=100.0" in message
    assert model.collapse_monitor.reported and model.collapse_monitor.mean_action_magnitude <= 0.1
    # the point barely moved toward its goals: the episodes' goal progress was measured
    assert len(model.collapse_monitor.progresses) == 5 and model.collapse_monitor.mean_progress < 0.1
    assert model.logger.name_to_value["train/actor_action_abs_mean"] <= 0.1


def test_a_run_that_succeeds_does_not_warn():
    """The same constructed settings on goals the point starts within: every episode succeeds, which
    resets the check (the env's is_success reaches the monitor)."""
    import gymnasium as gym

    from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv

    env = gym.wrappers.TimeLimit(ConstrainedPointGoalEnv(distance_threshold=3.0), 50)
    model = _point_model(
        env=env, cost_method="penalty", penalty_coef=4.0, action_l2=100.0, random_exploration=0.0
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*never approach.*")
        model.learn(1_500)
    assert not model.collapse_monitor.reported and list(model.collapse_monitor.successes) == [1.0] * 5
    # it stood still all the same: only the success keeps the warning off
    assert model.collapse_monitor.mean_action_magnitude <= 0.1


def test_collapse_window_none_disables_the_check():
    model = CHER("MultiInputPolicy", POINT, collapse_window=None, buffer_size=100)
    assert model.collapse_monitor is None
