"""Tests of the target predictors (EKF of Eqs. 18-21 and the spin filter), the spinning-object
ground truth and the Theorem 1 helpers."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_cher.common.so3 import exp_map, random_rotation, validate_rotation
from sb3_cher.tracking import (
    SpinCenterEstimator,
    SpinFilter,
    SpinningObject,
    TargetPredictor,
    axis_angle,
    convergence_time_bound,
    measured_convergence_time,
    prediction_error_bound,
    tracking_error_bound,
)

DT = 0.05


def _object(spin_rate: float = 1.5, axis=(0.3, 1.0, -0.2)) -> SpinningObject:
    return SpinningObject.with_two_targets(center=(0.9, 0.0, 0.4), axis=axis, spin_rate=spin_rate)


def _run(predictor: TargetPredictor, obj: SpinningObject, steps: int, noise_deg: float = 0.0, seed: int = 0):
    """Feed ``steps`` relative rotations (with noise of ``noise_deg`` degrees) and return the errors of
    the one-step prediction against the true future positions, per step."""
    rng = np.random.default_rng(seed)
    predictor.reset(obj.target_positions(0.0), obj.center)
    errors = []
    for k in range(1, steps + 1):
        rot = obj.relative_rotation((k - 1) * DT, k * DT)
        if noise_deg > 0:
            rot = rot @ exp_map(_unit(rng) * np.deg2rad(noise_deg))
        predictor.update(rot)
        if not predictor.ready:  # the first estimates wait for the consensus
            errors.append(np.nan)
            continue
        future = obj.target_positions((k + predictor.horizon_steps) * DT)
        errors.append(np.linalg.norm(predictor.predict() - future, axis=1).max())
    return np.array(errors)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


# ------------------------------------------------------------------------ ground truth
def test_spinning_object_targets_move_on_circles_of_the_paper_radius():
    obj = _object(spin_rate=2.0)
    times = np.linspace(0.0, 3.0, 61)
    positions = np.stack([obj.target_positions(t) for t in times])  # (T, 2, 3)
    rel = positions - obj.center
    axial = rel @ obj.axis
    radial = np.linalg.norm(rel - axial[..., None] * obj.axis, axis=-1)
    np.testing.assert_allclose(radial, 0.15, atol=1e-12)
    np.testing.assert_allclose(
        axial, np.broadcast_to(axial[0], axial.shape), atol=1e-12
    )  # constant along the axis
    assert axial[0, 0] > 0 > axial[0, 1]  # one circle on each side of the object
    np.testing.assert_allclose(obj.target_speeds, 2.0 * 0.15)
    # Velocity is the derivative of position.
    numeric = (obj.target_positions(1.0 + 1e-6) - obj.target_positions(1.0 - 1e-6)) / 2e-6
    np.testing.assert_allclose(obj.target_velocities(1.0), numeric, atol=1e-6)


def test_spinning_object_point_cloud_lies_on_the_rotated_box():
    obj = _object()
    cloud = obj.sample_surface(0.7, num_points=200, rng=np.random.default_rng(1))
    assert cloud.shape == (200, 6)
    body = (cloud[:, :3] - obj.center) @ obj.orientation(0.7)  # back to the body frame
    # Every point is on a face: one coordinate at +-half extent, the others inside.
    half = obj.boxes[0, 3:]
    on_face = np.isclose(np.abs(body), half, atol=1e-9)
    assert np.all(on_face.sum(axis=1) >= 1)
    assert np.all(np.abs(body) <= half + 1e-9)
    np.testing.assert_allclose(np.linalg.norm(cloud[:, 3:], axis=1), 1.0)
    sat = SpinningObject.satellite((1.0, 0.0, 0.1), (0.0, 1.0, -0.2), 1.0, target_axial_offset=0.55)
    sat_cloud = sat.sample_surface(0.0, num_points=500, rng=np.random.default_rng(2))
    body = (sat_cloud[:, :3] - sat.center) @ sat.orientation(0.0)
    assert np.abs(body[:, 1]).max() == pytest.approx(0.55, abs=1e-9)  # the plates' outer faces
    np.testing.assert_allclose(np.abs(sat.target_offsets[:, 1]), 0.55)
    np.testing.assert_allclose(sat.target_radii, 0.15, atol=1e-12)
    noisy = obj.sample_surface(0.7, num_points=200, noise_std=0.01, rng=np.random.default_rng(1))
    assert np.std(noisy[:, :3] - cloud[:, :3]) == pytest.approx(0.01, rel=0.2)


def test_axis_angle_matches_eq17():
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for angle in (1e-6, 0.3, np.pi - 1e-4):
        n, kappa = axis_angle(exp_map(axis * angle))
        assert kappa == pytest.approx(angle, abs=1e-9)
        np.testing.assert_allclose(n, axis, atol=1e-6)
        assert np.arccos((np.trace(exp_map(axis * angle)) - 1) / 2) == pytest.approx(kappa, abs=1e-4)


# ---------------------------------------------------------------------- spin filter
def test_spin_filter_recovers_axis_and_rate_from_noisy_rotations():
    rng = np.random.default_rng(3)
    omega = np.array([0.2, 1.8, -0.4])
    filt = SpinFilter(DT, rotation_noise=np.deg2rad(1.0), spin_drift=0.0)
    for _ in range(200):
        filt.update(exp_map(omega * DT) @ exp_map(_unit(rng) * np.deg2rad(1.0)))
    assert filt.spin_rate == pytest.approx(np.linalg.norm(omega), rel=0.02)
    angle = np.degrees(np.arccos(np.clip(filt.axis @ omega / np.linalg.norm(omega), -1, 1)))
    assert angle < 2.0
    # With spin_drift = 0 the estimate is the running mean of log(R) / dt.
    assert np.all(np.diag(filt.covariance) < (np.deg2rad(1.0) / DT) ** 2 / 100)


def test_spin_filter_rejects_bad_input():
    with pytest.raises(ValueError, match="dt"):
        SpinFilter(0.0)
    filt = SpinFilter(DT)
    with pytest.raises(RuntimeError, match="before any rotation"):
        filt.coast()
    with pytest.raises(ValueError, match="orthonormal"):
        filt.update(2.0 * np.eye(3))


# ------------------------------------------------------------------------ predictor
@pytest.mark.parametrize("method", ["ekf", "spin"])
@pytest.mark.parametrize("spin_rate", [0.5, 2.5])
def test_predictor_tracks_noise_free_spin(method, spin_rate):
    errors = _run(TargetPredictor(DT, method=method), _object(spin_rate), steps=80)
    # After a short transient the one-step prediction is within a few millimetres.
    assert errors[20:].max() < 0.005, errors[20:].max()


@pytest.mark.parametrize("method", ["ekf", "spin"])
def test_predictor_beats_holding_the_current_position(method):
    """Predicting ahead must be much better than using the current target position as the goal."""
    obj = _object(2.0)
    predictor = TargetPredictor(DT, horizon_steps=5, method=method)
    errors = _run(predictor, obj, steps=100, noise_deg=0.5, seed=4)
    hold = [
        np.linalg.norm(obj.target_positions(k * DT) - obj.target_positions((k + 5) * DT), axis=1).max()
        for k in range(1, 101)
    ]
    assert np.mean(errors[20:]) < 0.3 * np.mean(hold[20:])


def test_spin_method_predicts_long_horizons_better_than_eq18():
    """Eq. 18 integrates the turn with a first-order step: its error grows with the horizon, the
    rotation model's does not (noise-free, 2.5 rad/s, half a second ahead)."""
    obj = _object(2.5)
    ekf = _run(TargetPredictor(DT, horizon_steps=10, method="ekf"), obj, steps=60)
    spin = _run(TargetPredictor(DT, horizon_steps=10, method="spin"), obj, steps=60)
    assert spin[20:].mean() < 1e-3
    assert ekf[20:].mean() > 5 * spin[20:].mean()


