"""The numpy SO(3) module: exp/log round trips at the hard angles, scipy as the reference, batches
against single matrices, the one validator and its messages, sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from sb3_cher.common import so3
from sb3_cher.common.so3 import (
    ROTATION_ATOL,
    angular_distance,
    axis_angle_to_matrix,
    exp_map,
    log_map,
    minimal_rotation,
    quaternion_to_matrix,
    random_rotation,
    random_rotations,
    random_rotations_with_angle,
    rotation_angle,
    rotation_axis_angle,
    validate_rotation,
)

# 0, the small-angle series, both sides of the pi / 2 switch between the skew and symmetric parts,
# and the neighbourhood of pi, where sin(kappa) vanishes.
HARD_ANGLES = (
    0.0,
    1e-12,
    1e-9,
    1e-6,
    1e-3,
    0.5,
    np.pi / 2 - 1e-9,
    np.pi / 2,
    2.5,
    np.pi - 1e-6,
    np.pi - 1e-9,
)


def _unit(rng: np.random.Generator) -> np.ndarray:
    vector = rng.normal(size=3)
    return vector / np.linalg.norm(vector)


@pytest.mark.parametrize("angle", HARD_ANGLES)
def test_log_inverts_exp_near_zero_and_pi(angle):
    rng = np.random.default_rng(int(1e6 * angle) % 1000)
    rotvec = _unit(rng) * angle
    rotation = exp_map(rotvec)
    np.testing.assert_allclose(rotation, Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(log_map(rotation), rotvec, atol=1e-9, rtol=0)
    np.testing.assert_allclose(exp_map(log_map(rotation)), rotation, atol=1e-12)


def test_log_at_pi_gives_one_of_the_two_axes():
    rng = np.random.default_rng(3)
    for _ in range(20):
        axis = _unit(rng)
        rotvec = log_map(exp_map(axis * np.pi))
        assert np.linalg.norm(rotvec) == pytest.approx(np.pi, abs=1e-7)
        assert abs(abs(rotvec @ axis) - np.pi) < 1e-7  # n and -n are the same half turn
        np.testing.assert_allclose(exp_map(rotvec), exp_map(axis * np.pi), atol=1e-12)


def test_log_and_exp_agree_with_scipy_on_random_rotations():
    rotations = Rotation.random(500, random_state=7)
    reference = rotations.as_rotvec()
    mine = np.stack([log_map(matrix) for matrix in rotations.as_matrix()])
    np.testing.assert_allclose(mine, reference, atol=1e-12)
    np.testing.assert_allclose(log_map(rotations.as_matrix()), reference, atol=1e-12)
    np.testing.assert_allclose(exp_map(reference), rotations.as_matrix(), atol=1e-14)


def test_batches_match_single_matrices():
    rng = np.random.default_rng(0)
    angles = np.array(HARD_ANGLES + (np.pi,))
    rotations = random_rotations_with_angle(np.resize(angles, 12), rng).reshape(3, 4, 3, 3)
    rotvecs = log_map(rotations)
    axes, kappas = rotation_axis_angle(rotations)
    assert rotvecs.shape == (3, 4, 3) and axes.shape == (3, 4, 3) and kappas.shape == (3, 4)
    assert exp_map(rotvecs).shape == (3, 4, 3, 3) and rotation_angle(rotations).shape == (3, 4)
    for index in np.ndindex(3, 4):
        np.testing.assert_allclose(rotvecs[index], log_map(rotations[index]), atol=1e-12)
        np.testing.assert_allclose(exp_map(rotvecs)[index], exp_map(rotvecs[index]), atol=1e-14)
        axis, kappa = rotation_axis_angle(rotations[index])
        assert isinstance(kappa, float)
        np.testing.assert_allclose(axes[index], axis, atol=1e-12)
        assert kappas[index] == pytest.approx(kappa, abs=1e-12)
        assert rotation_angle(rotations[index]) == pytest.approx(kappa, abs=1e-12)


def test_axis_angle_of_the_identity_and_eq17():
    axis, angle = rotation_axis_angle(np.eye(3))
    assert angle == 0.0 and axis.tolist() == [0.0, 0.0, 1.0]
    axes, angles = rotation_axis_angle(np.stack([np.eye(3), exp_map(np.array([0.0, 0.3, 0.0]))]))
    np.testing.assert_allclose(axes, [[0, 0, 1], [0, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(angles, [0.0, 0.3], atol=1e-15)
    rotation = random_rotation(np.random.default_rng(1), np.pi)
    axis, angle = rotation_axis_angle(rotation)
    np.testing.assert_allclose(rotation @ axis, axis, atol=1e-12)  # R n = n
    assert np.arccos((np.trace(rotation) - 1) / 2) == pytest.approx(angle, abs=1e-9)  # Eq. 17


def test_axis_angle_to_matrix_single_and_batched():
    rng = np.random.default_rng(2)
    axes = rng.normal(size=(5, 3)) * 3.0  # not unit: normalised inside
    angles = rng.uniform(0, np.pi, size=5)
    batch = axis_angle_to_matrix(axes, angles)
    units = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    np.testing.assert_allclose(batch, Rotation.from_rotvec(units * angles[:, None]).as_matrix(), atol=1e-14)
    for k in range(5):
        np.testing.assert_allclose(axis_angle_to_matrix(axes[k], angles[k]), batch[k], atol=1e-14)
    np.testing.assert_allclose(axis_angle_to_matrix(axes, 0.5), axis_angle_to_matrix(axes, np.full(5, 0.5)))


def test_angular_distance_is_the_angle_between_and_broadcasts():
    rng = np.random.default_rng(4)
    base = random_rotations(6, rng)
    offsets = random_rotations_with_angle(np.linspace(0.0, np.pi, 6), rng)
    np.testing.assert_allclose(angular_distance(base, offsets @ base), np.linspace(0.0, np.pi, 6), atol=1e-7)
    np.testing.assert_allclose(angular_distance(base, base[2]), angular_distance(base[2], base), atol=1e-12)
    assert angular_distance(np.eye(3)[None], base).shape == (6,)


def test_minimal_rotation_takes_one_vector_onto_another():
    rng = np.random.default_rng(5)
    for _ in range(10):
        a, b = _unit(rng), _unit(rng)
        rotation = minimal_rotation(a, b)
        np.testing.assert_allclose(rotation @ a, b, atol=1e-12)
        assert rotation_angle(rotation) == pytest.approx(np.arccos(np.clip(a @ b, -1, 1)), abs=1e-9)
    np.testing.assert_allclose(minimal_rotation(a, -a) @ a, -a, atol=1e-12)
    np.testing.assert_array_equal(minimal_rotation(a, a), np.eye(3))


# ------------------------------------------------------------------------ the validator
def test_one_tolerance_for_every_entry_point():
    rotation = random_rotation(np.random.default_rng(0), np.pi)
    inside = rotation + 0.1 * ROTATION_ATOL  # max |R R^T - I| about 0.3 * ROTATION_ATOL
    outside = rotation + 2 * ROTATION_ATOL
    for check in (validate_rotation, rotation_axis_angle, rotation_angle, lambda r: angular_distance(r, r)):
        check(inside)
        with pytest.raises(ValueError, match=r"not a rotation matrix: not orthonormal"):
            check(outside)
    validate_rotation(rotation.astype(np.float32))  # an SVD projection in float32 is far inside


@pytest.mark.parametrize(
    ("matrix", "error", "message"),
    [
        (
            2 * np.eye(3),
            ValueError,
            r"rotation is not a rotation matrix: not orthonormal \(max \|R R\^T - I\| = 3 >",
        ),
        (np.diag([1.0, 1.0, -1.0]), ValueError, r"not a proper rotation \(det = -1, expected 1\)"),
        (np.eye(4), ValueError, r"rotation must have shape \(3, 3\), got \(4, 4\)"),
        (np.full((3, 3), np.nan), ValueError, r"rotation contains NaN or inf"),
        ("eye", TypeError, r"rotation must be a numeric \(3, 3\) array of real numbers, got dtype <U3"),
        (np.eye(3) + 0j, TypeError, r"of real numbers, got dtype complex128"),
        ([[1, 0, 0], [0, 1]], TypeError, r"rotation must be a numeric \(3, 3\) array, got"),
    ],
)
def test_validator_says_what_is_wrong(matrix, error, message):
    with pytest.raises(error, match=message):
        validate_rotation(matrix)


def test_batched_validator_names_the_bad_matrix():
    rotations = random_rotations(8, np.random.default_rng(6)).reshape(2, 4, 3, 3)
    with pytest.raises(ValueError, match=r"must have shape \(3, 3\), got \(2, 4, 3, 3\)"):
        validate_rotation(rotations)  # a batch only where asked for
    np.testing.assert_array_equal(validate_rotation(rotations, batched=True), rotations)
    bad = rotations.copy()
    bad[1, 2] = np.diag([1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match=r"clouds\[1, 2\] is not a rotation matrix: not a proper rotation"):
        validate_rotation(bad, "clouds", batched=True)
    bad[0, 3] *= 1.5
    with pytest.raises(ValueError, match=r"R\[0, 3\] is not a rotation matrix: not orthonormal"):
        validate_rotation(bad, "R", batched=True)
    bad[0, 1, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"R contains NaN or inf: at \(0, 1\)"):
        validate_rotation(bad, "R", batched=True)
    with pytest.raises(ValueError, match=r"rotation_b\[1\] is not a rotation matrix"):
        angular_distance(rotations[0], np.stack([np.eye(3), 2 * np.eye(3)]))


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda: log_map(np.eye(2)), ValueError, r"rotation must have shape \(3, 3\) or \(\.\.\., 3, 3\)"),
        (lambda: log_map(np.full((3, 3), np.inf)), ValueError, r"rotation contains NaN or inf"),
        (lambda: exp_map(np.zeros(4)), ValueError, r"rotvec must have shape \(3,\) or \(\.\.\., 3\)"),
        (lambda: exp_map([0.0, np.nan, 0.0]), ValueError, r"rotvec contains NaN or inf"),
        (lambda: exp_map("x"), ValueError, r"rotvec must be .* of real numbers"),
        (lambda: axis_angle_to_matrix(np.zeros(3), 0.1), ValueError, r"axis must be a non-zero vector"),
        (lambda: axis_angle_to_matrix([0, 0, 1], "0.1"), ValueError, r"angle must be a number of rad"),
        (lambda: axis_angle_to_matrix(np.ones((3, 3)), [0.1, 0.2]), ValueError, r"angle must be .* \(3,\)"),
        (lambda: random_rotations(-1, np.random.default_rng()), ValueError, r"count must be a non-negative"),
        (lambda: quaternion_to_matrix(np.zeros(4)), ValueError, r"quaternions must be finite and non-zero"),
    ],
)
def test_maps_refuse_bad_input_by_name(call, error, message):
    with pytest.raises(error, match=message):
        call()


# ----------------------------------------------------------------------------- sampling
def test_random_rotations_are_haar_distributed():
    # Under the Haar measure the rotation angle has density (1 - cos k) / pi on [0, pi].
    rotations = random_rotations(4000, np.random.default_rng(0))
    # E[R] = 0 under the Haar measure (each entry has variance 1/3: 4000 samples give std 0.009).
    assert np.abs(rotations.mean(axis=0)).max() < 0.04
    angles = rotation_angle(rotations)
    cdf = lambda k: (k - np.sin(k)) / np.pi  # noqa: E731
    assert stats.kstest(angles, cdf).pvalue > 0.01
    # A uniform angle (what random_rotation draws) is not Haar: the same test must see it.
    rng = np.random.default_rng(0)
    uniform = np.array([rotation_angle(random_rotation(rng, np.pi)) for _ in range(4000)])
    assert stats.kstest(uniform, cdf).pvalue < 1e-6


def test_rotations_with_given_angles_and_quaternions():
    angles = np.linspace(0.0, np.pi, 9)
    np.testing.assert_allclose(
        rotation_angle(random_rotations_with_angle(angles, np.random.default_rng(1))), angles, atol=1e-7
    )
    quaternions = np.random.default_rng(2).normal(size=(10, 4))
    np.testing.assert_allclose(
        quaternion_to_matrix(quaternions),
        Rotation.from_quat(quaternions, scalar_first=True).as_matrix(),
        atol=1e-14,
    )


def test_public_names_stay_where_users_import_them():
    import sb3_cher.perception as perception
    import sb3_cher.tracking as tracking

    assert perception.rotation_axis_angle is so3.rotation_axis_angle
    assert perception.angular_distance is so3.angular_distance
    assert perception.random_rotations is so3.random_rotations
    assert tracking.validate_rotation is so3.validate_rotation
    assert tracking.axis_angle is so3.rotation_axis_angle
