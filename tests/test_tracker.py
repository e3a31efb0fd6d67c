"""Tests of the TargetTracker (sb3_cher/tracking/tracker.py): scans in, predicted targets out, no env."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sb3_cher.common.so3 import log_map
from sb3_cher.tracking import SpinningObject
from sb3_cher.tracking.tracker import GroundTruthEstimator, RegistrationEstimate, TargetTracker

DT = 0.05
#: Roughly the tracking env's satellite: centre and nominal spin axis.
CENTER = np.array([0.93, 0.0, 0.46])
AXIS = np.array([0.19, 1.0, 0.0]) / np.linalg.norm([0.19, 1.0, 0.0])
FLIP = np.diag([1.0, -1.0, -1.0])


def _satellite(rate: float, seed: int = 0) -> SpinningObject:
    angle = np.random.default_rng(seed).uniform(0, 2 * np.pi)
    return SpinningObject.satellite(CENTER, AXIS, rate, target_axial_offset=0.675, initial_angle=angle)


class _AlteredTruth:
    """Base of the altered ground truths below: scans are known by identity, so the copies the tracker
    thins (``voxel_size``) are stamped through the inner estimator."""

    inner: GroundTruthEstimator

    def stamp_derived(self, derived: np.ndarray, source: np.ndarray) -> None:
        self.inner.stamp_derived(derived, source)


class _Flipping(_AlteredTruth):
    """The ground truth, flipped by half a turn for the scans of the given steps (1-based), as a nearly
    symmetric object makes an estimator do (every registration of such a scan is flipped, whichever
    reference scan the tracker registers it against)."""

    def __init__(self, inner: GroundTruthEstimator, flipped_steps: set[int]) -> None:
        self.inner, self.flipped, self.calls = inner, flipped_steps, 0

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        self.calls += 1
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        if round(self.inner._time_of(cloud_b, "cloud_b") / DT) in self.flipped:
            return RegistrationEstimate(FLIP @ result.rotation, FLIP @ result.translation)
        return result


def _track_truth(obj, tracker, estimator, steps, dropped=frozenset(), rng_seed=0):
    """Run the tracker on surface samples with the ground-truth estimator; the targets' error each step
    (sum over both, m; NaN before the spin is accepted)."""
    rng = np.random.default_rng(rng_seed)
    estimator.bind(obj.relative_rotation, obj.center, rng)
    scan = obj.sample_surface(0.0, 128, 0.0, rng)
    estimator.stamp(scan, 0.0)
    tracker.reset(scan, obj.target_positions(0.0), 0.0)
    errors, statuses = [], []
    for k in range(1, steps + 1):
        t = k * DT
        scan = None if k in dropped else obj.sample_surface(t, 128, 0.0, rng)
        if scan is not None:
            estimator.stamp(scan, t)
        statuses.append(tracker.update(scan, t).status)
        error = np.nan
        if tracker.ready:
            error = np.linalg.norm(tracker.predictor.predict(0) - obj.target_positions(t), axis=1).sum()
        errors.append(error)
    return np.array(errors), statuses


def test_ground_truth_estimator_needs_the_scan_times():
    obj = _satellite(2.0)
    truth = GroundTruthEstimator()
    a, b = np.zeros((20, 3)), np.ones((20, 3))
    with pytest.raises(RuntimeError, match="bind"):
        truth.estimate(a, b)
    truth.bind(obj.relative_rotation, obj.center)
    truth.stamp(a, 0.1)
    with pytest.raises(ValueError, match="cloud_b was not stamped"):
        truth.estimate(a, b)
    truth.stamp(b, 0.4)
    result = truth.estimate(a, b)
    np.testing.assert_allclose(result.rotation, obj.relative_rotation(0.1, 0.4))
    # A rotation about the centre: b = R (a - c) + c, so t = (I - R) c.
    np.testing.assert_allclose(result.translation, (np.eye(3) - result.rotation) @ obj.center)
    with pytest.raises(ValueError, match="noise_deg"):
        GroundTruthEstimator(noise_deg=-1.0)


def test_exact_estimates_track_and_give_the_centre_from_the_transforms():
    obj = _satellite(2.0)
    estimator = GroundTruthEstimator()
    tracker = TargetTracker(estimator, DT, horizon_steps=2)
    errors, statuses = _track_truth(obj, tracker, estimator, 60)
    assert statuses[:2] == ["pending", "pending"] and statuses[2] == "accepted"  # the consensus of 3
    # The centre estimate starts at the first scan's centroid: a transient of a few mm, then exact.
    assert np.max(errors[20:]) < 1e-3 and errors[-1] < 1e-4
    # The first scan's centroid is off the centre; the transforms put the estimate on the spin axis.
    offset = tracker.center - obj.center
    assert np.linalg.norm(offset - (offset @ obj.axis) * obj.axis) < 1e-4  # the prior weighs a little
    truth = obj.target_positions(62 * DT)
    np.testing.assert_allclose(tracker.predicted_targets(), truth, atol=1e-6)  # two steps ahead
    assert tracker.counters()["other_estimates"] == 60 and tracker.rejected == 0


@pytest.mark.parametrize("flipped", [{1}, {1, 2}, {30}], ids=["first", "first two", "mid-episode"])
def test_flipped_estimates_never_corrupt_the_episode(flipped):
    obj = _satellite(1.5, seed=2)
    truth = GroundTruthEstimator()
    tracker = TargetTracker(_Flipping(truth, flipped), DT)
    errors, statuses = _track_truth(obj, tracker, truth, 60)
    assert tracker.rejected == len(flipped)  # the flips, and no good estimate
    assert tracker.predictor.n_updates == 60 - len(flipped) and "rejected" not in statuses[: max(flipped) - 1]
    assert np.nanmax(errors[20:]) < 1e-3 and errors[-1] < 1e-4


class _SlidingAgainstNewest(_AlteredTruth):
    """The ground truth, except that registrations against the newest keyframe slide 40 deg off for the
    scans of the given steps (as ICP does on a view dominated by one face)."""

    def __init__(self, inner: GroundTruthEstimator, steps: set[int]) -> None:
        self.inner, self.steps, self.tracker = inner, steps, None

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        step = round(self.inner._time_of(cloud_b, "cloud_b") / DT)
        if step in self.steps and cloud_a is self.tracker._keyframes[-1].cloud:
            slide = Rotation.from_rotvec(np.deg2rad(40.0) * AXIS).as_matrix()
            return RegistrationEstimate(slide @ result.rotation, result.translation)
        return result


def test_a_registration_that_slides_against_one_keyframe_is_outvoted():
    """Once the spin is accepted each scan is registered against several reference scans; the best fit
    within the gate wins, so one sliding registration is neither fused nor a rejection. With one
    candidate keyframe the same scans are rejected."""
    obj = _satellite(1.5, seed=3)
    rejected = {}
    for candidates in (1, 2):
        truth = GroundTruthEstimator()
        sliding = _SlidingAgainstNewest(truth, set(range(20, 26)))
        tracker = TargetTracker(sliding, DT, candidate_keyframes=candidates)
        sliding.tracker = tracker
        errors, statuses = _track_truth(obj, tracker, truth, 40)
        rejected[candidates] = tracker.rejected
        assert np.nanmax(errors[15:]) < 1e-3  # rejected or outvoted, the slide never reaches the filters
    assert rejected[2] == 0 and rejected[1] >= 3, rejected
    assert tracker.registrations >= 40 + 30  # two reference scans per step once the spin is accepted


def test_dropouts_coast_and_missing_steps_are_coasted_too():
    obj = _satellite(2.5)
    estimator = GroundTruthEstimator()
    tracker = TargetTracker(estimator, DT)
    errors, statuses = _track_truth(obj, tracker, estimator, 40, dropped=frozenset({2, 10, 11, 12}))
    assert tracker.dropouts == 4 and statuses[9:12] == ["coasted"] * 3
    assert np.max(errors[25:]) < 1e-3  # coasting on a good spin estimate follows the target
    before = tracker.predictor.steps
    step = tracker.update(obj.sample_surface(43 * DT, 128), 43 * DT)  # steps 41 and 42 never came
    assert tracker.predictor.steps == before + 3 and step.status == "coasted"  # not stamped: failed
    assert "estimate failed" in step.reason and tracker.failed_estimates == 1


def test_bad_input_is_refused():
    estimator = GroundTruthEstimator()
    with pytest.raises(TypeError, match="estimate"):
        TargetTracker(object(), DT)
    with pytest.raises(ValueError, match="keyframe_spacing_deg"):
        TargetTracker(estimator, DT, keyframe_spacing_deg=0.0)
    with pytest.raises(ValueError, match="gate_deg"):
        TargetTracker(estimator, DT, predictor_kwargs={"gate_deg": -3.0})
    tracker = TargetTracker(estimator, DT)
    with pytest.raises(RuntimeError, match="reset"):
        tracker.update(np.zeros((30, 3)), DT)
    with pytest.raises(ValueError, match="at least 16 points"):
        tracker.reset(np.zeros((5, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\) or \(N, 6\)"):
        tracker.reset(np.zeros((30, 4)), np.zeros((2, 3)))
    tracker.reset(np.random.default_rng(0).normal(size=(30, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="one step"):
        tracker.update(np.zeros((30, 3)), 0.0)
    with pytest.raises(ValueError, match="NaN"):
        tracker.update(np.full((30, 3), np.nan), DT)


# ---------------------------------------------------------------- LiDAR views and the real estimators
#: A finer ray grid than the env's default (a 100 x 70 deg field of view, 2000 rays: about 1.9 deg
#: between rays instead of 4.3): the setting the tracking experiment uses (docs/results/tracking.md).
FINE_LIDAR = {"horizontal_fov_deg": 100.0, "vertical_fov_deg": 70.0, "ray_budget": 2000}


@pytest.fixture(scope="module")
def lidar():
    from sb3_cher.envs.sensors.lidar import LidarSensor

    sensor = LidarSensor(FINE_LIDAR, _satellite(1.0).boxes, CENTER)
    yield sensor
    sensor.close()


def _lidar_run(lidar, tracker, obj, steps, dropped=frozenset(), seed=0):
    """Track LiDAR views (the robot's base at the origin); per step the tracker's step, the orientation
    error (deg) and the targets' error (m, sum over both)."""
    rng = np.random.default_rng(seed)
    viewpoint = lidar.world_pose(np.zeros(3), np.eye(3))[0]

    def scan(t):
        return lidar.cast(np.zeros(3), np.eye(3), obj.center, obj.orientation(t), rng).points

    tracker.reset(scan(0.0), obj.target_positions(0.0), 0.0)
    rows = []
    for k in range(1, steps + 1):
        t = k * DT
        step = tracker.update(None if k in dropped else scan(t), t, viewpoint=viewpoint)
        if tracker.ready:
            rotation_error = np.degrees(
                np.linalg.norm(log_map(tracker.orientation @ obj.relative_rotation(0, t).T))
            )
            target_error = np.linalg.norm(
                tracker.predictor.predict(0) - obj.target_positions(t), axis=1
            ).sum()
        else:
            rotation_error = target_error = np.nan
        rows.append((step, rotation_error, target_error))
    return rows


def test_partial_views_switch_keyframes_and_keep_the_chain(lidar):
    """Symmetric ICP alone on the LiDAR's self-occluded views: the visible side changes as the satellite
    turns, so the tracker adds keyframes, and the centre comes from the transforms."""
    from sb3_cher.perception.estimator import PoseEstimator

    obj = _satellite(2.0, seed=1)
    tracker = TargetTracker(PoseEstimator(method="symmetric_icp"), DT)
    rows = _lidar_run(lidar, tracker, obj, 50)
    assert tracker.num_keyframes >= 4  # 2 rad/s for 2.5 s: 286 deg, a keyframe every 20 deg or less
    assert tracker.rejected == 0
    rotation_errors = np.array([r[1] for r in rows[5:]])
    assert np.max(rotation_errors) < 10.0, rotation_errors
    offset = tracker.center - obj.center
    assert np.linalg.norm(offset - (offset @ obj.axis) * obj.axis) < 0.03


def test_reacquisition_after_dropped_scans_asks_the_network(lidar):
    """At 3 rad/s, 4 dropped scans in a row (34 deg between the last keyframe and the next scan): the
    tracker asks the network-first estimator for a global estimate, the gate checks it against the
    coasted prediction, and the chain is back on (the shipped estimator)."""
    from sb3_cher.perception.estimator import PoseEstimator

    estimator = PoseEstimator.pretrained(method="hybrid")
    network_first = PoseEstimator(method="hybrid", model=estimator.model, cascade_fitness=None)
    obj = _satellite(3.0)
    tracker = TargetTracker(estimator, DT, global_estimator=network_first, reacquire_after=3)
    dropped = frozenset(range(21, 25))
    rows = _lidar_run(lidar, tracker, obj, 36, dropped=dropped)
    calls_before = sum(r[0].network_calls for r in rows[:20])
    back = rows[24][0]  # step 25, the first scan after the dropouts
    assert [r[0].status for r in rows[20:24]] == ["coasted"] * 4 and tracker.dropouts == 4
    assert back.network_calls >= 1 and tracker.network_calls >= calls_before + 1
    assert back.status == "accepted"
    before = np.mean([r[2] for r in rows[15:20]])
    after = np.mean([r[2] for r in rows[30:36]])
    assert after < max(2 * before, 0.05), (before, after)  # the tracking error recovers


class _Shortfall(_AlteredTruth):
    """The ground truth, every registration falling short of the true rotation by ``share`` of its
    angle (as ICP's bias on partial views does): a keyframe chain built from it drifts along a turn."""

    def __init__(self, inner: GroundTruthEstimator, share: float) -> None:
        self.inner, self.share = inner, share

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        rotvec = Rotation.from_matrix(result.rotation).as_rotvec()
        rotation = Rotation.from_rotvec((1 - self.share) * rotvec).as_matrix()
        return RegistrationEstimate(rotation, (np.eye(3) - rotation) @ self.inner._center)


def _orientation_errors(obj, tracker, estimator, steps):
    """The tracker's orientation error (deg) each step (NaN before the spin is accepted)."""
    rng = np.random.default_rng(0)
    estimator.bind(obj.relative_rotation, obj.center, rng)
    scan = obj.sample_surface(0.0, 128, 0.0, rng)
    estimator.stamp(scan, 0.0)
    tracker.reset(scan, obj.target_positions(0.0), 0.0)
    errors = []
    for k in range(1, steps + 1):
        scan = obj.sample_surface(k * DT, 128, 0.0, rng)
        estimator.stamp(scan, k * DT)
        tracker.update(scan, k * DT)
        error = np.nan
        if tracker.ready:
            truth = obj.relative_rotation(0.0, k * DT)
            error = np.degrees(np.linalg.norm(log_map(tracker.orientation.T @ truth)))
        errors.append(error)
    return np.array(errors)


def test_the_loop_closure_takes_the_chain_drift_out_of_later_turns():
    """Registrations 3 % short of the truth: without the loop closure the orientation error grows along
    every turn and comes back each turn (the keyframes keep it); closing the loop once, at the end of the
    first turn, spreads it over the chain and later turns stay within a fraction of it."""
    obj = _satellite(2.5, seed=4)
    later_turns = {}
    for loop_closure in (False, True):
        truth = GroundTruthEstimator()
        # The raw chain (no orientation filter), whose drift the loop closure measures.
        tracker = TargetTracker(
            _Shortfall(truth, 0.03), DT, loop_closure=loop_closure, orientation_drift_share=None
        )
        errors = _orientation_errors(obj, tracker, truth, 200)
        later_turns[loop_closure] = errors[100:]
        assert tracker.counters()["loop_closures"] == int(loop_closure) and tracker.rejected == 0
        assert np.nanmax(errors[:40]) > 5.0  # the first turn drifts either way
    assert np.mean(later_turns[False]) > 4.0 and np.max(later_turns[False]) > 8.0
    assert np.mean(later_turns[True]) < 0.1 * np.mean(later_turns[False])
    assert np.max(later_turns[True]) < 1.0


def test_axis_keyframes_take_the_off_axis_drift_out_of_the_chain():
    """Registrations with a random 1 deg error each: the keyframe chain random-walks off the spin axis
    along the first turn, and every later turn comes back to those keyframes. Kept on the rotations
    about the axis the registrations imply, the keyframes lose that part of their error."""
    obj = _satellite(2.5, seed=4)
    keyframe_errors = {}
    for axis_keyframes in (False, True):
        truth = GroundTruthEstimator(noise_deg=1.0)
        tracker = TargetTracker(truth, DT, axis_keyframes=axis_keyframes, orientation_drift_share=None)
        _orientation_errors(obj, tracker, truth, 200)
        assert tracker.rejected == 0 and tracker.num_keyframes >= 10
        axis = tracker.chain_axis()
        assert np.degrees(np.arccos(abs(axis @ obj.axis))) < 1.0
        keyframe_errors[axis_keyframes] = errors = []
        for key in tracker._keyframes:
            error = log_map(key.orientation.T @ obj.relative_rotation(0.0, key.time))
            errors.append(np.degrees(np.linalg.norm(error)))
            if axis_keyframes:  # what is left is along the axis
                assert np.degrees(np.linalg.norm(np.cross(error, obj.axis))) < 0.6
    assert np.mean(keyframe_errors[True]) < 0.7 * np.mean(keyframe_errors[False]), keyframe_errors


class _PoorView(_AlteredTruth):
    """The ground truth, except that for the scans of the given steps every registration matches few
    points (fitness 0.35) and is 3 deg off (inside the gate), as on a view the keyframes do not cover."""

    def __init__(self, inner: GroundTruthEstimator, steps: set[int]) -> None:
        self.inner, self.steps = inner, steps

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        if round(self.inner._time_of(cloud_b, "cloud_b") / DT) in self.steps:
            off = Rotation.from_rotvec(np.deg2rad(3.0) * np.array([0.0, 0.0, 1.0])).as_matrix()
            return RegistrationEstimate(off @ result.rotation, result.translation, fitness=0.35)
        return result


def test_the_orientation_filter_weights_poor_fits_down():
    """A stretch of poor fits 3 deg off: taken as they are they move the orientation by their error, and
    the keyframes they make keep it; filtered (``orientation_drift_deg`` or
    ``orientation_drift_share``), weighted by their fit, the spin model carries the orientation through."""
    obj = _satellite(2.0, seed=5)
    during, after = {}, {}
    settings = {
        "raw": dict(orientation_drift_share=None),
        "fixed": dict(
            orientation_drift_deg=0.1, orientation_drift_share=None, orientation_rate_uncertainty=False
        ),
        # 0.4 deg a step at 2 rad/s
        "share": dict(orientation_drift_share=0.07, orientation_rate_uncertainty=False),
        "default": {},  # the share plus the spin filter's rate uncertainty (0.17 deg a step here)
    }
    for name, kwargs in settings.items():
        truth = GroundTruthEstimator()
        tracker = TargetTracker(_PoorView(truth, set(range(40, 50))), DT, **kwargs)
        errors = _orientation_errors(obj, tracker, truth, 70)
        during[name], after[name] = errors[39:49], errors[50:]
        assert tracker.rejected == 0
    # Unfiltered, the poor fits also become keyframes (their fit is poor), and pass their error on.
    assert np.max(during["raw"]) > 2.5 and np.max(after["raw"]) > 2.5
    assert np.max(during["fixed"]) < 0.5 and np.max(after["fixed"]) < 0.5, (during, after)
    # The share lets the orientation follow the estimates more at 2 rad/s (measured 1.16 deg during,
    # 1.09 deg after): a fifth of the raw chain's error.
    assert np.max(during["share"]) < 1.5 and np.max(after["share"]) < 1.5, (during, after)
    # The default also widens the filter by the rate's uncertainty, so it follows the poor fits more
    # (measured 1.63 deg during, 2.62 after): still about a third of the raw chain's 7.7 deg.
    assert np.max(during["default"]) < 2.0 and np.max(after["default"]) < 0.5 * np.max(after["raw"]), (
        during,
        after,
    )
    with pytest.raises(ValueError, match="orientation_drift_deg"):
        TargetTracker(truth, DT, orientation_drift_deg=0.0)
    with pytest.raises(ValueError, match="estimate_std_deg"):
        TargetTracker(truth, DT, estimate_std_deg=float("nan"))


def test_center_on_axis_gives_the_centre_rotations_about_the_chain_axis():
    """With ``center_on_axis`` the centre estimate gets each registration's rotation as the nearest one
    about the chain's axis, the translation moved so that the reference cloud's centroid maps to the
    same point; with exact estimates the centre still converges on the truth."""
    obj = _satellite(2.0, seed=6)
    truth = GroundTruthEstimator(noise_deg=1.0)
    tracker = TargetTracker(truth, DT, center_on_axis=True)
    _orientation_errors(obj, tracker, truth, 40)
    axis = tracker.chain_axis()
    key = tracker._keyframes[0]
    rng = np.random.default_rng(1)
    rotation = Rotation.from_rotvec(rng.normal(size=3) * 0.2).as_matrix()
    translation = rng.normal(size=3)
    on_axis, moved = tracker._center_measurement(key, rotation, translation)
    assert np.degrees(np.linalg.norm(np.cross(log_map(on_axis), axis))) < 1e-6  # about the axis
    centroid = key.cloud[:, :3].mean(axis=0)
    np.testing.assert_allclose(on_axis @ centroid + moved, rotation @ centroid + translation, atol=1e-12)
    off = TargetTracker(truth, DT)
    kept = off._center_measurement(key, rotation, translation)
    assert kept[0] is rotation and kept[1] is translation
    exact = GroundTruthEstimator()
    tracker = TargetTracker(exact, DT, center_on_axis=True)
    _orientation_errors(obj, tracker, exact, 80)
    radial = tracker.center - obj.center
    radial -= (radial @ obj.axis) * obj.axis
    assert np.linalg.norm(radial) < 1e-3
    with pytest.raises(TypeError, match="center_on_axis"):
        TargetTracker(exact, DT, center_on_axis="yes")


def test_nearest_rotation_about_an_axis():
    from sb3_cher.common.so3 import exp_map, nearest_rotation_about

    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    for angle in (0.0, 0.4, 2.0, -3.0, np.pi):
        exact = exp_map(axis * angle)
        assert np.allclose(nearest_rotation_about(exact, axis), exact, atol=1e-9)
        assert np.allclose(nearest_rotation_about(exact, -2 * axis), exact, atol=1e-9)  # sign, scale
        perturbed = exp_map(np.cross(axis, rng.normal(size=3)) * 0.02) @ exact
        nearest = nearest_rotation_about(perturbed, axis)
        turn = log_map(nearest)
        assert np.linalg.norm(np.cross(turn, axis)) < 1e-9  # about the axis
        # nearer the perturbed rotation than the exact one, or as near
        assert np.trace(nearest.T @ perturbed) >= np.trace(exact.T @ perturbed) - 1e-12


def test_loop_closure_settings_are_checked():
    truth = GroundTruthEstimator()
    assert TargetTracker(truth, DT).loop_closure is False  # an option: see docs/modules/tracking.md
    with pytest.raises(TypeError, match="loop_closure"):
        TargetTracker(truth, DT, loop_closure="yes")
    with pytest.raises(ValueError, match="loop_measurements"):
        TargetTracker(truth, DT, loop_closure=True, loop_measurements=0)
    with pytest.raises(ValueError, match="loop_tolerance_deg"):
        TargetTracker(truth, DT, loop_closure=True, loop_tolerance_deg=float("nan"))
    with pytest.raises(TypeError, match="axis_keyframes"):
        TargetTracker(truth, DT, axis_keyframes=1)
    with pytest.raises(ValueError, match="axis_keyframes_after_deg"):
        TargetTracker(truth, DT, axis_keyframes=True, axis_keyframes_after_deg=-1.0)


def test_the_default_orientation_filter_widens_with_the_rate_uncertainty():
    """By default the orientation is filtered with a share of the step's rotation plus the spin filter's
    rate uncertainty; the rate term only applies to a filtered orientation, and a bad flag is refused."""
    truth = GroundTruthEstimator()
    default = TargetTracker(truth, DT).predictor
    assert default.filters_orientation and default.orientation_noise_share == 0.07
    assert default.orientation_rate_uncertainty
    assert not TargetTracker(
        truth, DT, orientation_rate_uncertainty=False
    ).predictor.orientation_rate_uncertainty
    raw = TargetTracker(truth, DT, orientation_drift_share=None).predictor
    assert not raw.filters_orientation and not raw.orientation_rate_uncertainty
    # A filter asked for through the predictor's own arguments gets the rate term too.
    fixed = TargetTracker(
        truth, DT, orientation_drift_share=None, predictor_kwargs={"orientation_noise": 0.002}
    )
    assert fixed.predictor.orientation_rate_uncertainty
    with pytest.raises(TypeError, match="orientation_rate_uncertainty"):
        TargetTracker(truth, DT, orientation_rate_uncertainty="yes")


def test_voxel_thinned_scans_keep_their_time_for_the_ground_truth_and_track_exactly():
    """With ``voxel_size`` every scan is thinned on a voxel grid before anything else (the first keyframe
    and the first centroid too); the ground-truth estimator still finds each thinned scan's time."""
    obj = _satellite(2.0)
    estimator = GroundTruthEstimator()
    tracker = TargetTracker(estimator, DT, voxel_size=0.2)
    errors, statuses = _track_truth(obj, tracker, estimator, 40)
    assert 16 <= len(tracker._keyframes[0].cloud) < 128  # the 128-point scan was thinned
    assert statuses[2] == "accepted" and tracker.failed_estimates == 0
    assert np.max(errors[25:]) < 1e-3
    # A grid coarse enough to leave fewer than ``min_points`` points makes the scan a dropout.
    coarse = TargetTracker(estimator, DT, voxel_size=5.0)
    with pytest.raises(ValueError, match="at least 16 points"):
        coarse.reset(obj.sample_surface(0.0, 128), obj.target_positions(0.0))
    for bad in (0.0, -1.0, np.nan, "0.01", True):
        with pytest.raises(ValueError, match="voxel_size"):
            TargetTracker(estimator, DT, voxel_size=bad)


class _TranslationSlip(_AlteredTruth):
    """The ground truth, except that the scans of the given steps come back with the right rotation and
    a translation 0.3 m off (as a registration of a view the keyframe hardly overlaps can)."""

    def __init__(self, inner: GroundTruthEstimator, steps: set[int]) -> None:
        self.inner, self.steps = inner, steps

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        if round(self.inner._time_of(cloud_b, "cloud_b") / DT) in self.steps:
            return RegistrationEstimate(result.rotation, result.translation + np.array([0.0, 0.0, 0.3]))
        return result


def test_the_center_gate_keeps_a_slipped_translation_out_of_the_centre():
    """One transform 0.3 m off after the centre has settled: without the gate the least-squares centre
    follows it a long way off the axis; with ``center_gate`` it is kept out and the centre stays exact."""
    obj = _satellite(2.5, seed=3)
    off_axis = {}
    for gate in (None, 0.1):
        truth = GroundTruthEstimator()
        tracker = TargetTracker(_TranslationSlip(truth, {12}), DT, center_gate=gate)
        _track_truth(obj, tracker, truth, 13)
        offset = tracker.center - obj.center
        off_axis[gate] = np.linalg.norm(offset - (offset @ obj.axis) * obj.axis)
        assert tracker.center_gated == (0 if gate is None else 1)
    assert off_axis[None] > 0.02 and off_axis[0.1] < 1e-3, off_axis
    for bad in (0.0, "0.1", True):
        with pytest.raises(ValueError, match="center_gate"):
            TargetTracker(GroundTruthEstimator(), DT, center_gate=bad)
    for bad in (-1, 2.5, "5", None):
        with pytest.raises(ValueError, match="center_gate_after"):
            TargetTracker(GroundTruthEstimator(), DT, center_gate_after=bad)


def _patch_first_run(lidar, tracker, obj, steps, points=40):
    """Like :func:`_lidar_run`, but the first scan keeps only its ``points`` returns nearest the sensor
    (the part of the object just in front of it, as an antenna tip a few cm from the LiDAR is): per step
    the orientation error (deg, NaN before the spin is accepted)."""
    rng = np.random.default_rng(0)
    viewpoint = lidar.world_pose(np.zeros(3), np.eye(3))[0]

    def scan(t):
        return lidar.cast(np.zeros(3), np.eye(3), obj.center, obj.orientation(t), rng).points

    full = scan(0.0)
    nearest = full[np.argsort(np.linalg.norm(full[:, :3] - viewpoint, axis=1))[:points]]
    tracker.reset(nearest, obj.target_positions(0.0), 0.0, viewpoint=viewpoint)
    errors = []
    for k in range(1, steps + 1):
        t = k * DT
        tracker.update(scan(t), t, viewpoint=viewpoint)
        error = np.nan
        if tracker.ready:
            error = np.degrees(np.linalg.norm(log_map(tracker.orientation @ obj.relative_rotation(0, t).T)))
        errors.append(error)
    return np.array(errors)


def test_a_first_scan_that_pins_little_rotation_is_replaced_as_the_anchor(lidar):
    """A first scan of 40 returns just in front of the sensor barely constrains the rotation: the next
    full view, with many times its rotational information, becomes the anchor; its orientation since the
    reset is carried back on the consensus rate, and the targets designated on the first scan are
    tracked. Without it the first estimates never agree on a spin, or agree on a wrong one."""
    from sb3_cher.perception.estimator import PoseEstimator

    obj = _satellite(2.0, seed=1)
    tracker = TargetTracker(PoseEstimator(method="symmetric_icp"), DT)
    errors = _patch_first_run(lidar, tracker, obj, 40)
    anchor = tracker._keyframes[0]
    assert tracker.reanchors == 1 == tracker.counters()["reanchors"] and anchor.time == pytest.approx(DT)
    anchor_error = np.linalg.norm(log_map(anchor.orientation @ obj.relative_rotation(0.0, DT).T))
    assert np.degrees(anchor_error) < 0.5
    assert np.nanmax(errors[10:]) < 5.0, errors
    target_error = np.linalg.norm(tracker.predictor.predict(0) - obj.target_positions(40 * DT), axis=1).sum()
    assert target_error < 0.03

    kept = TargetTracker(PoseEstimator(method="symmetric_icp"), DT, reanchor_ratio=None)
    errors = _patch_first_run(lidar, kept, obj, 40)
    assert kept.reanchors == 0
    assert not (kept.ready and np.nanmax(errors[10:]) < 10.0), errors
    with pytest.raises(ValueError, match="reanchor_ratio"):
        TargetTracker(PoseEstimator(method="symmetric_icp"), DT, reanchor_ratio=1.0)


def test_a_degenerate_first_scan_pins_nothing_and_the_next_view_becomes_the_anchor(lidar):
    """A first scan on a line (the estimator refuses it as degenerate) counts as no rotational
    information: the next scan becomes the anchor instead of every registration failing."""
    from sb3_cher.perception.estimator import PoseEstimator

    estimator = PoseEstimator(method="symmetric_icp")
    line = CENTER + np.linspace(-0.2, 0.2, 30)[:, None] * np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="degenerate|collinear"):
        estimator.rotation_information(line)
    obj = _satellite(1.0, seed=2)
    viewpoint = lidar.world_pose(np.zeros(3), np.eye(3))[0]
    scan = lidar.cast(
        np.zeros(3), np.eye(3), obj.center, obj.orientation(DT), np.random.default_rng(0)
    ).points
    assert np.trace(estimator.rotation_information(scan, viewpoint=viewpoint)) > 0
    tracker = TargetTracker(estimator, DT)
    tracker.reset(line, obj.target_positions(0.0), 0.0, viewpoint=viewpoint)
    step = tracker.update(scan, DT, viewpoint=viewpoint)
    assert tracker.reanchors == 1 and step.status == "coasted" and "re-anchored" in step.reason