@pytest.mark.parametrize("method", ["ekf", "spin"])
def test_predictor_estimates_axis_and_rate(method):
    obj = _object(1.0, axis=(0.0, 0.0, 1.0))
    predictor = TargetPredictor(DT, method=method)
    _run(predictor, obj, steps=100, noise_deg=1.0, seed=5)
    assert predictor.spin_rate == pytest.approx(1.0, rel=0.05)
    assert predictor.axis @ obj.axis > np.cos(np.deg2rad(3.0))
    covs = predictor.covariances
    assert len(covs) == 2 and covs[0].shape == ((4, 4) if method == "ekf" else (3, 3))


def test_predictor_uses_observed_points_when_given():
    """The paper's set-up: noisy target positions are observed; the filter must smooth them."""
    obj = _object(1.5)
    rng = np.random.default_rng(6)
    predictor = TargetPredictor(DT, method="ekf")
    predictor.reset(obj.target_positions(0.0), obj.center)
    raw, filtered = [], []
    for k in range(1, 151):
        truth = obj.target_positions(k * DT)
        noisy = truth + rng.normal(scale=0.005, size=truth.shape)
        predictor.update(obj.relative_rotation((k - 1) * DT, k * DT), observed_points=noisy)
        if not predictor.ready:
            continue
        raw.append(np.linalg.norm(noisy - truth, axis=1).mean())
        filtered.append(np.linalg.norm(predictor.predict(0) - truth, axis=1).mean())
    assert np.mean(filtered[30:]) < 0.8 * np.mean(raw[30:])


def test_predictor_accepts_axis_and_angle():
    obj = _object(1.0)
    a, b = TargetPredictor(DT), TargetPredictor(DT)
    for p in (a, b):
        p.reset(obj.target_positions(0.0), obj.center)
    rot = obj.relative_rotation(0.0, DT)
    n, kappa = axis_angle(rot)
    for _ in range(a.consensus):
        a.update(rot)
        b.update(axis=n, angle=kappa)
    np.testing.assert_allclose(a.predict(), b.predict(), atol=1e-9)


@pytest.mark.parametrize("method", ["ekf", "spin"])
def test_coasting_keeps_following_the_spin(method):
    obj = _object(2.0)
    predictor = TargetPredictor(DT, method=method)
    _run(predictor, obj, steps=40)
    for _ in range(10):  # ten failed estimates in a row
        predictor.coast()
    assert predictor.n_coasts == 10 and predictor.consecutive_coasts == 10
    truth = obj.target_positions((40 + 10 + 1) * DT)
    assert np.linalg.norm(predictor.predict() - truth, axis=1).max() < 0.01
    predictor.update(obj.relative_rotation(50 * DT, 51 * DT))
    assert predictor.consecutive_coasts == 0


def test_horizon_option_and_duration():
    obj = _object(1.0)
    predictor = TargetPredictor(DT, horizon_steps=3, method="spin")
    _run(predictor, obj, steps=30)
    np.testing.assert_allclose(predictor.predict(), predictor.predict(3))
    np.testing.assert_allclose(predictor.predict_duration(0.15), predictor.predict(3))
    np.testing.assert_allclose(predictor.predict(0), obj.target_positions(30 * DT), atol=1e-6)


