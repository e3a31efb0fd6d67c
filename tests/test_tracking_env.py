"""Tests of SpaceRobotDualArmTracking-v0 (envs/tracking_env.py).

The tests of the tracking chain's figures scan with ``scan="full_surface"`` (the idealised setting whose
behaviour they pin down); the LiDAR and the default ``scan="lidar"`` are tested in ``test_lidar.py``.
"""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv
from sb3_cher.tracking.tracker import RegistrationEstimate

ENV_ID = "SpaceRobotDualArmTracking-v0"
ZERO = np.zeros(12)


@pytest.fixture(scope="module")
def env():
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=2.0, rotation_source="true", center_source="true", scan="full_surface"
    )
    yield environment
    environment.close()


def _run(environment, steps, seed=0, options=None):
    obs, info = environment.reset(seed=seed, options=options)
    history = []
    for _ in range(steps):
        obs, _, terminated, _, info = environment.step(ZERO)
        assert not terminated
        history.append((obs, info))
    return history


def test_reset_designates_the_true_targets_and_reports_tracking_info(env):
    obs, info = env.reset(seed=3)
    np.testing.assert_allclose(obs["desired_goal"], info["true_targets"], atol=1e-6)
    assert env.observation_space.contains(obs)
    for key in (
        "true_targets",
        "predicted_targets",
        "estimate_failed",
        "num_coasts",
        "spin_rate_true",
        "spin_axis_true",
        "spin_rate_estimate",
        "spin_axis_estimate",
        "orientation_error_deg",
    ):
        assert key in info
    assert np.isnan(info["spin_rate_estimate"])  # nothing measured yet
    assert info["spin_rate_true"] == pytest.approx(2.0)


def test_targets_move_on_circles_inside_the_trained_workspace(env):
    history = _run(env, 60, seed=1)
    targets = np.stack([info["true_targets"].reshape(2, 3) for _, info in history])
    rel = targets - env.object.center
    axial = rel @ env.object.axis
    radial = np.linalg.norm(rel - axial[..., None] * env.object.axis, axis=-1)
    np.testing.assert_allclose(radial, 0.15, atol=1e-9)  # the paper's radius
    # Speed |omega| r on each circle.
    speeds = np.linalg.norm(np.diff(targets, axis=0), axis=-1) / env.dt
    np.testing.assert_allclose(speeds, 2 * 0.15 * np.sin(0.05) / 0.05, rtol=1e-6)
    # Both nominal circles lie where the task samples its goals (5th-95th percentile box per arm).
    rng = np.random.default_rng(7)
    goals = np.array([env.task.sample_goal(rng) for _ in range(300)]).reshape(-1, 2, 3)
    low, high = np.percentile(goals, 5, axis=0), np.percentile(goals, 95, axis=0)
    angles = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    e1 = np.cross(env.nominal_axis, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(env.nominal_axis, e1)
    circle = 0.15 * (np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2)
    for arm in range(2):
        points = env.circle_centers[arm] + circle
        assert np.all(points >= low[arm]) and np.all(points <= high[arm]), arm


def test_desired_goal_is_the_prediction_and_rewards_use_the_truth(env):
    history = _run(env, 40, seed=2)
    for k, (obs, info) in enumerate(history[10:], start=10):
        # Exact rotations: the one-step prediction matches the true next target position.
        nxt = (
            history[k + 1][1]["true_targets"]
            if k + 1 < len(history)
            else env.object.target_positions(info["time"] + env.dt).reshape(6)
        )
        np.testing.assert_allclose(obs["desired_goal"], nxt, atol=2e-3)
        np.testing.assert_allclose(obs["desired_goal"], info["predicted_targets"], atol=1e-6)
        e1 = np.linalg.norm(obs["achieved_goal"][:3] - info["true_targets"][:3])
        assert info["e1"] == pytest.approx(e1, abs=1e-5)  # against the TRUE target, not the prediction
    last = history[-1][1]
    assert last["spin_rate_estimate"] == pytest.approx(2.0, rel=1e-3)
    np.testing.assert_allclose(last["spin_axis_estimate"], last["spin_axis_true"], atol=1e-3)


def test_spin_centre_is_estimated_from_the_scans():
    """The default centre_source estimates the centre from scan centroids (biased by the antenna)."""
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=2.0, rotation_source="true", max_episode_steps=80, scan="full_surface"
    )
    history = _run(environment, 80, seed=6)
    centroid = environment.object.sample_surface(0.0, 4000, rng=np.random.default_rng(0))[:, :3].mean(axis=0)
    offset = centroid - environment.object.center
    estimate = environment.predictor.center - environment.object.center
    radial = estimate - np.dot(estimate, environment.object.axis) * environment.object.axis
    assert np.linalg.norm(offset) > 0.005  # the surface centroid alone would be off by this much
    assert np.linalg.norm(radial) < 0.003  # the estimate, off the spin axis, is much closer
    errors = [
        np.linalg.norm(history[k][0]["desired_goal"] - history[k + 1][1]["true_targets"])
        for k in range(60, 79)
    ]
    assert np.mean(errors) < 0.005
    environment.close()


