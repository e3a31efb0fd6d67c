"""Bad input to the target predictor and the spin filter: refused with a message naming it, never a hang
or a NaN.

Probes that once went wrong: ``predict(10**7)`` and the EKF's ``predict_duration(1e300)`` ran a Python
loop over the horizon (minutes, or forever); the spin method answered ``predict_duration(1e300)`` with
NaN; a string where a number belongs ended in numpy's ``ufunc 'isfinite' not supported``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from sb3_cher.common.so3 import exp_map
from sb3_cher.tracking import SpinFilter, TargetPredictor
from sb3_cher.tracking.predictor import MAX_HORIZON_STEPS, PREDICTION_METHODS, _TurnEKF

DT = 0.05
POINTS = np.array([[0.15, 0.0, 0.0], [0.0, 0.15, 0.1]])
STEP = exp_map(np.array([0.0, 0.0, 1.5]) * DT)

PREDICTOR_ARGUMENTS = [
    ({"dt": "0.05"}, ValueError, r"dt must be a number of s, got '0.05'"),
    ({"dt": 0.0}, ValueError, r"dt must be a positive number"),
    ({"dt": float("nan")}, ValueError, r"dt must be a finite number"),
    ({"method": "ukf"}, ValueError, r"unknown method 'ukf'"),
    ({"horizon_steps": 1.5}, TypeError, r"horizon_steps must be an int, got float"),
    ({"horizon_steps": -1}, ValueError, r"horizon_steps must be in \[0, MAX_HORIZON_STEPS"),
    ({"horizon_steps": 10**7}, ValueError, r"horizon_steps must be in \[0, MAX_HORIZON_STEPS = 1000000\]"),
    ({"process_noise": "big"}, ValueError, r"process_noise must hold real numbers"),
    ({"process_noise": np.eye(3)}, ValueError, r"process_noise must be a variance, a \(4,\) diagonal"),
    ({"process_noise": -np.eye(4)}, ValueError, r"process_noise must be positive semi-definite"),
    ({"measurement_noise": np.full(2, np.nan)}, ValueError, r"measurement_noise contains NaN or inf"),
    ({"measurement_noise": 0.0}, ValueError, r"measurement_noise must be positive definite"),
    ({"rotation_noise": "0.02"}, ValueError, r"rotation_noise must be a number of rad"),
    ({"rotation_noise": 0.0}, ValueError, r"rotation_noise must be a positive std"),
    ({"spin_drift": -1.0}, ValueError, r"spin_drift must be a non-negative std"),
    ({"rotation_atol": float("nan")}, ValueError, r"rotation_atol must be a finite number"),
    ({"gate_deg": "30"}, ValueError, r"gate_deg \(or None\) must be a number of deg"),
    ({"gate_deg": 500.0}, ValueError, r"gate_deg must be in \(0, 180\] or None"),
    ({"consensus": 0}, ValueError, r"consensus must be an integer >= 1"),
    ({"consensus": 2.0}, ValueError, r"consensus must be an integer >= 1"),
    ({"relock_after": 1}, ValueError, r"relock_after must be an integer >= consensus"),
    ({"max_step_deg": "45"}, ValueError, r"max_step_deg must be a number of deg"),
    ({"max_step_deg": 180.0}, ValueError, r"max_step_deg must be in \(0, 180\)"),
    ({"consensus_deg": float("inf")}, ValueError, r"consensus_deg must be a finite number"),
]


@pytest.mark.parametrize("kwargs, error, message", PREDICTOR_ARGUMENTS, ids=lambda v: repr(v)[:40])
def test_predictor_arguments_are_refused(kwargs, error, message):
    with pytest.raises(error, match=message):
        TargetPredictor(**{"dt": DT, **kwargs})


def _ready(method: str) -> TargetPredictor:
    predictor = TargetPredictor(DT, 1, method, consensus=1)
    predictor.reset(POINTS, np.zeros(3))
    for _ in range(3):
        predictor.update(STEP)
    return predictor


PREDICTOR_CALLS = [
    (
        "predict 10**7 steps",
        lambda p: p.predict(10**7),
        ValueError,
        r"horizon_steps must be in \[0, MAX_HORIZON",
    ),
    ("predict 2**70 steps", lambda p: p.predict(2**70), ValueError, r"got an integer of 22 digits"),
    ("predict -1 steps", lambda p: p.predict(-1), ValueError, r"horizon_steps must be in \[0"),
    ("predict 1.5 steps", lambda p: p.predict(1.5), TypeError, r"horizon_steps must be an int, got float"),
    ("predict True", lambda p: p.predict(True), TypeError, r"horizon_steps must be an int, got bool"),
    (
        "predict_duration 1e300 s",
        lambda p: p.predict_duration(1e300),
        ValueError,
        r"seconds must lie in \[0, 50000\] \(at most MAX_HORIZON_STEPS",
    ),
    (
        "predict_duration inf",
        lambda p: p.predict_duration(np.inf),
        ValueError,
        r"seconds must be a finite number",
    ),
    (
        "predict_duration NaN",
        lambda p: p.predict_duration(np.nan),
        ValueError,
        r"seconds must be a finite number",
    ),
    ("predict_duration -1 s", lambda p: p.predict_duration(-1.0), ValueError, r"seconds must lie in \[0, "),
    ("predict_duration '1'", lambda p: p.predict_duration("1"), ValueError, r"seconds must be a number of s"),
    (
        "predicted_orientation 10**300",
        lambda p: p.predicted_orientation(10**300),
        ValueError,
        r"horizon_steps must be in .* got an integer of 301 digits",
    ),
    (
        "update NaN rotation",
        lambda p: p.update(np.full((3, 3), np.nan)),
        ValueError,
        r"rotation contains NaN",
    ),
    (
        "update string rotation",
        lambda p: p.update("eye"),
        TypeError,
        r"rotation must be a numeric \(3, 3\) array",
    ),
    (
        "update complex rotation",
        lambda p: p.update(np.eye(3) + 0j),
        TypeError,
        r"rotation must be a numeric \(3, 3\) array of real numbers, got dtype complex128",
    ),
    (
        "update reflection",
        lambda p: p.update(np.diag([1.0, 1.0, -1.0])),
        ValueError,
        r"not a proper rotation",
    ),
    (
        "update string angle",
        lambda p: p.update(axis=[0, 0, 1], angle="0.1"),
        ValueError,
        r"angle must be a number of rad, got '0.1'",
    ),
    (
        "update NaN angle",
        lambda p: p.update(axis=[0, 0, 1], angle=np.nan),
        ValueError,
        r"angle must be a finite",
    ),
    (
        "update zero axis",
        lambda p: p.update(axis=[0, 0, 0], angle=0.1),
        ValueError,
        r"axis must be a non-zero",
    ),
    (
        "update axis only",
        lambda p: p.update(axis=[0, 0, 1]),
        ValueError,
        r"needs a rotation matrix, or an axis",
    ),
    (
        "update rotation and axis",
        lambda p: p.update(STEP, axis=[0, 0, 1], angle=0.1),
        ValueError,
        r"give either rotation or axis and angle",
    ),
    (
        "update observed points of another shape",
        lambda p: p.update(STEP, observed_points=np.zeros((3, 3))),
        ValueError,
        r"observed_points must have shape \(2, 3\)",
    ),
    (
        "update observed points 'abc'",
        lambda p: p.update(STEP, observed_points="abc"),
        ValueError,
        r"observed_points must be a \(k, 3\) array of real numbers",
    ),
    (
        "update NaN centre",
        lambda p: p.update(STEP, center=[np.nan, 0, 0]),
        ValueError,
        r"center contains NaN",
    ),
    (
        "update relative_to 'first'",
        lambda p: p.update(STEP, relative_to="first"),
        ValueError,
        r"relative_to must be 'previous' or 'reset'",
    ),
    (
        "update switching relative_to",
        lambda p: p.update(STEP, relative_to="reset"),
        ValueError,
        r"this episode's estimates are relative to 'previous'",
    ),
    (
        "update_center of shape (2,)",
        lambda p: p.update_center([0.0, 1.0]),
        ValueError,
        r"center must have shape",
    ),
    (
        "reset without points",
        lambda p: p.reset(np.zeros((0, 3)), np.zeros(3)),
        ValueError,
        r"points must have shape",
    ),
    (
        "reset string centre",
        lambda p: p.reset(POINTS, "origin"),
        ValueError,
        r"center must be a \(3,\) vector",
    ),
]


@pytest.mark.parametrize("method", PREDICTION_METHODS)
@pytest.mark.parametrize(
    "name, call, error, message", PREDICTOR_CALLS, ids=[row[0] for row in PREDICTOR_CALLS]
)
def test_predictor_calls_are_refused(method, name, call, error, message):
    predictor = _ready(method)
    before = predictor.predict()
    with pytest.raises(error, match=message):
        call(predictor)
    if name.startswith("predict"):
        np.testing.assert_array_equal(predictor.predict(), before)  # a refused query changes nothing


def test_before_reset_and_before_a_measurement_are_refused():
    predictor = TargetPredictor(DT)
    with pytest.raises(RuntimeError, match=r"reset\(points, center\) must be called first"):
        predictor.update(STEP)
    predictor.reset(POINTS, np.zeros(3))
    with pytest.raises(RuntimeError, match=r"needs at least one rotation measurement accepted"):
        predictor.predict()


SPIN_FILTER_CALLS = [
    ("dt a string", lambda: SpinFilter("0.05"), r"dt must be a number of s"),
    ("dt NaN", lambda: SpinFilter(np.nan), r"dt must be a finite number"),
    ("dt zero", lambda: SpinFilter(0.0), r"dt must be a positive number"),
    (
        "rotation_noise a string",
        lambda: SpinFilter(DT, rotation_noise="x"),
        r"rotation_noise must be a number",
    ),
    ("spin_drift inf", lambda: SpinFilter(DT, spin_drift=np.inf), r"spin_drift must be a finite number"),
    ("update NaN", lambda: SpinFilter(DT).update(np.full((3, 3), np.nan)), r"relative_rotation contains NaN"),
    (
        "rotation_over inf",
        lambda: _spinning_filter().rotation_over(np.inf),
        r"duration must be a finite number",
    ),
    (
        "rotation_over a string",
        lambda: _spinning_filter().rotation_over("1"),
        r"duration must be a number of s",
    ),
    (
        "rotation_over an overflowing turn",
        lambda: _spinning_filter().rotation_over(1.7e308),
        r"duration 1.7e\+308 s is too long: the turn angle overflows",
    ),
]


def _spinning_filter() -> SpinFilter:
    spin = SpinFilter(DT)
    spin.update(STEP)
    return spin


@pytest.mark.parametrize("name, call, message", SPIN_FILTER_CALLS, ids=[row[0] for row in SPIN_FILTER_CALLS])
def test_spin_filter_input_is_refused(name, call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_coast_before_a_measurement_is_refused():
    with pytest.raises(RuntimeError, match=r"coast\(\) called before any rotation was measured"):
        SpinFilter(DT).coast()


@pytest.mark.parametrize("method", PREDICTION_METHODS)
def test_the_longest_horizon_is_answered_at_once_and_finite(method):
    predictor = _ready(method)
    start = time.perf_counter()
    far = predictor.predict(MAX_HORIZON_STEPS)
    far_duration = predictor.predict_duration(MAX_HORIZON_STEPS * DT)
    elapsed = time.perf_counter() - start
    assert elapsed < 0.5, f"{elapsed:.2f} s for two predictions (was a loop over the horizon)"
    assert np.isfinite(far).all() and np.isfinite(far_duration).all()
    # the points stay on their circles: same distance from the axis (z) and same height
    np.testing.assert_allclose(np.linalg.norm(far[:, :2], axis=1), [0.15, 0.15], rtol=0.05)
    np.testing.assert_allclose(far[:, 2], POINTS[:, 2], atol=1e-6)


def test_spin_filter_turns_are_reduced_not_lost():
    spin = _spinning_filter()
    # 1e12 s at 1.5 rad/s: the same rotation as the angle modulo a full turn, a valid rotation, no NaN
    rotation = spin.rotation_over(1e12)
    assert np.isfinite(rotation).all()
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    # below the reduction threshold the rotation is the plain exponential, bit for bit
    np.testing.assert_array_equal(spin.rotation_over(10.0), exp_map(spin.angular_velocity * 10.0))


def test_the_closed_form_horizon_equals_iterating_eq18():
    rng = np.random.default_rng(0)
    for _ in range(50):
        state = np.array([[rng.normal()], [rng.normal()], [rng.uniform(-3, 3)], [rng.uniform(0, 1)]])
        rate = rng.choice([0.0, rng.uniform(-15, 15)])
        for steps in (1, 2, 7, 60):
            iterated = state.copy()
            for _ in range(steps):
                iterated = _TurnEKF.motion(iterated, rate, DT)
            np.testing.assert_allclose(_TurnEKF.motion_steps(state, rate, DT, steps), iterated, atol=1e-12)