def test_spin_center_estimator_separates_centre_from_surface_offset():
    rng = np.random.default_rng(8)
    centre, offset = np.array([0.9, 0.0, 0.1]), np.array([0.012, -0.004, 0.006])
    axis = np.array([0.1, 1.0, -0.2]) / np.linalg.norm([0.1, 1.0, -0.2])
    estimator = SpinCenterEstimator()
    with pytest.raises(RuntimeError, match="at least one scan"):
        _ = estimator.center
    estimator.add(centre + offset, np.eye(3))
    np.testing.assert_allclose(estimator.center, centre + offset)  # one scan: the centroid itself
    for k in range(1, 120):
        rot = exp_map(axis * 0.05 * k)
        estimator.add(centre + rot @ offset + rng.normal(scale=0.005, size=3), rot)
    error = estimator.center - centre
    radial = error - np.dot(error, axis) * axis  # the axial part is unobservable and irrelevant
    assert np.linalg.norm(radial) < 0.2 * np.linalg.norm(offset)
    with pytest.raises(ValueError, match="centroid"):
        estimator.add(np.array([np.nan, 0.0, 0.0]), np.eye(3))
    with pytest.raises(ValueError, match="orientation"):
        estimator.add(np.zeros(3), 2 * np.eye(3))


@pytest.mark.parametrize("method", ["ekf", "spin"])
def test_moving_the_centre_keeps_predictions_consistent(method):
    """A new centre estimate moves the filters' reference, not the targets: moving the centre along the
    spin axis describes the same motion, so the prediction must stay exact at once."""
    obj = _object(1.5)
    predictor = TargetPredictor(DT, method=method)
    _run(predictor, obj, steps=20)
    moved = obj.center + 0.05 * obj.axis
    predictor.update(obj.relative_rotation(20 * DT, 21 * DT), center=moved)
    np.testing.assert_allclose(predictor.center, moved)
    truth = obj.target_positions(22 * DT)
    assert np.linalg.norm(predictor.predict() - truth, axis=1).max() < 0.002


# ------------------------------------------------------------------------ bad input
def test_predictor_refuses_to_predict_before_a_measurement():
    predictor = TargetPredictor(DT)
    with pytest.raises(RuntimeError, match="reset"):
        predictor.predict()
    with pytest.raises(RuntimeError, match="reset"):
        predictor.update(np.eye(3))
    predictor.reset(np.zeros((2, 3)) + [0.15, 0, 0], np.zeros(3))
    with pytest.raises(RuntimeError, match="at least one rotation"):
        predictor.predict()
    predictor.coast()  # a step without an estimate: recorded, nothing to predict with yet
    assert predictor.n_coasts == 1 and not predictor.ready


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        (np.full((3, 3), np.nan), "NaN"),
        (np.diag([1.0, 1.0, -1.0]), "det"),
        (np.eye(3) * 1.1, "orthonormal"),
        (np.ones((3, 3)), "orthonormal"),
        (np.eye(4), "shape"),
        ("rotation", "numeric"),
    ],
)
def test_predictor_rejects_non_rotations(matrix, message):
    predictor = TargetPredictor(DT)
    predictor.reset(np.array([[0.15, 0.0, 0.0]]), np.zeros(3))
    with pytest.raises((ValueError, TypeError), match=message):
        predictor.update(matrix)
    assert predictor.n_updates == 0  # a refused input changes nothing