def test_failed_estimates_coast_and_are_reported():
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=1.5,
        rotation_source="true",
        frame_drop_probability=0.4,
        max_episode_steps=60,
        scan="full_surface",
    )
    history = _run(environment, 60, seed=4)
    failed = [info["estimate_failed"] for _, info in history]
    assert 10 < sum(failed) < 50
    # The predictor coasts on every failed scan (before the spin is accepted it records the step).
    assert history[-1][1]["num_coasts"] == sum(failed)
    assert history[-1][1]["dropouts"] == sum(failed)
    assert "points" in next(info["estimate_error"] for _, info in history if info["estimate_failed"])
    # Coasting on a good spin estimate keeps the prediction on the target.
    obs, info = history[-1]
    truth = environment.object.target_positions(info["time"] + environment.dt).reshape(6)
    assert np.linalg.norm(obs["desired_goal"] - truth) < 0.01
    environment.close()


class _BrokenEstimator:
    """Always fails (as an estimator does on too few points), or returns a non-rotation."""

    def __init__(self, mode: str) -> None:
        self.mode = mode

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        if self.mode == "raise":
            raise ValueError("too few points")
        return RegistrationEstimate(np.full((3, 3), np.nan), np.zeros(3), 1.0, "icp")


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_broken_estimator_never_crashes_the_episode(mode):
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=1.0,
        rotation_source="estimator",
        pose_estimator=_BrokenEstimator(mode),
        max_episode_steps=10,
    )
    obs0, _ = environment.reset(seed=0)
    history = _run(environment, 10, seed=0)
    assert all(info["estimate_failed"] for _, info in history)
    # No estimate ever: the desired goals stay at the designated targets.
    np.testing.assert_allclose(history[-1][0]["desired_goal"], obs0["desired_goal"])
    environment.close()


def test_perception_estimator_and_icp_sources_follow_the_spin():
    from sb3_cher.perception.estimator import PoseEstimator

    results = {}
    estimator = PoseEstimator.pretrained(method="hybrid")  # the learned estimator, passed explicitly
    for source, kwargs in (("icp", {}), ("estimator", {"pose_estimator": estimator})):
        environment = SpaceRobotDualArmTrackingEnv(
            spin_rate=-2.0,
            rotation_source=source,
            center_source="true",
            max_episode_steps=40,
            scan="full_surface",
            **kwargs,
        )
        history = _run(environment, 40, seed=5)
        errors = [
            np.linalg.norm(history[k][0]["desired_goal"] - history[k + 1][1]["true_targets"])
            for k in range(20, 39)
        ]
        last = history[-1][1]
        results[source] = (float(np.mean(errors)), last["spin_rate_estimate"])
        assert not any(info["estimate_failed"] for _, info in history)
        np.testing.assert_allclose(last["spin_axis_estimate"], last["spin_axis_true"], atol=0.05)
        environment.close()
    # Both register against the tracker's keyframes from the prediction, so neither drifts; the bounds
    # leave room for other seeds and platforms.
    assert results["icp"][0] < 0.005, results
    assert results["estimator"][0] < 0.01, results
    assert results["icp"][1] == pytest.approx(2.0, rel=0.05)
    assert results["estimator"][1] == pytest.approx(2.0, rel=0.05)


