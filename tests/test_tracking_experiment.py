"""Tests of ``sb3-cher experiment tracking`` (``sb3_cher.experiments.tracking``)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import sb3_cher  # noqa: F401  (registers the env IDs)
from sb3_cher.experiments import experiment_main
from sb3_cher.experiments.tracking import EpisodeTrace, episode_metrics, main, run_tracking_episode

DT = 0.05


def _circle(n: int, rate: float, phase: float = 0.0) -> np.ndarray:
    """(n, 6) two targets on circles of 0.15 m about the y axis, 1 m apart."""
    angle = phase + rate * DT * np.arange(n)
    ring = 0.15 * np.stack([np.cos(angle), np.zeros(n), np.sin(angle)], axis=1)
    return np.concatenate([ring + [0, 0.5, 0], ring + [0, -0.5, 0]], axis=1)


def _trace(true: np.ndarray, predicted: np.ndarray, tips: np.ndarray, horizon: int) -> EpisodeTrace:
    n = len(true)
    return EpisodeTrace(
        dt=DT,
        horizon=horizon,
        spin_rate=2.0,
        e1=np.linalg.norm(tips[:, :3] - true[:, :3], axis=1),
        e2=np.linalg.norm(tips[:, 3:] - true[:, 3:], axis=1),
        true_targets=true,
        predicted_targets=predicted,
        tips=tips,
        orientation_error_deg=np.full(n, 0.5),
        estimate_failed=np.zeros(n, dtype=bool),
        spin_rate_estimate=2.0,
        spin_axis_estimate=np.array([0.0, 1.0, 0.0]),
        spin_axis_true=np.array([0.0, 1.0, 0.0]),
        initial_tips=tips[0] + 0.1,
        initial_targets=true[0],
    )


def test_episode_metrics_splits_prediction_and_lag():
    n, h = 120, 2
    true = _circle(n + h, rate=2.0)
    offset = np.tile([0.01, 0.0, 0.0], 2)  # every prediction 1 cm off, per arm
    predicted = true[h:] + offset  # g_t predicts the target at t + h
    tips = np.empty((n, 6))
    tips[:h] = true[:h]
    tips[h:] = predicted[: n - h] + np.tile([0.0, 0.005, 0.0], 2)  # tip 5 mm from its goal
    trace = _trace(true[:n], predicted[:n], tips, h)
    m = episode_metrics(trace)
    assert m["prediction"] == pytest.approx(0.02, abs=1e-9)
    assert m["policy_lag"] == pytest.approx(0.01, abs=1e-9)
    assert m["eps_pg"] == pytest.approx(0.02, abs=1e-9)
    assert m["bound"] == pytest.approx(0.1 + 0.02)
    # e <= prediction + lag per arm, here sqrt(0.01^2 + 0.005^2) per arm.
    assert m["mean_second_half"] == pytest.approx(2 * np.hypot(0.01, 0.005), rel=1e-6)
    assert m["T_B"] == 0.0
    assert m["orientation_deg"] == pytest.approx(0.5)
    assert m["axis_error_deg"] == pytest.approx(0.0, abs=1e-6) and m["rate_error_pct"] == pytest.approx(0.0)


def test_episode_metrics_reports_divergence():
    n, h = 100, 1
    true = _circle(n + h, rate=2.5)
    predicted = true[h:]
    # The tips fall behind more and more: the error grows past the bound and never comes back.
    lag = np.linspace(0.0, 0.3, n)[:, None] * np.tile([1.0, 0.0, 0.0], 2)
    tips = true[:n] + lag
    m = episode_metrics(_trace(true[:n], predicted[:n], tips, h))
    assert m["T_B"] == np.inf
    assert m["late_trend"] > 0
    assert m["mean_after"] == pytest.approx(np.mean((2 * lag[:, 0])[n // 2 :]))


def test_episode_metrics_rejects_too_short_episode():
    true = _circle(3, 1.0)
    with pytest.raises(ValueError, match="longer than the horizon"):
        episode_metrics(_trace(true, true, true, horizon=2))


def test_run_tracking_episode_needs_tracking_env():
    env = gym.make("SpaceRobotDualArm-v0")
    try:
        with pytest.raises(TypeError, match="SpaceRobotDualArmTracking-v0"):
            run_tracking_episode(env, policy=None, spin_rate=1.0, seed=0)
    finally:
        env.close()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "0"], "--seeds"),
        (["--controllers", "pid"], "unknown controller"),
        (["--steps", "500"], "--steps"),
        (["--speeds", "-1"], "spin speeds"),
        (["--horizon", "0"], "horizons"),
        (["--first-seed", "99", "--seeds", "3"], "overlap the selection seeds"),
        (["--selection-seeds", "0"], "--selection-seeds"),
        (["--tracker", "[1]"], "--tracker must be a JSON object"),
    ],
)
def test_bad_options_raise(argv, message):
    with pytest.raises(ValueError, match=message):
        main(argv)


def test_experiment_writes_table_plot_and_json(tmp_path):
    """A small real run: CHER with ICP pose estimates on LiDAR views at 2.5 rad/s, and its exact-rotation
    twin, on two evaluated seeds."""
    argv = ["--speeds", "2.5", "--steps", "24", "--horizon", "2", "--rotation-source", "icp"]
    argv += ["--seeds", "2", "--output", str(tmp_path), "--no-progress"]
    argv += ["--tracker", '{"keyframe_spacing_deg": 20.0}']  # the default value, passed on and recorded
    assert experiment_main(["tracking", *argv]) == 0
    assert (tmp_path / "tracking.png").stat().st_size > 10_000
    text = (tmp_path / "tracking.md").read_text()
    assert "sb3-cher experiment tracking" in text and "| CHER (icp) | 2.5 |" in text
    assert "| CHER (exact rotations) | 2.5 |" in text and "Where the error comes from" in text
    assert "seeds 1000..1001, used to choose nothing" in text and "(seed 100" in text
    assert "| seed 1000 | seed 1001 |" in text and "Where the estimates came from" in text
    record = json.loads((tmp_path / "tracking.json").read_text())
    assert record["horizon"] == 2 and record["sweep"] == {} and record["seeds"] == [1000, 1001]
    assert record["scan"] == "lidar" and record["lidar_config"]["ray_budget"] == 2000
    assert record["tracker_kwargs"] == {"keyframe_spacing_deg": 20.0}
    assert 'tracker arguments `{"keyframe_spacing_deg": 20.0}`' in text
    cher = record["metrics"]["cher"]["2.5"]
    assert cher["worst_mean_after"] == max(cher["per_seed_mean_after"])
    assert cher["icp_estimates"] > 0 and cher["keyframes"] >= 2
    # The ICP chain estimates the rotation to well under a degree and no scan fails.
    assert cher["orientation_deg"] < 2.0
    assert cher["failed_estimates"] == 0
    assert cher["axis_error_deg"] < 2.0 and cher["rate_error_pct"] < 5.0
    assert np.isfinite(cher["mean_second_half"]) and cher["bound"] >= 0.1


def test_the_sweep_picks_one_setting_whose_worst_speed_is_best_on_the_selection_seeds(tmp_path):
    argv = ["--speeds", "0.5", "3.0", "--steps", "20", "--horizons", "1", "3", "--seeds", "1"]
    argv += ["--action-scales", "0.3", "0.45", "--selection-seeds", "1", "--rotation-source", "true"]
    argv += ["--output", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    record = json.loads((tmp_path / "tracking.json").read_text())
    sweep = record["sweep"]
    assert sorted(sweep) == ["0.3/1", "0.3/3", "0.45/1", "0.45/3"]
    best = min(sweep, key=lambda k: max(sweep[k][w]["mean_second_half"] for w in ("0.5", "3.0")))
    assert f"{record['action_scale']:g}/{record['horizon']}" == best
    for speed in ("0.5", "3.0"):  # one setting for every speed unless --per-speed
        assert record["horizon_by_speed"][speed] == record["horizon"]
        assert record["action_scale_by_speed"][speed] == record["action_scale"]
    assert record["selection_seeds"] == [100] and record["seeds"] == [1000]
    text = (tmp_path / "tracking.md").read_text()
    assert "selection seeds 100..100" in text and "**chosen**" in text