def test_predictor_rejects_bad_construction_and_shapes():
    with pytest.raises(ValueError, match="unknown method"):
        TargetPredictor(DT, method="ukf")
    with pytest.raises(ValueError, match="horizon_steps"):
        TargetPredictor(DT, horizon_steps=-1)
    with pytest.raises(TypeError, match="horizon_steps"):
        TargetPredictor(DT, horizon_steps=1.5)
    with pytest.raises(ValueError, match="process_noise"):
        TargetPredictor(DT, process_noise=np.eye(3))  # EKF state is 4-D
    with pytest.raises(ValueError, match="positive semi-definite"):
        TargetPredictor(DT, process_noise=-1.0)
    with pytest.raises(ValueError, match="positive definite"):
        TargetPredictor(DT, measurement_noise=0.0)
    predictor = TargetPredictor(DT)
    with pytest.raises(ValueError, match="points"):
        predictor.reset(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="center"):
        predictor.reset(np.zeros((2, 3)), np.array([0.0, np.nan, 0.0]))
    predictor.reset(np.ones((2, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="observed_points"):
        predictor.update(np.eye(3), observed_points=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not both"):
        predictor.update(np.eye(3), axis=np.array([0, 0, 1.0]), angle=0.1)
    with pytest.raises(ValueError, match="axis"):
        predictor.update(axis=np.zeros(3), angle=0.1)


def test_validate_rotation_accepts_slightly_perturbed_rotations():
    rot = random_rotation(np.random.default_rng(0), np.pi)
    validate_rotation(rot + 1e-6)  # inside the tolerance
    with pytest.raises(ValueError):
        validate_rotation(rot + 1e-2)


# --------------------------------------------------------------------------- bounds
def test_theorem1_bound_and_convergence_time():
    assert tracking_error_bound(0.05, 0.01) == pytest.approx(0.06)
    # Constant speeds: T_B = d / (v_e - v).
    assert convergence_time_bound(0.3, 0.5, 0.2) == pytest.approx(1.0)
    assert convergence_time_bound(0.3, 0.2, 0.375) == float("inf")  # end-effector slower: no bound
    # Series: surplus 0.1 m/s for 10 steps of 0.1 s covers 0.05 m after 5 steps.
    assert convergence_time_bound(0.05, np.full(10, 0.3), 0.2, dt=0.1) == pytest.approx(0.5)
    assert convergence_time_bound(1.0, np.full(10, 0.3), 0.2, dt=0.1) == float("inf")
    with pytest.raises(ValueError, match="dt"):
        convergence_time_bound(0.05, np.full(10, 0.3), 0.2)
    errors = np.array([0.3, 0.2, 0.04, 0.06, 0.03, 0.02, 0.01])
    assert measured_convergence_time(errors, 0.05, 0.1) == pytest.approx(0.4)
    assert measured_convergence_time(np.array([0.01, 0.2]), 0.05, 0.1) == float("inf")
    assert prediction_error_bound(np.zeros((4, 3)), np.array([[0.0, 0, 0.1]] * 4)) == pytest.approx(0.1)


# ------------------------------------------------------------------------ flips: gate and consensus
FLIP = np.diag([1.0, -1.0, -1.0])  # half a turn about x: what a nearly symmetric object makes estimators do


def _flip_run(relative_to: str, flipped_steps: set[int], steps: int = 80, corrupt=FLIP, **kwargs):
    """Feed exact rotations except ``corrupt`` (a 180-degree flip) times the truth at ``flipped_steps``;
    return the predictor, the outcomes and the one-step prediction errors (NaN while the consensus
    waits)."""
    obj = _object(1.5)
    predictor = TargetPredictor(DT, method="spin", **kwargs)
    predictor.reset(obj.target_positions(0.0), obj.center)
    outcomes, errors = [], []
    for k in range(1, steps + 1):
        if relative_to == "reset":
            rot = obj.relative_rotation(0.0, k * DT)
        else:
            rot = obj.relative_rotation((k - 1) * DT, k * DT)
        if k in flipped_steps:
            rot = corrupt @ rot
        outcomes.append(predictor.update(rot, relative_to=relative_to))
        if predictor.ready:
            future = obj.target_positions((k + 1) * DT)
            errors.append(np.linalg.norm(predictor.predict() - future, axis=1).max())
        else:
            errors.append(np.nan)
    return predictor, outcomes, np.array(errors)


@pytest.mark.parametrize("relative_to", ["reset", "previous"])
@pytest.mark.parametrize(
    "flipped", [{1}, {1, 2}, {40}, {40, 41}], ids=["first", "first two", "mid", "mid x2"]
)
def test_flipped_estimates_never_corrupt_the_prediction(relative_to, flipped):
    predictor, outcomes, errors = _flip_run(relative_to, flipped)
    statuses = [o.status for o in outcomes]
    # Every flip is rejected (at once by the gate, or when the consensus outvotes it) and no good
    # estimate is: the consensus waits for 3 agreeing estimates, then everything good is fused.
    assert predictor.n_rejected == len(flipped)
    assert predictor.n_updates == 80 - len(flipped)
    assert all(s == "accepted" for k, s in enumerate(statuses, start=1) if k > max(flipped) + 3)
    assert np.nanmax(errors[5:]) < 1e-3, np.nanmax(errors[5:])
    assert predictor.spin_rate == pytest.approx(1.5, rel=1e-6)


def test_a_wrong_first_estimate_without_consensus_is_relocked():
    """``consensus=1`` trusts the first estimate: a wrong one (40 deg off) locks on a wrong spin, the
    gate then rejects the good estimates, and after ``relock_after`` of them the predictor re-locks."""
    wrong = exp_map(np.deg2rad(40.0) * np.array([1.0, 0.0, 0.0]))
    kwargs = {"corrupt": wrong, "consensus": 1}
    predictor, outcomes, errors = _flip_run("reset", {1}, relock_after=6, **kwargs)
    assert predictor.n_relocks == 1
    assert [o.status for o in outcomes[1:6]] == ["rejected"] * 5
    assert "re-locked" in outcomes[6].reason
    assert np.max(errors[10:]) < 1e-3
    never = _flip_run("reset", {1}, relock_after=None, **kwargs)[2]
    assert np.mean(never[10:]) > 0.1  # without the re-lock the episode is lost


def test_consensus_waits_for_agreeing_estimates_and_reports_them():
    predictor, outcomes, _ = _flip_run("reset", {1, 2}, steps=6)
    assert [o.status for o in outcomes[:4]] == ["pending"] * 4
    # Estimates 3, 4, 5 agree: 3 accepted, the two flips rejected, all decided by the fifth call.
    assert outcomes[4].status == "accepted" and outcomes[4].resolved == (3, 2)
    assert outcomes[5].status == "accepted" and outcomes[5].deviation_deg < 1e-6
    with pytest.raises(ValueError, match="relative_to"):
        predictor.update(np.eye(3), relative_to="previous")  # one episode, one kind of estimate


def test_a_consensus_seed_off_along_its_weak_direction_does_not_lock_the_rate():
    """A consensus of two where the second estimate is 14.9 deg off across the spin axis, along the one
    direction its covariance says it hardly pins (the registration of seed 41004 at 3 rad/s): its rate
    gathers the good first estimate (7.4 deg away), but the covariance-weighted fit of the two follows the
    first in that direction and leaves the second 14 deg off, so the consensus waits for the third and
    locks on the first and third, on the true rate."""
    obj = _object(spin_rate=3.0)
    axis = obj.axis / np.linalg.norm(obj.axis)
    weak = np.cross(axis, [1.0, 0.0, 0.0])
    weak /= np.linalg.norm(weak)
    good = np.deg2rad(0.5) ** 2 * np.eye(3)
    poor = good + np.deg2rad(4.2) ** 2 * np.outer(weak, weak)
    predictor = TargetPredictor(DT, method="spin", consensus=2, orientation_noise=np.deg2rad(0.1))
    predictor.reset(obj.target_positions(0.0), obj.center)
    first = predictor.update(obj.relative_rotation(0.0, DT), relative_to="reset", rotation_covariance=good)
    off = exp_map(weak * np.deg2rad(14.9)) @ obj.relative_rotation(0.0, 2 * DT)
    second = predictor.update(off, relative_to="reset", rotation_covariance=poor)
    assert (first.status, second.status) == ("pending", "pending")
    third = predictor.update(
        obj.relative_rotation(0.0, 3 * DT), relative_to="reset", rotation_covariance=good
    )
    assert third.status == "accepted" and third.resolved == (2, 1)
    truth = obj.relative_rotation(0.0, 3 * DT)
    assert np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T))) < 0.5
    rate_error = np.linalg.norm(predictor.angular_velocity - obj.spin_rate * axis)
    assert rate_error < 0.05 * obj.spin_rate, predictor.angular_velocity