def test_the_tracking_env_builds_its_estimators_without_the_polish():
    """The loop's settings and its measured episodes are the unpolished hybrid's (envs/tracking_env.py)."""
    environment = SpaceRobotDualArmTrackingEnv(rotation_source="estimator", max_episode_steps=5)
    estimator = environment._pose_estimator()
    assert estimator.method == "hybrid" and estimator.polish_config is None
    assert environment._global_estimator.cascade_fitness is None
    assert environment._global_estimator.polish_config is None
    environment.close()


def test_reset_options_and_bad_arguments():
    environment = SpaceRobotDualArmTrackingEnv(max_episode_steps=5)
    _, info = environment.reset(seed=0, options={"spin_rate": 0.7, "axis": [0.0, 1.0, 0.0]})
    assert info["spin_rate_true"] == pytest.approx(0.7)
    np.testing.assert_allclose(info["spin_axis_true"], [0.0, 1.0, 0.0])
    rates = [environment.reset(seed=s)[1]["spin_rate_true"] for s in range(8)]
    assert all(0.5 <= r <= 2.5 for r in rates) and len(set(rates)) == 8
    with pytest.raises(ValueError, match="spin_rate"):
        environment.reset(options={"spin_rate": 100.0})
    with pytest.raises(ValueError, match="axis"):
        environment.reset(options={"axis": [0.0, 0.0, 0.0]})
    environment.close()
    with pytest.raises(ValueError, match="rotation_source"):
        SpaceRobotDualArmTrackingEnv(rotation_source="magic")
    with pytest.raises(ValueError, match="prediction_method"):
        SpaceRobotDualArmTrackingEnv(prediction_method="ukf")
    with pytest.raises(TypeError, match="estimate"):
        SpaceRobotDualArmTrackingEnv(rotation_source="estimator", pose_estimator=object())
    with pytest.raises(ValueError, match="prediction_horizon"):
        SpaceRobotDualArmTrackingEnv(prediction_horizon=-1)


def test_render_shows_the_satellite_and_pickle_round_trip():
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=1.0, render_mode="rgb_array", render_width=96, render_height=72, max_episode_steps=5
    )
    environment.reset(seed=0)
    with_object = environment.render()
    client = environment.bullet_client
    client.resetBasePositionAndOrientation(environment._object_body, [50.0, 0.0, 0.0], [0, 0, 0, 1])
    without_object = environment.render()
    assert with_object.shape == (72, 96, 3)
    assert np.mean(np.any(with_object != without_object, axis=-1)) > 0.02  # the satellite is drawn
    clone = pickle.loads(pickle.dumps(environment))
    assert clone.spin_rate == 1.0 and clone.render_mode == "rgb_array"
    clone.close()
    environment.close()


def test_gym_make_with_the_registered_id():
    if ENV_ID not in gym.registry:  # the ID the lead registers in envs/__init__.py
        gym.register(
            id=ENV_ID,
            entry_point="sb3_cher.envs.tracking_env:SpaceRobotDualArmTrackingEnv",
            max_episode_steps=200,
        )
    environment = gym.make(ENV_ID, spin_rate=1.0)
    obs, _ = environment.reset(seed=0)
    obs, *_ = environment.step(environment.action_space.sample())
    assert obs["desired_goal"].shape == (6,)
    environment.close()


class _FlippingEstimator:
    """Symmetric ICP that returns a 180-degree flip for every fifth scan (as nearly symmetric objects
    make a learned estimator do), the first scan included: every registration of such a scan is
    flipped, whichever reference the tracker registers it against."""

    def __init__(self):
        from sb3_cher.perception.estimator import PoseEstimator

        self.inner = PoseEstimator(method="symmetric_icp")
        self.scans = 0
        self._last_scan = None

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        if cloud_b is not self._last_scan:
            self.scans += 1
            self._last_scan = cloud_b
        result = self.inner.estimate(cloud_a, cloud_b, init=init, viewpoint=viewpoint)
        if self.scans % 5 == 1:
            flip = np.diag([1.0, -1.0, -1.0])
            return RegistrationEstimate(flip @ result.rotation, flip @ result.translation, 1.0, "icp")
        return result