class _Slide(_AlteredTruth):
    """The ground truth, except that for the scans of the given steps every registration slides 1.5 deg
    further a step about an axis across the spin (fit 0.9, inside the gate), as ICP does on a view
    that hardly constrains one direction."""

    def __init__(self, inner: GroundTruthEstimator, steps: range) -> None:
        self.inner, self.steps = inner, steps

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        step = round(self.inner._time_of(cloud_b, "cloud_b") / DT)
        if step in self.steps:
            angle = np.deg2rad(1.5 * (1 + step - self.steps.start))
            off = Rotation.from_rotvec(angle * np.array([1.0, 0.0, 0.0])).as_matrix()
            return RegistrationEstimate(off @ result.rotation, result.translation, fitness=0.9)
        return result


def test_a_keyframe_off_the_spin_model_is_refused():
    """A run of registrations that slide away from the truth: the orientation filter follows them, and
    without the check the keyframe made meanwhile keeps the slid state after the run; with
    ``keyframe_model_deg`` (2 deg; off by default) it is refused (counted), and the chain is back on the
    truth after the run."""
    obj = _satellite(2.0, seed=5)
    after = {}
    for name, kwargs in {"off": {}, "on": dict(keyframe_model_deg=2.0)}.items():
        truth = GroundTruthEstimator()
        tracker = TargetTracker(_Slide(truth, range(40, 46)), DT, **kwargs)
        errors = _orientation_errors(obj, tracker, truth, 80)
        after[name] = errors[55:]
        if name == "on":
            assert (
                tracker.keyframes_refused >= 1
                and tracker.counters()["keyframes_refused"] == tracker.keyframes_refused
            )
    assert np.max(after["off"]) > 2.0, after
    # Measured: 2.4 deg off after the run without the check, 0.77 deg with it.
    assert np.max(after["on"]) < 0.5 * np.max(after["off"]), after
    with pytest.raises(ValueError, match="keyframe_model_deg"):
        TargetTracker(truth, DT, keyframe_model_deg=0.0)