def test_dropped_steps_before_the_consensus_keep_the_time_base():
    """A coasted step before the spin is accepted still counts: absolute estimates after it imply the
    right rate."""
    obj = _object(2.0)
    predictor = TargetPredictor(DT, method="spin")
    predictor.reset(obj.target_positions(0.0), obj.center)
    predictor.update(obj.relative_rotation(0.0, DT), relative_to="reset")
    predictor.coast()  # step 2 had no estimate
    for k in (3, 4):
        predictor.update(obj.relative_rotation(0.0, k * DT), relative_to="reset")
    assert predictor.ready and predictor.spin_rate == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(predictor.predict(0), obj.target_positions(4 * DT), atol=1e-6)


def test_a_moved_reference_is_carried_back_to_the_reset_on_the_consensus_rate():
    """Estimates relative to an unknown later orientation (``move_reference``): the consensus finds the
    rate from them alone, the reference's orientation since the reset is carried back on it, and the
    targets designated at the reset are predicted exactly."""
    obj = _object(2.0)
    predictor = TargetPredictor(DT, method="spin")
    predictor.reset(obj.target_positions(0.0), obj.center)
    predictor.update(FLIP @ obj.relative_rotation(0.0, DT), relative_to="reset")  # held back
    predictor.coast()
    predictor.coast()  # step 3: the new reference
    predictor.move_reference()
    assert predictor.num_pending == 0 and predictor.n_rejected == 1  # the held-back estimate dropped
    statuses = [
        predictor.update(obj.relative_rotation(3 * DT, k * DT), relative_to="reset").status for k in (4, 5, 6)
    ]
    assert statuses == ["pending", "pending", "accepted"]
    assert predictor.spin_rate == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(predictor.reference_orientation, obj.relative_rotation(0.0, 3 * DT), atol=1e-9)
    np.testing.assert_allclose(predictor.predict(0), obj.target_positions(6 * DT), atol=1e-6)
    # From the lock on, estimates are from the reset again.
    outcome = predictor.update(obj.relative_rotation(0.0, 7 * DT), relative_to="reset")
    assert outcome.status == "accepted" and outcome.deviation_deg < 1e-6
    with pytest.raises(RuntimeError, match="before the spin is accepted"):
        predictor.move_reference()
    step_rotations = TargetPredictor(DT)
    step_rotations.reset(obj.target_positions(0.0), obj.center)
    step_rotations.update(obj.relative_rotation(0.0, DT))
    with pytest.raises(RuntimeError, match="relative_to='reset'"):
        step_rotations.move_reference()


def test_bad_gate_and_consensus_settings_are_refused():
    with pytest.raises(ValueError, match="gate_deg"):
        TargetPredictor(DT, gate_deg=0.0)
    with pytest.raises(ValueError, match="consensus"):
        TargetPredictor(DT, consensus=0)
    with pytest.raises(ValueError, match="relock_after"):
        TargetPredictor(DT, consensus=3, relock_after=2)


def test_transform_center_estimator_finds_the_centre_off_the_axis():
    """t = (I - R) c for rotations about the centre: the radial part of c is found, the axial part stays
    at the prior (unobservable, and irrelevant)."""
    from sb3_cher.tracking import TransformCenterEstimator

    rng = np.random.default_rng(3)
    centre, axis = np.array([0.9, 0.1, 0.4]), np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
    prior = centre + np.array([0.12, -0.05, 0.08])  # a partial view's centroid, far off
    estimator = TransformCenterEstimator(prior)
    np.testing.assert_allclose(estimator.center, prior)
    for k in range(1, 40):
        rot = exp_map(axis * 0.1 * k)
        estimator.add(rot, (np.eye(3) - rot) @ centre + rng.normal(scale=0.001, size=3))
    error = estimator.center - centre
    assert np.linalg.norm(error - (error @ axis) * axis) < 0.002
    assert abs((estimator.center - prior) @ axis) < 0.01  # along the axis: still the prior's
    with pytest.raises(ValueError, match="translation"):
        estimator.add(np.eye(3), np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="prior_weight"):
        TransformCenterEstimator(prior, prior_weight=0.0)


