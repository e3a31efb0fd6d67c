"""The distance-threshold curriculum callback."""

from __future__ import annotations

import gymnasium as gym
import pytest
from stable_baselines3.common.logger import configure

import sb3_cher  # noqa: F401
from sb3_cher import CHER
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv
from sb3_cher.training import CURRICULUM_ATTRIBUTE, EXPLORATION_BASE_ATTRIBUTE, ThresholdCurriculumCallback


class PointGoalWithThreshold(ConstrainedPointGoalEnv):
    def set_distance_threshold(self, value: float) -> None:
        self.distance_threshold = float(value)


def make_model() -> CHER:
    env = gym.wrappers.TimeLimit(PointGoalWithThreshold(), max_episode_steps=50)
    model = CHER("MultiInputPolicy", env, learning_starts=100, policy_kwargs=dict(net_arch=[16]), seed=0)
    model.set_logger(configure(None, []))  # the callback logs the threshold
    return model


def feed(callback: ThresholdCurriculumCallback, successes: list[float]) -> None:
    for success in successes:
        callback.update_locals({"infos": [{"is_success": success}], "dones": [True]})
        callback.on_step()


def thresholds(model: CHER) -> float:
    return model.get_env().get_attr("distance_threshold")[0]


def test_threshold_tightens_only_on_success_and_stops_at_final():
    model = make_model()
    callback = ThresholdCurriculumCallback(initial=0.1, final=0.05, factor=0.5, success_rate=0.8, window=4)
    callback.init_callback(model)
    callback.on_training_start({}, {})
    assert thresholds(model) == pytest.approx(0.1)
    feed(callback, [1, 0, 1, 0])  # 50 % < 80 %: no step
    assert thresholds(model) == pytest.approx(0.1)
    feed(callback, [1, 1, 1, 1])
    assert thresholds(model) == pytest.approx(0.05)  # 0.1 * 0.5, clipped at final
    feed(callback, [1, 1, 1, 1] * 3)
    assert thresholds(model) == pytest.approx(0.05)
    assert getattr(model, CURRICULUM_ATTRIBUTE) == pytest.approx(0.05)


def test_resumed_run_continues_at_saved_threshold(tmp_path):
    model = make_model()
    callback = ThresholdCurriculumCallback(initial=0.1, final=0.01, factor=0.5, success_rate=0.5, window=2)
    callback.init_callback(model)
    callback.on_training_start({}, {})
    feed(callback, [1, 1])
    assert thresholds(model) == pytest.approx(0.05)
    model.save(tmp_path / "model")

    env = gym.wrappers.TimeLimit(PointGoalWithThreshold(), max_episode_steps=50)
    resumed = CHER.load(tmp_path / "model", env=env)
    fresh = ThresholdCurriculumCallback(initial=0.1, final=0.01, factor=0.5, success_rate=0.5, window=2)
    fresh.init_callback(resumed)
    fresh.on_training_start({}, {})
    assert thresholds(resumed) == pytest.approx(0.05)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(initial=0.01, final=0.05), "final <= initial"),
        (dict(factor=1.0), "factor"),
        (dict(success_rate=0.0), "success_rate"),
        (dict(window=0), "window"),
        (dict(exploration_exponent=0.0), "exploration_exponent"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ThresholdCurriculumCallback(**kwargs)


def test_exploration_shrinks_with_the_threshold_and_a_resumed_run_scales_the_same_base(tmp_path):
    model = make_model()  # CHER's defaults: random_exploration 0.3, noise std 0.2
    callback = ThresholdCurriculumCallback(
        initial=0.1, final=0.01, factor=0.5, success_rate=0.5, window=2, exploration_exponent=1.0
    )
    callback.init_callback(model)
    callback.on_training_start({}, {})
    assert model.random_exploration == pytest.approx(0.3)
    feed(callback, [1, 1])  # 0.1 -> 0.05 m: exploration halves
    assert model.random_exploration == pytest.approx(0.15)
    assert model.action_noise._sigma == pytest.approx([0.1, 0.1])
    assert getattr(model, EXPLORATION_BASE_ATTRIBUTE) == pytest.approx((0.3, 0.2))
    model.save(tmp_path / "model")

    env = gym.wrappers.TimeLimit(PointGoalWithThreshold(), max_episode_steps=50)
    resumed = CHER.load(tmp_path / "model", env=env)
    resumed.set_logger(configure(None, []))
    fresh = ThresholdCurriculumCallback(
        initial=0.1, final=0.01, factor=0.5, success_rate=0.5, window=2, exploration_exponent=1.0
    )
    fresh.init_callback(resumed)
    fresh.on_training_start({}, {})
    assert resumed.random_exploration == pytest.approx(0.15)  # the saved base, not the scaled value
    feed(fresh, [1, 1])
    assert resumed.random_exploration == pytest.approx(0.075)


def test_every_zoo_config_with_the_curriculum_builds_it():
    """The curriculum entries of the committed rl-zoo files construct (a typo in a key would otherwise
    surface only minutes into a training run)."""
    from pathlib import Path

    from sb3_cher.zoo import load_zoo_config

    built = 0
    for path in sorted((Path(__file__).resolve().parents[1] / "zoo_configs").glob("*.yml")):
        config = (
            load_zoo_config(str(path), "SpaceRobotDualArm-v0")
            if "SpaceRobotDualArm-v0" in path.read_text()
            else {}
        )
        for entry in config.get("callback", []):
            if isinstance(entry, dict) and "sb3_cher.training.ThresholdCurriculumCallback" in entry:
                ThresholdCurriculumCallback(**entry["sb3_cher.training.ThresholdCurriculumCallback"])
                built += 1
    assert built >= 3  # cher.yml, cher_fast.yml, cher_fast_explore.yml at least