class _WeakDirectionSlide(_AlteredTruth):
    """The ground truth, except that for the scans of the given steps every registration slides about
    an axis across the spin (up to ``slide_deg``, fit 0.8, inside the gate), and says so: its rotation
    information is ``weak`` along that axis and ``strong`` across it, as a registration on a view that
    barely pins one direction (measured on a fresh 0.5 rad/s episode: eigenvalues 1 / 189 / 406, the
    registrations 2-14 deg off). Every other registration is exact, with isotropic information."""

    def __init__(self, inner: GroundTruthEstimator, steps: range, slide_deg: float = 12.0) -> None:
        self.inner, self.steps, self.slide = inner, steps, np.deg2rad(slide_deg)
        self.weak_axis = np.array([1.0, 0.0, 0.0])

    def estimate(self, cloud_a, cloud_b, init=None, viewpoint=None, information=False):
        result = self.inner.estimate(cloud_a, cloud_b, init, viewpoint)
        step = round(self.inner._time_of(cloud_b, "cloud_b") / DT)
        strong = 200.0
        if step not in self.steps:
            return RegistrationEstimate(
                result.rotation, result.translation, rotation_information=strong * np.eye(3)
            )
        angle = self.slide * (1 + step - self.steps.start) / len(self.steps)
        off = Rotation.from_rotvec(angle * self.weak_axis).as_matrix()
        information = strong * (np.eye(3) - np.outer(self.weak_axis, self.weak_axis))
        information += 1.0 * np.outer(self.weak_axis, self.weak_axis)
        return RegistrationEstimate(
            off @ result.rotation, result.translation, fitness=0.8, rotation_information=information
        )