# ------------------------------------------------------------------ orientation filter
def _absolute_errors(predictor: TargetPredictor, obj: SpinningObject, steps: int, noise_deg: float):
    """Feed absolute estimates (from the reset) with noise of ``noise_deg`` degrees; return the
    orientation error (deg) of the predictor after each step once the spin is accepted."""
    rng = np.random.default_rng(3)
    predictor.reset(obj.target_positions(0.0), obj.center)
    errors = []
    for k in range(1, steps + 1):
        truth = obj.relative_rotation(0.0, k * DT)
        estimate = exp_map(_unit(rng) * np.deg2rad(noise_deg) * rng.normal()) @ truth
        predictor.update(estimate, relative_to="reset")
        if predictor.ready:
            errors.append(np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T))))
    return np.array(errors)


def axis_angle_vector(rotation: np.ndarray) -> np.ndarray:
    axis, angle = axis_angle(rotation)
    return np.asarray(axis) * angle


def test_orientation_filter_averages_the_noise_of_absolute_estimates():
    obj = _object(spin_rate=2.0)
    raw = _absolute_errors(TargetPredictor(DT, method="spin"), obj, 200, noise_deg=1.0)
    predictor = TargetPredictor(
        DT, method="spin", orientation_noise=np.deg2rad(0.05), rotation_noise=np.deg2rad(1.0)
    )
    filtered = _absolute_errors(predictor, obj, 200, noise_deg=1.0)
    # The raw orientation is each estimate (mean error about 1 deg); the filter averages over many.
    assert np.mean(raw[50:]) > 0.7
    assert np.mean(filtered[50:]) < 0.5 * np.mean(raw[50:])


def test_orientation_filter_is_exact_on_noise_free_estimates():
    obj = _object(spin_rate=1.5)
    errors = _absolute_errors(
        TargetPredictor(DT, method="spin", orientation_noise=np.deg2rad(0.1)), obj, 100, noise_deg=0.0
    )
    assert np.max(errors) < 1e-6


def test_a_poor_estimate_inside_the_gate_barely_moves_the_filtered_orientation():
    obj = _object(spin_rate=2.0)
    for noise, expect_small in ((np.deg2rad(20.0), True), (None, False)):
        predictor = TargetPredictor(DT, method="spin", orientation_noise=np.deg2rad(0.1))
        predictor.reset(obj.target_positions(0.0), obj.center)
        for k in range(1, 41):
            predictor.update(obj.relative_rotation(0.0, k * DT), relative_to="reset")
        truth = obj.relative_rotation(0.0, 41 * DT)
        off = exp_map(np.array([0.0, 0.0, 1.0]) * np.deg2rad(5.0)) @ truth  # inside the 30 deg gate
        outcome = predictor.update(off, relative_to="reset", rotation_std=noise)
        assert outcome.status == "accepted"
        moved = np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T)))
        # Default std (0.02 rad) against a settled filter: a share of the 5 deg; given 20 deg: nearly none.
        assert (moved < 0.1) if expect_small else (0.3 < moved < 5.0)


def _settled(obj, steps=40):
    predictor = TargetPredictor(DT, method="spin", orientation_noise=np.deg2rad(0.1))
    predictor.reset(obj.target_positions(0.0), obj.center)
    for k in range(1, steps + 1):
        predictor.update(obj.relative_rotation(0.0, k * DT), relative_to="reset")
    return predictor


def test_an_estimate_covariance_weights_each_direction_of_the_filtered_orientation():
    """``rotation_covariance``: isotropic, the same as ``rotation_std``; large along one direction, an
    estimate off along it barely moves the orientation, and off across it moves it as the scalar does."""
    obj = _object(spin_rate=2.0)
    truth = obj.relative_rotation(0.0, 41 * DT)
    std = 0.02
    weak = np.array([1.0, 0.0, 0.0])
    covariance = std**2 * (np.eye(3) + 1e4 * np.outer(weak, weak))
    moved = {}
    for name, direction, kwargs in (
        ("scalar", weak, dict(rotation_std=std)),
        ("isotropic", weak, dict(rotation_covariance=std**2 * np.eye(3))),
        ("along the weak direction", weak, dict(rotation_covariance=covariance)),
        ("across it", np.array([0.0, 0.0, 1.0]), dict(rotation_covariance=covariance)),
        ("scalar across", np.array([0.0, 0.0, 1.0]), dict(rotation_std=std)),
    ):
        predictor = _settled(obj)
        off = exp_map(direction * np.deg2rad(5.0)) @ truth
        assert predictor.update(off, relative_to="reset", **kwargs).status == "accepted"
        moved[name] = np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T)))
    assert moved["isotropic"] == pytest.approx(moved["scalar"], rel=1e-9)
    assert moved["across it"] == pytest.approx(moved["scalar across"], rel=1e-6)
    assert 0.3 < moved["scalar"] < 5.0 and moved["along the weak direction"] < 0.01 * moved["scalar"], moved
    predictor = _settled(obj)
    with pytest.raises(ValueError, match="not both"):
        predictor.update(truth, relative_to="reset", rotation_std=std, rotation_covariance=covariance)
    for bad in (np.zeros((3, 3)), np.full((3, 3), np.nan), np.eye(2), -np.eye(3)):
        with pytest.raises(ValueError, match="rotation_covariance"):
            predictor.update(truth, relative_to="reset", rotation_covariance=bad)


def test_orientation_filter_settings_are_checked():
    with pytest.raises(ValueError, match="orientation_noise"):
        TargetPredictor(DT, orientation_noise=0.0)
    with pytest.raises(ValueError, match="orientation_noise"):
        TargetPredictor(DT, orientation_noise=float("nan"))
    predictor = TargetPredictor(DT, orientation_noise=0.001)
    predictor.reset(np.zeros((1, 3)), np.ones(3))
    with pytest.raises(ValueError, match="rotation_std"):
        predictor.update(np.eye(3), relative_to="reset", rotation_std=-1.0)


