"""Bad input to the environments: each refused with an error whose message names the problem.

Every row is a probe: ``(what is called, the exception type, a regex the message must match)``. Many of
them once passed silently (``random_start="no"`` read as True, ``render_width=1.5`` rendered 1 px, a
misspelt ``reset`` option ignored, (5, 6) against (5, 1, 6) goals scored as a (5, 5) reward, NaN goals
scored as failures, a NaN or negative deviation costed as NaN or a negative cost, a complex action
stripped of its imaginary part, steps past truncation counted on) or ended in an error from deep
inside numpy or PyBullet (``ufunc 'isfinite' not supported``, ``remapped shapes``, a bare ``KeyError``,
``Not connected to physics server``, ``'NoneType' object has no attribute``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv
from sb3_cher.envs.space_robot_env import SpaceRobotDualArmEnv
from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

# ------------------------------------------------------------------ SpaceRobotDualArmEnv(...)
SPACE_ROBOT_ARGUMENTS = [
    ({"base_mass": "400"}, ValueError, r"base_mass must be a number of kg, got '400'"),
    ({"base_mass": float("nan")}, ValueError, r"base_mass must be a finite number"),
    ({"base_mass": -1.0}, ValueError, r"base_mass must be a positive number"),
    ({"base_mass": True}, ValueError, r"base_mass must be a number"),
    ({"random_start": "no"}, ValueError, r"random_start must be True or False, got 'no'"),
    ({"random_start": 1}, ValueError, r"random_start must be True or False"),
    ({"self_collision": "yes"}, ValueError, r"self_collision must be True or False"),
    ({"render_width": 1.5}, ValueError, r"render_width must be an integer, got 1.5"),
    ({"render_width": 0}, ValueError, r"render_width must be an integer >= 1"),
    ({"render_width": "480"}, ValueError, r"render_width must be an integer"),
    ({"render_height": -3}, ValueError, r"render_height must be an integer >= 1"),
    ({"control_freq": 1e-3}, ValueError, r"at most 1000 are allowed \(control_freq 0.001 Hz is too low\)"),
    ({"control_freq": "20"}, ValueError, r"control_freq must be a number of Hz"),
    ({"control_freq": float("nan")}, ValueError, r"control_freq must be a finite number"),
    (
        {"control_freq": 7.0},
        ValueError,
        r"physics_freq \(240.0\) must be an integer multiple of control_freq",
    ),
    ({"physics_freq": 0.0}, ValueError, r"physics_freq must be a positive number of Hz"),
    ({"physics_freq": float("inf")}, ValueError, r"physics_freq must be a finite number"),
    ({"action_scale": "0.3"}, ValueError, r"action_scale must be a number"),
    ({"action_scale": float("nan")}, ValueError, r"action_scale must be a finite number"),
    ({"action_scale": 1.5}, ValueError, r"action_scale must be in \(0, 1\]"),
    ({"max_episode_steps": 1.5}, ValueError, r"max_episode_steps \(or None\) must be an integer, got 1.5"),
    ({"max_episode_steps": "100"}, ValueError, r"max_episode_steps \(or None\) must be an integer"),
    ({"max_episode_steps": 0}, ValueError, r"max_episode_steps \(or None\) must be an integer >= 1"),
    ({"distance_threshold": "0.05"}, ValueError, r"distance_threshold must be a number of m"),
    ({"distance_threshold": float("nan")}, ValueError, r"distance_threshold must be a finite number"),
    ({"distance_threshold": 0.0}, ValueError, r"distance_threshold must be a positive number"),
    ({"cost_coef": "0.1"}, ValueError, r"cost_coef must be a number"),
    ({"cost_coef": float("nan")}, ValueError, r"cost_coef must be a finite number"),
    ({"cost_coef": -1.0}, ValueError, r"cost_coef must be a non-negative number"),
    ({"goal_joint_range": "0.6"}, ValueError, r"goal_joint_range must be a number or 12 numbers of rad"),
    ({"goal_joint_range": [0.1] * 5}, ValueError, r"goal_joint_range must be a scalar or have 12 values"),
    ({"goal_joint_range": 4.0}, ValueError, r"goal_joint_range must lie in \[0, pi\] rad"),
    ({"start_joint_range": float("nan")}, ValueError, r"start_joint_range must lie in \[0, pi\] rad"),
    ({"reward_type": "shaped"}, ValueError, r"reward_type must be one of \('sparse', 'dense'\)"),
    ({"render_mode": "human"}, ValueError, r"render_mode must be None or one of \['rgb_array'\]"),
]


@pytest.mark.parametrize("kwargs, error, message", SPACE_ROBOT_ARGUMENTS, ids=lambda v: repr(v)[:40])
def test_space_robot_arguments_are_refused(kwargs, error, message):
    with pytest.raises(error, match=message):
        SpaceRobotDualArmEnv(**kwargs)


# ------------------------------------------------------------------ SpaceRobotDualArmEnv methods
def _info(deviation: Any, step_index: Any = 1) -> dict[str, Any]:
    return {"base_deviation": deviation, "step_index": step_index}


GOALS = np.zeros((5, 6))
SPACE_ROBOT_CALLS: list[tuple[str, Callable[[SpaceRobotDualArmEnv], Any], type[Exception], str]] = [
    (
        "reset options a string",
        lambda e: e.reset(options="bad"),
        ValueError,
        r"options must be a dict or None",
    ),
    ("reset options a list", lambda e: e.reset(options=["x"]), ValueError, r"options must be a dict or None"),
    (
        "reset option this env does not read",
        lambda e: e.reset(options={"spin_rate": 1.0}),
        ValueError,
        r"unknown SpaceRobotDualArmEnv.reset option\(s\) \['spin_rate'\]; it accepts none",
    ),
    (
        "reward (5, 6) vs (4, 6)",
        lambda e: e.compute_reward(GOALS, np.zeros((4, 6)), None),
        ValueError,
        r"must have the same shape .* got \(5, 6\) and \(4, 6\)",
    ),
    (
        "reward (5, 6) vs (5, 1, 6)",
        lambda e: e.compute_reward(GOALS, np.zeros((5, 1, 6)), None),
        ValueError,
        r"must have the same shape .* got \(5, 6\) and \(5, 1, 6\)",
    ),
    (
        "reward (5, 5) goals",
        lambda e: e.compute_reward(np.zeros((5, 5)), np.zeros((5, 5)), None),
        ValueError,
        r"last dimension of 6",
    ),
    (
        "reward NaN goal",
        lambda e: e.compute_reward(np.full(6, np.nan), np.zeros(6), None),
        ValueError,
        r"must be finite \(they contain NaN or inf\)",
    ),
    (
        "reward inf goal",
        lambda e: e.compute_reward(GOALS, np.full((5, 6), np.inf), None),
        ValueError,
        r"must be finite",
    ),
    (
        "reward string goals",
        lambda e: e.compute_reward(["a"] * 6, np.zeros(6), None),
        ValueError,
        r"achieved_goal must hold real numbers",
    ),
    (
        "reward complex goals",
        lambda e: e.compute_reward(np.zeros(6), np.zeros(6) + 1j, None),
        ValueError,
        r"desired_goal must hold real numbers, got dtype complex128",
    ),
    ("cost without info", lambda e: e.compute_cost(GOALS, GOALS, None), ValueError, r"info is needed"),
    (
        "cost 3 infos for 5 goals",
        lambda e: e.compute_cost(GOALS, GOALS, [_info(0.1)] * 3),
        ValueError,
        r"info holds 3 values of 'base_deviation' for a batch of 5 goal pairs",
    ),
    (
        "cost empty info dicts",
        lambda e: e.compute_cost(GOALS, GOALS, [{}] * 5),
        ValueError,
        r"info lacks 'base_deviation'",
    ),
    (
        "cost info dict without step_index",
        lambda e: e.compute_cost(GOALS, GOALS, {"base_deviation": np.zeros(5)}),
        ValueError,
        r"info lacks 'step_index'",
    ),
    (
        "cost NaN deviation",
        lambda e: e.compute_cost(GOALS, GOALS, [_info(np.nan)] * 5),
        ValueError,
        r"info\['base_deviation'\] must be finite and >= 0",
    ),
    (
        "cost negative deviation",
        lambda e: e.compute_cost(GOALS, GOALS, [_info(-1.0)] * 5),
        ValueError,
        r"info\['base_deviation'\] must be finite and >= 0",
    ),
    (
        "cost negative step index",
        lambda e: e.compute_cost(GOALS, GOALS, [_info(0.1, -1)] * 5),
        ValueError,
        r"info\['step_index'\] must be a step count >= 0",
    ),
    (
        "cost string deviation",
        lambda e: e.compute_cost(GOALS, GOALS, [_info("far")] * 5),
        ValueError,
        r"info\['base_deviation'\] must hold numbers",
    ),
    (
        "cost info a string",
        lambda e: e.compute_cost(GOALS, GOALS, "info"),
        ValueError,
        r"info must be a dict or a sequence of info dicts",
    ),
    ("step NaN action", lambda e: e.step(np.full(12, np.nan)), ValueError, r"action must be finite"),
    ("step inf action", lambda e: e.step(np.r_[np.zeros(11), np.inf]), ValueError, r"action must be finite"),
    ("step 11 actions", lambda e: e.step(np.zeros(11)), ValueError, r"action must have shape \(12,\)"),
    (
        "step (2, 12) actions",
        lambda e: e.step(np.zeros((2, 12))),
        ValueError,
        r"action must have shape \(12,\)",
    ),
    ("step a string", lambda e: e.step("go"), ValueError, r"action must be 12 numbers"),
    (
        "step complex action",
        lambda e: e.step(np.zeros(12) + 1j),
        ValueError,
        r"action must be 12 numbers of a real dtype, got complex128",
    ),
    (
        "step None",
        lambda e: e.step(None),
        ValueError,
        r"action must be 12 numbers of a real dtype, got object",
    ),
    (
        "distance threshold NaN",
        lambda e: e.set_distance_threshold(float("nan")),
        ValueError,
        r"distance_threshold must be a finite number",
    ),
    (
        "distance threshold string",
        lambda e: e.set_distance_threshold("0.1"),
        ValueError,
        r"distance_threshold must be a number of m",
    ),
]


@pytest.fixture(scope="module")
def space_robot():
    env = SpaceRobotDualArmEnv()
    env.reset(seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(
    "name, call, error, message", SPACE_ROBOT_CALLS, ids=[row[0] for row in SPACE_ROBOT_CALLS]
)
def test_space_robot_calls_are_refused(space_robot, name, call, error, message):
    with pytest.raises(error, match=message):
        call(space_robot)


def _stepped_past_truncation() -> None:
    env = SpaceRobotDualArmEnv(max_episode_steps=2)
    env.reset(seed=0)
    try:
        for _ in range(2):
            truncated = env.step(np.zeros(12))[3]
        assert truncated
        env.step(np.zeros(12))
    finally:
        env.close()


def _closed(render_mode: str | None = None) -> SpaceRobotDualArmEnv:
    env = SpaceRobotDualArmEnv(render_mode=render_mode, render_width=32, render_height=24)
    env.reset(seed=0)
    env.close()
    return env


LIFECYCLE_CALLS = [
    (
        "step before reset",
        lambda: SpaceRobotDualArmEnv().step(np.zeros(12)),
        r"call reset\(\) before step\(\)",
    ),
    (
        "step past truncation",
        _stepped_past_truncation,
        r"truncated after max_episode_steps=2 steps; call reset",
    ),
    ("step after close", lambda: _closed().step(np.zeros(12)), r"step\(\) on a closed SpaceRobotDualArmEnv"),
    ("reset after close", lambda: _closed().reset(seed=0), r"reset\(\) on a closed SpaceRobotDualArmEnv"),
    (
        "render after close",
        lambda: _closed("rgb_array").render(),
        r"render\(\) on a closed SpaceRobotDualArmEnv",
    ),
]


@pytest.mark.parametrize("name, call, message", LIFECYCLE_CALLS, ids=[row[0] for row in LIFECYCLE_CALLS])
def test_space_robot_lifecycle_misuse_is_refused(name, call, message):
    with pytest.raises(RuntimeError, match=message):
        call()


def test_closing_twice_is_allowed():
    env = _closed()
    env.close()


# ------------------------------------------------------------------ ConstrainedPointGoal-v0
POINT_ARGUMENTS = [
    ({"distance_threshold": float("nan")}, ValueError, r"distance_threshold must be a finite number"),
    ({"distance_threshold": "0.05"}, ValueError, r"distance_threshold must be a number"),
    ({"distance_threshold": 0.0}, ValueError, r"distance_threshold must be a positive number"),
    ({"max_speed": 0.0}, ValueError, r"max_speed must be a positive number"),
    ({"max_speed": float("inf")}, ValueError, r"max_speed must be a finite number"),
    ({"hazard_radius": float("nan")}, ValueError, r"hazard_radius must be a finite number"),
    ({"hazard_radius": -0.1}, ValueError, r"hazard_radius must be a non-negative number"),
    ({"hazard_center": (0.0, 0.0, 0.0)}, ValueError, r"hazard_center must be 2 finite coordinates"),
    ({"hazard_center": 0.5}, ValueError, r"hazard_center must be 2 finite coordinates"),
    ({"hazard_center": "ab"}, ValueError, r"hazard_center must hold real numbers"),
    ({"hazard_center": (np.nan, 0.0)}, ValueError, r"hazard_center must be 2 finite coordinates"),
    ({"reward_type": "shaped"}, ValueError, r"reward_type must be 'sparse' or 'dense'"),
    ({"render_mode": "human"}, ValueError, r"render_mode must be None or 'rgb_array'"),
]


@pytest.mark.parametrize("kwargs, error, message", POINT_ARGUMENTS, ids=lambda v: repr(v)[:40])
def test_point_goal_arguments_are_refused(kwargs, error, message):
    with pytest.raises(error, match=message):
        ConstrainedPointGoalEnv(**kwargs)


POINT_CALLS = [
    ("reset options a string", lambda e: e.reset(options="bad"), r"options must be a dict or None"),
    (
        "reset unknown option",
        lambda e: e.reset(options={"goal": 1}),
        r"unknown ConstrainedPointGoalEnv.reset",
    ),
    ("step NaN action", lambda e: e.step(np.array([np.nan, 0.0])), r"action must be finite"),
    ("step 3 actions", lambda e: e.step(np.zeros(3)), r"action must have shape \(2,\)"),
    ("step complex action", lambda e: e.step(np.zeros(2) + 1j), r"action must be 2 numbers: .*complex128"),
    ("step a string", lambda e: e.step("go"), r"action must be 2 numbers"),
    (
        "reward (5, 2) vs (5, 1, 2)",
        lambda e: e.compute_reward(np.zeros((5, 2)), np.zeros((5, 1, 2)), None),
        r"must have the same shape",
    ),
    ("reward NaN goal", lambda e: e.compute_reward(np.full(2, np.nan), np.zeros(2), None), r"must be finite"),
    (
        "reward (4, 3) goals",
        lambda e: e.compute_reward(np.zeros((4, 3)), np.zeros((4, 3)), None),
        r"last dimension of 2",
    ),
    ("cost NaN position", lambda e: e.compute_cost(np.full(2, np.nan), np.zeros(2), None), r"must be finite"),
]


@pytest.mark.parametrize("name, call, message", POINT_CALLS, ids=[row[0] for row in POINT_CALLS])
def test_point_goal_calls_are_refused(name, call, message):
    env = ConstrainedPointGoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        call(env)


# ------------------------------------------------------------------ SpaceRobotDualArmTracking-v0
#: Fast settings for the probes that need a built env (idealised clouds, the exact rotation source).
FAST_TRACKING = {"scan": "full_surface", "rotation_source": "true", "workspace_samples": 8}

TRACKING_ARGUMENTS = [
    ({"rotation_source": "magic"}, ValueError, r"unknown rotation_source 'magic'"),
    ({"center_source": "guess"}, ValueError, r"unknown center_source 'guess'"),
    ({"prediction_method": "ukf"}, ValueError, r"unknown prediction_method 'ukf'"),
    ({"scan": "radar"}, ValueError, r"unknown scan 'radar'"),
    (
        {"scan": "full_surface", "lidar_config": {}},
        ValueError,
        r"lidar_config is used only with scan='lidar'",
    ),
    ({"spin_rate": "fast"}, ValueError, r"spin_rate must be a number of rad/s, got 'fast'"),
    ({"spin_rate": 100.0}, ValueError, r"spin_rate must be finite with \|spin_rate\| \* dt < pi/4"),
    ({"spin_rate_range": (0.5,)}, ValueError, r"spin_rate_range must be \(low, high\) in rad/s"),
    ({"spin_rate_range": ("a", "b")}, ValueError, r"spin_rate_range must hold real numbers"),
    ({"spin_rate_range": (2.0, 1.0)}, ValueError, r"spin_rate_range must be 0 <= low <= high"),
    ({"axis_tilt_deg": "10"}, ValueError, r"axis_tilt_deg must be a number of deg"),
    ({"axis_tilt_deg": 120.0}, ValueError, r"axis_tilt_deg must be in \[0, 90\]"),
    ({"target_radius": -1.0}, ValueError, r"target_radius must be a positive number of m"),
    ({"rotation_noise_deg": float("nan")}, ValueError, r"rotation_noise_deg must be a finite number"),
    ({"estimate_gate_deg": 0.0}, ValueError, r"estimate_gate_deg \(or None\) must be a positive number"),
    ({"estimate_gate_deg": "5"}, ValueError, r"estimate_gate_deg \(or None\) must be a number"),
    ({"prediction_horizon": 1.5}, ValueError, r"prediction_horizon must be an integer, got 1.5"),
    ({"prediction_horizon": -1}, ValueError, r"prediction_horizon must be an integer >= 0"),
    ({"predictor_kwargs": "gate"}, ValueError, r"predictor_kwargs must be a dict of keyword arguments"),
    ({"tracker_kwargs": [1]}, ValueError, r"tracker_kwargs must be a dict of keyword arguments"),
    ({"predictor_kwargs": {"gate": 3}}, TypeError, r"unexpected keyword argument 'gate'"),
    ({"cloud_points": "256"}, ValueError, r"cloud_points must be an integer, got '256'"),
    ({"cloud_points": 4}, ValueError, r"cloud_points must be an integer >= 16"),
    ({"cloud_noise": -0.1}, ValueError, r"cloud_noise must be a non-negative number of m"),
    ({"frame_drop_probability": "0.1"}, ValueError, r"frame_drop_probability must be a number"),
    ({"frame_drop_probability": 1.5}, ValueError, r"frame_drop_probability must lie in \[0, 1\]"),
    (
        {"target_observation_noise": float("nan")},
        ValueError,
        r"target_observation_noise \(or None\) must be a finite",
    ),
    ({"workspace_samples": 0}, ValueError, r"workspace_samples must be an integer >= 1"),
    ({"max_episode_steps": 2.5}, ValueError, r"max_episode_steps \(or None\) must be an integer"),
    ({"rotation_source": "estimator", "pose_estimator": object()}, TypeError, r"must have an estimate\("),
]


@pytest.mark.parametrize("kwargs, error, message", TRACKING_ARGUMENTS, ids=lambda v: repr(v)[:40])
def test_tracking_arguments_are_refused(kwargs, error, message):
    with pytest.raises(error, match=message):
        SpaceRobotDualArmTrackingEnv(**{**FAST_TRACKING, **kwargs})


TRACKING_OPTIONS = [
    ({"spin_rate": "fast"}, r"spin_rate must be a number of rad/s, got 'fast'"),
    ({"spin_rate": float("nan")}, r"spin_rate must be finite"),
    ({"spin_rate": 100.0}, r"spin_rate must be finite with \|spin_rate\| \* dt < pi/4"),
    ({"axsi": [0.0, 0.0, 1.0]}, r"unknown SpaceRobotDualArmTrackingEnv.reset option\(s\) \['axsi'\]"),
    ({"axis": "z"}, r"options\['axis'\] must be a \(3,\) vector of real numbers"),
    ({"axis": [0.0, 0.0]}, r"options\['axis'\] must have shape \(3,\)"),
    ({"axis": [np.nan, 0.0, 1.0]}, r"options\['axis'\] contains NaN or inf"),
    ({"axis": [0.0, 0.0, 0.0]}, r"options\['axis'\] must be a non-zero vector"),
]


@pytest.fixture(scope="module")
def tracking():
    env = SpaceRobotDualArmTrackingEnv(**FAST_TRACKING, max_episode_steps=3)
    yield env
    env.close()


@pytest.mark.parametrize("options, message", TRACKING_OPTIONS, ids=lambda v: repr(v)[:40])
def test_tracking_reset_options_are_refused(tracking, options, message):
    with pytest.raises(ValueError, match=message):
        tracking.reset(seed=0, options=options)


def test_good_input_still_runs(tracking):
    """The checks refuse only bad input: integral floats, numpy scalars and the documented options pass."""
    env = SpaceRobotDualArmEnv(base_mass=np.float32(400.0), render_width=64.0, max_episode_steps=np.int64(3))
    env.reset(seed=0, options={})
    reward = env.compute_reward(np.zeros((5, 6)), np.zeros(6), None)
    assert reward.shape == (5,)
    info = env.step(np.ones(12, dtype=np.float32))[4]
    assert env.compute_cost(np.zeros(6), np.zeros(6), info) == pytest.approx(info["cost"])
    env.close()
    _, info = tracking.reset(seed=0, options={"spin_rate": np.float64(0.7), "axis": (0, 1, 0)})
    assert info["spin_rate_true"] == pytest.approx(0.7)


# ------------------------------------------------------------------ the tracking env's LiDAR settings
LIDAR_CONFIGS = [
    ({"max_range": "3"}, TypeError, r"max_range must be a number, got str"),
    ({"max_range": -1.0}, ValueError, r"max_range must be positive"),
    ({"max_range": float("nan")}, ValueError, r"max_range must be finite"),
    ({"range_noise_std": -0.1}, ValueError, r"range_noise_std must be >= 0"),
    ({"min_returns": 2.5}, TypeError, r"min_returns must be an integer, got 2.5"),
    ({"ray_budget": 0}, ValueError, r"ray_budget must be positive"),
    ({"horizontal_fov_deg": 400.0}, ValueError, r"horizontal_fov_deg must be in \(0, 180\) degrees"),
    ({"angular_resolution_deg": 0.0}, ValueError, r"angular_resolution_deg must be positive"),
    ({"mount_position": (0.0, 0.0)}, ValueError, r"mount_position must have 3 values"),
    ({"mount_position": "front"}, TypeError, r"mount_position must be 3 numbers, got 'front'"),
    ({"mount_orientation": (1.0, 0.0, 0.0)}, ValueError, r"mount_orientation must have 4 values"),
    ({"fov": 3}, TypeError, r"unknown LidarConfig fields \['fov'\]"),
]


@pytest.mark.parametrize("lidar_config, error, message", LIDAR_CONFIGS, ids=lambda v: repr(v)[:40])
def test_lidar_settings_are_refused(lidar_config, error, message):
    with pytest.raises(error, match=message):
        SpaceRobotDualArmTrackingEnv(rotation_source="true", workspace_samples=8, lidar_config=lidar_config)