@pytest.mark.parametrize("gate, expect_tracking", [(30.0, True), (None, False)])
def test_innovation_gate_rejects_flipped_estimates(gate, expect_tracking):
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=1.5,
        rotation_source="estimator",
        pose_estimator=_FlippingEstimator(),
        estimate_gate_deg=gate,
        center_source="true",
        max_episode_steps=30,
        scan="full_surface",
    )
    history = _run(environment, 30, seed=2)
    errors = [
        np.linalg.norm(history[k][0]["desired_goal"] - history[k + 1][1]["true_targets"])
        for k in range(15, 29)
    ]
    rejected = history[-1][1]["rejected_estimates"]
    if expect_tracking:
        # Every flip, the first estimate's included, was caught (gate or consensus), no good one.
        assert rejected == 6
        assert np.mean(errors) < 0.01, np.mean(errors)
    else:
        assert rejected == 1  # only the consensus, at the start, can still outvote a flip
        assert np.mean(errors) > 0.1, np.mean(errors)  # a flip corrupts every later estimate
    environment.close()


def test_bad_gate_is_refused():
    with pytest.raises(ValueError, match="estimate_gate_deg"):
        SpaceRobotDualArmTrackingEnv(estimate_gate_deg=0.0)


def test_predictor_arguments_inside_tracker_kwargs_join_the_envs():
    env = SpaceRobotDualArmTrackingEnv(tracker_kwargs={"predictor_kwargs": {"relock_max_deg": 30.0}})
    assert env.predictor_kwargs["relock_max_deg"] == 30.0 and "predictor_kwargs" not in env.tracker_kwargs
    assert env.predictor_kwargs["gate_deg"] == env.estimate_gate_deg  # the env's own are kept
    env.close()
    default = SpaceRobotDualArmTrackingEnv()
    assert default.predictor_kwargs["relock_max_deg"] == 30.0  # the env's default
    default.close()
    with pytest.raises(ValueError, match=r"tracker_kwargs\['predictor_kwargs'\] must be a dict"):
        SpaceRobotDualArmTrackingEnv(tracker_kwargs={"predictor_kwargs": [1]})


def test_the_spinning_satellite_is_a_task_that_owns_the_moving_goal(env):
    from sb3_cher.envs.tasks.spinning_satellite import SpinningSatellite

    task = env.satellite
    assert isinstance(task, SpinningSatellite)
    _, info = env.reset(seed=8)
    assert env.object is task.object
    np.testing.assert_allclose(task.goal(0.0), info["true_targets"])
    _, _, _, _, info = env.step(ZERO)
    np.testing.assert_allclose(env.task.goal, task.goal(env.dt))  # the reward's goal is the true target
    # Drawn axes lie on the cap of half-angle axis_tilt about the nominal axis, and fill it.
    rng = np.random.default_rng(0)
    tilts = []
    for _ in range(200):
        motion = task.reset(rng)
        assert motion.spin_rate == pytest.approx(2.0)  # the env fixes the rate
        tilts.append(np.degrees(np.arccos(np.clip(motion.axis @ task.nominal_axis, -1.0, 1.0))))
        np.testing.assert_allclose(task.goal(0.3), motion.target_positions(0.3).reshape(6))
    assert max(tilts) <= 10.0 + 1e-9 and max(tilts) > 8.0
    # Without a fixed rate each episode draws one in the range, in either direction.
    free = SpinningSatellite(env.task, env.dt, spin_rate_range=(0.5, 1.0), workspace_samples=8)
    rates = [free.reset(rng).spin_rate for _ in range(100)]
    assert all(0.5 <= abs(r) <= 1.0 for r in rates) and min(rates) < 0 < max(rates)
    assert free.reset(rng, {"spin_rate": -0.3}).spin_rate == pytest.approx(-0.3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": 0.0}, "dt"),
        ({"spin_rate": 100.0}, "spin_rate"),
        ({"spin_rate": "fast"}, "spin_rate"),
        ({"spin_rate_range": (2.0, 1.0)}, "spin_rate_range"),
        ({"axis_tilt_deg": 120.0}, "axis_tilt_deg"),
        ({"workspace_samples": 0}, "workspace_samples"),
    ],
)
def test_bad_spinning_satellite_arguments_are_refused(env, kwargs, match):
    from sb3_cher.envs.tasks.spinning_satellite import SpinningSatellite

    arguments = {"dt": env.dt, **kwargs}
    with pytest.raises(ValueError, match=match):
        SpinningSatellite(env.task, workspace_samples=arguments.pop("workspace_samples", 8), **arguments)