@pytest.mark.parametrize("relock_max_deg", [None, 30.0])
def test_a_run_of_a_symmetric_copy_relocks_only_without_a_limit(relock_max_deg):
    """After a good lock, a run of estimates of a quarter-turn copy (consistent among themselves, at the
    true rate) is rejected by the gate; ``relock_after`` of them re-lock onto the copy unless the re-lock
    is limited to ``relock_max_deg`` from the coasted prediction."""
    obj = _object(spin_rate=2.0)
    predictor = TargetPredictor(
        DT, method="spin", gate_deg=5.0, relock_after=4, relock_max_deg=relock_max_deg
    )
    predictor.reset(obj.target_positions(0.0), obj.center)
    copy = exp_map(obj.axis * np.pi / 2)  # a quarter turn about the spin axis
    for k in range(1, 61):
        truth = obj.relative_rotation(0.0, k * DT)
        predictor.update(copy @ truth if 30 < k <= 40 else truth, relative_to="reset")
        if k == 40:
            error = np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T)))
    if relock_max_deg is None:
        assert predictor.n_relocks >= 1 and error > 80
    else:
        assert predictor.n_relocks == 0 and predictor.n_relocks_refused >= 1 and error < 1e-6
    with pytest.raises(ValueError, match="relock_max_deg"):
        TargetPredictor(DT, relock_max_deg=0.0)


def test_translation_information_is_along_the_normal_of_a_face():
    """A plate seen face-on fixes the registration's translation along its normal only; a box's three
    faces fix it all (symmetric ICP's matches, normalised clouds with normals)."""
    from sb3_cher.perception.icp import translation_information

    rng = np.random.default_rng(0)

    def face(normal: np.ndarray, count: int = 300) -> np.ndarray:
        u = np.cross(normal, [0.3, 0.5, 0.8])
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        points = rng.uniform(-1, 1, (count, 1)) * u + rng.uniform(-1, 1, (count, 1)) * v
        return np.hstack([points, np.tile(normal, (count, 1))])

    plate = face(np.array([0.0, 0.0, 1.0]))
    values, vectors = np.linalg.eigh(translation_information(plate, plate, np.eye(3), np.zeros(3)))
    assert abs(vectors[:, -1] @ np.array([0.0, 0.0, 1.0])) > 0.999
    assert values[1] < 1e-6 * values[-1]
    corner = np.vstack([face(np.eye(3)[k]) + np.r_[np.eye(3)[k], 0, 0, 0] for k in range(3)])
    rot = exp_map(np.array([0.0, 0.0, 0.2]))
    moved = np.hstack([corner[:, :3] @ rot.T + 0.1, corner[:, 3:] @ rot.T])
    values = np.linalg.eigvalsh(translation_information(corner, moved, rot, np.full(3, 0.1)))
    assert values[0] > 0.1 * values[-1]
    far = translation_information(corner, moved + np.r_[5.0, 0, 0, 0, 0, 0], rot, np.full(3, 0.1))
    np.testing.assert_allclose(far, 0.0)  # no matches: no information
    with pytest.raises(ValueError, match="6"):
        translation_information(plate[:, :3], plate, np.eye(3), np.zeros(3))

    # The rotation's counterpart: a plate does not constrain the turn about its normal, the corner's
    # three faces constrain every axis, and one match gives both (registration_information).
    from sb3_cher.perception.icp import registration_information, rotation_information

    values, vectors = np.linalg.eigh(rotation_information(plate, plate, np.eye(3), np.zeros(3)))
    assert abs(vectors[:, 0] @ np.array([0.0, 0.0, 1.0])) > 0.999
    assert values[0] < 1e-6 * values[-1]
    rotation_info = rotation_information(corner, moved, rot, np.full(3, 0.1))
    values = np.linalg.eigvalsh(rotation_info)
    assert values[0] > 0.05 * values[-1]
    both = registration_information(corner, moved, rot, np.full(3, 0.1))
    np.testing.assert_allclose(both[0], rotation_info)
    np.testing.assert_allclose(both[1], translation_information(corner, moved, rot, np.full(3, 0.1)))