def test_rotation_information_weighting_keeps_the_orientation_through_a_slide_along_a_weak_direction():
    """Registrations that slide along the one direction their view barely pins: weighted by their
    information (``rotation_information_weighting``), the orientation filter takes almost nothing of
    them along it and the chain stays on the truth; unweighted it follows them."""
    obj = _satellite(0.5, seed=5)
    during, after = {}, {}
    for name, kwargs in {"off": dict(rotation_information_weighting=False), "on": {}}.items():
        truth = GroundTruthEstimator()
        tracker = TargetTracker(_WeakDirectionSlide(truth, range(20, 27)), DT, **kwargs)
        errors = _orientation_errors(obj, tracker, truth, 60)
        during[name], after[name] = errors[19:26], errors[27:]
    # Measured: 9.4 deg at the end of the slide unweighted; weighted 0.44 deg, and 0.04 deg after it.
    assert np.max(during["off"]) > 5.0, during
    assert np.max(during["on"]) < 0.1 * np.max(during["off"]), during
    assert np.max(after["on"]) < 0.2, after


def test_rotation_information_weighting_spreads_the_variance_by_the_information():
    tracker = TargetTracker(GroundTruthEstimator(), DT)  # the default weights by the information
    std = 0.01
    isotropic = RegistrationEstimate(np.eye(3), np.zeros(3), rotation_information=50.0 * np.eye(3))
    np.testing.assert_allclose(
        tracker._estimate_uncertainty(isotropic, std)["rotation_covariance"], std**2 * np.eye(3)
    )
    weak = RegistrationEstimate(np.eye(3), np.zeros(3), rotation_information=np.diag([1.0, 100.0, 199.0]))
    covariance = tracker._estimate_uncertainty(weak, std)["rotation_covariance"]
    # The same mean information (100), spread: the weak direction 100x the variance, the others less.
    np.testing.assert_allclose(np.diag(covariance), std**2 * np.array([100.0, 1.0, 100.0 / 199.0]))
    # No information (an estimator that does not give it, or no matches): the scalar std.
    assert tracker._estimate_uncertainty(RegistrationEstimate(np.eye(3), np.zeros(3)), std) == {
        "rotation_std": std
    }
    empty = RegistrationEstimate(np.eye(3), np.zeros(3), rotation_information=np.zeros((3, 3)))
    assert tracker._estimate_uncertainty(empty, std) == {"rotation_std": std}
    # A direction with no information at all is floored, not infinite.
    flat = RegistrationEstimate(np.eye(3), np.zeros(3), rotation_information=np.diag([0.0, 3.0, 3.0]))
    assert np.all(np.isfinite(tracker._estimate_uncertainty(flat, std)["rotation_covariance"]))
    off = TargetTracker(GroundTruthEstimator(), DT, rotation_information_weighting=False)
    assert off._estimate_uncertainty(weak, std) == {"rotation_std": std}
    with pytest.raises(TypeError, match="rotation_information_weighting"):
        TargetTracker(GroundTruthEstimator(), DT, rotation_information_weighting="yes")
    with pytest.raises(ValueError, match="min_information_share"):
        TargetTracker(GroundTruthEstimator(), DT, min_information_share=0.0)