def test_transform_center_estimator_weights_directions_by_information():
    """Translations that echo a wrong start along the directions the views do not constrain (as ICP's does
    along a face) pull the unweighted centre off; weighted by the views' information it is found."""
    from sb3_cher.tracking import TransformCenterEstimator

    centre, axis = np.array([0.9, 0.0, 0.1]), np.array([0.0, 1.0, 0.0])
    prior = centre + np.array([0.14, 0.0, 0.05])
    plain, weighted = TransformCenterEstimator(prior), TransformCenterEstimator(prior)
    for k in range(1, 60):
        rot = exp_map(axis * 0.25 * k)
        # The face seen is fixed in the body and turns with it: it constrains along its normal only.
        normal = rot @ np.array([1.0, 0.0, 0.0])
        along = np.cross(axis, normal)
        information = np.outer(normal, normal) + 1e-3 * np.eye(3)
        for estimator, weights in ((plain, None), (weighted, information)):
            echo = ((np.eye(3) - rot) @ (estimator.center - centre)) @ along * along  # from its own estimate
            estimator.add(rot, (np.eye(3) - rot) @ centre + echo, weights)
    radial = lambda c: np.linalg.norm((c - centre) - ((c - centre) @ axis) * axis)  # noqa: E731
    assert radial(weighted.center) < 0.01
    assert radial(plain.center) > 2 * radial(weighted.center)
    with pytest.raises(ValueError, match="information"):
        weighted.add(np.eye(3), np.zeros(3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="information"):
        weighted.add(np.eye(3), np.zeros(3), np.full((2, 2), 1.0))


def test_orientation_noise_share_scales_the_filter_with_the_spin():
    """The share's per-step noise is share x estimated spin rate x dt: at 0.5 rad/s a share of 0.07
    filters as 0.1 deg a step does; at 3 rad/s its step noise is six times that."""
    slow, fast = _object(spin_rate=0.5), _object(spin_rate=3.0)
    fixed = _absolute_errors(
        TargetPredictor(DT, method="spin", orientation_noise=np.deg2rad(0.1)), slow, 120, 1.0
    )
    share = _absolute_errors(TargetPredictor(DT, method="spin", orientation_noise_share=0.07), slow, 120, 1.0)
    np.testing.assert_allclose(share, fixed, atol=0.05)
    predictor = TargetPredictor(DT, method="spin", orientation_noise_share=0.07)
    _absolute_errors(predictor, fast, 60, 1.0)
    assert predictor.filters_orientation
    np.testing.assert_allclose(predictor._orientation_step_noise(), 0.07 * 3.0 * DT, rtol=0.02)
    assert not TargetPredictor(DT).filters_orientation
    with pytest.raises(ValueError, match="orientation_noise_share"):
        TargetPredictor(DT, orientation_noise_share=0.0)
    with pytest.raises(ValueError, match="orientation_noise_share"):
        TargetPredictor(DT, orientation_noise_share=float("nan"))


def test_orientation_rate_uncertainty_widens_the_filter_until_the_rate_is_known():
    """With the spin filter's rate uncertainty in the step noise, the orientation filter's step noise is
    large right after the consensus and shrinks as the rate settles."""
    obj = _object(spin_rate=1.0)
    predictor = TargetPredictor(
        DT, method="spin", orientation_noise_share=0.07, orientation_rate_uncertainty=True
    )
    predictor.reset(obj.target_positions(0.0), obj.center)
    noises = []
    for k in range(1, 80):
        predictor.update(obj.relative_rotation(0.0, k * DT), relative_to="reset")
        if predictor.ready:
            noises.append(predictor._orientation_step_noise())
    share_term = 0.07 * predictor.spin_rate * DT
    assert noises[0] > 3 * share_term  # the rate is barely known yet (measured 4.3x)
    assert noises[-1] < 0.5 * noises[0]  # and better known 77 steps on (measured 0.38x)
    plain = TargetPredictor(DT, method="spin", orientation_noise_share=0.07)
    assert not plain.orientation_rate_uncertainty
    with pytest.raises(TypeError, match="orientation_rate_uncertainty"):
        TargetPredictor(DT, orientation_rate_uncertainty="yes")


def test_a_wrong_first_lock_is_left_before_it_is_confirmed():
    """The first estimates of a view that hardly constrains the rotation agree on almost no motion: the
    consensus locks on a slow rate and the tight gate rejects the true estimates after it. The re-lock
    limits (``relock_max_deg``) protect a confirmed track; an unconfirmed lock re-locks onto the true
    motion, a confirmed one does not (a quarter of the true rate is beyond the rate limit)."""
    obj = _object(spin_rate=2.0)
    errors = {}
    for confirmed in (False, True):
        predictor = TargetPredictor(
            DT, method="spin", gate_deg=5.0, consensus=2, relock_after=4, relock_max_deg=30.0
        )
        predictor.reset(obj.target_positions(0.0), obj.center)
        slow = 0.25
        for k in range(1, 41):
            truth = obj.relative_rotation(0.0, k * DT)
            stuck = obj.relative_rotation(0.0, slow * k * DT)  # the consensus's wrong, slow motion
            # Confirmed: the slow motion passes the gate for six more steps before the truth appears.
            wrong = k <= (8 if confirmed else 2)
            predictor.update(stuck if wrong else truth, relative_to="reset")
        errors[confirmed] = np.degrees(np.linalg.norm(axis_angle_vector(predictor.orientation @ truth.T)))
        if confirmed:
            assert predictor.n_relocks == 0 and predictor.n_relocks_refused >= 1
        else:
            assert predictor.n_relocks >= 1
    assert errors[False] < 1.0 < errors[True], errors


def test_the_gate_widens_with_the_rate_uncertainty():
    """``gate_rate_sigmas`` widens the gate by the orientation error the spin filter's rate uncertainty
    adds since the last fused estimate: wide right after the consensus, ``gate_deg`` once the rate is
    known; without it the gate is ``gate_deg`` at every step."""
    obj = _object(spin_rate=2.0)
    widened = TargetPredictor(DT, method="spin", gate_deg=5.0, consensus=2, gate_rate_sigmas=3.0)
    fixed = TargetPredictor(DT, method="spin", gate_deg=5.0, consensus=2)
    gates = {id(widened): [], id(fixed): []}
    for predictor in (widened, fixed):
        predictor.reset(obj.target_positions(0.0), obj.center)
        for k in range(1, 101):
            predictor.update(obj.relative_rotation(0.0, k * DT), relative_to="reset")
            predictor._step += 1  # the gate the next estimate would meet
            gates[id(predictor)].append(predictor._gate())
            predictor._step -= 1
    wide = np.array(gates[id(widened)])
    assert wide[2] > 5.5 and wide[-1] < wide[2] and np.all(wide >= 5.0)
    np.testing.assert_array_equal(gates[id(fixed)], 5.0)
    with pytest.raises(ValueError, match="gate_rate_sigmas"):
        TargetPredictor(DT, gate_rate_sigmas=-1.0)
