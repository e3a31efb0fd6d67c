"""Free-space consistency of a pose (``sb3_cher.perception.free_space``) and the hybrid's global search."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_cher.common.so3 import random_rotations, rotation_angle
from sb3_cher.perception import PoseEstimator, angular_distance
from sb3_cher.perception.benchmark_pairs import rotations_in_bin, view_pair_with_truth
from sb3_cher.perception.free_space import free_space_violations, view_direction
from sb3_cher.perception.objects import box_mesh, default_object_split
from sb3_cher.perception.preprocess import estimate_normals
from sb3_cher.perception.sampling import sample_pair, sample_surface
from sb3_cher.perception.views import ViewConfig, render_view


@pytest.fixture(scope="module")
def large_rotation_pairs() -> list:
    """Partial-view pairs of 45-180 deg of the unseen test objects, with their truth."""
    rng = np.random.default_rng(31)
    meshes = default_object_split()[1].meshes
    rotations = rotations_in_bin(45.0, 180.0, 24, rng)
    return [view_pair_with_truth(meshes[i % len(meshes)], r, rng) for i, r in enumerate(rotations)]


def test_the_direction_from_oriented_normals_points_at_the_sensor() -> None:
    rng = np.random.default_rng(0)
    surface = sample_surface(box_mesh((1.0, 0.6, 0.4)), 4000, rng)
    for direction in np.eye(3)[[0, 2]].tolist() + [[0.6, -0.48, 0.64]]:
        direction = np.asarray(direction) / np.linalg.norm(direction)
        rotation = random_rotations(1, rng)[0]
        returns = render_view(surface, rotation, direction, ViewConfig(), rng)
        sensor = 4.0 * np.sqrt((surface[:, :3] ** 2).sum(1).max()) * direction
        a = estimate_normals(returns, viewpoint=sensor)
        estimated = view_direction(a, a)
        assert np.degrees(np.arccos(np.clip(estimated @ direction, -1, 1))) < 35.0
        # With the viewpoint, the direction from the cloud's centroid to it.
        towards = sensor - a[:, :3].mean(0)
        np.testing.assert_allclose(view_direction(a, a, viewpoint=sensor), towards / np.linalg.norm(towards))


def test_the_truth_violates_free_space_less_than_wrong_poses(large_rotation_pairs) -> None:
    """Counted over pairs: the true pose's violations are small, and below those of most random poses
    (which put points where the sensor saw through)."""
    rng = np.random.default_rng(5)
    truth_scores, below = [], []
    for pair in large_rotation_pairs:
        direction = view_direction(pair.cloud_a, pair.cloud_b)
        wrong = random_rotations(32, rng)
        far = np.rad2deg(rotation_angle(np.einsum("kji,jl->kil", wrong, pair.rotation))) > 30
        rotations = np.concatenate([pair.rotation[None], wrong[far]])
        translations = np.zeros((len(rotations), 3))
        translations[0] = pair.translation
        scores = free_space_violations(pair.cloud_a, pair.cloud_b, rotations, translations, direction)
        assert scores.shape == (len(rotations),) and np.all((scores >= 0) & (scores <= 2))
        truth_scores.append(scores[0])
        below.append(np.mean(scores[1:] > scores[0]))
    assert np.median(truth_scores) < 0.05
    assert np.mean(below) > 0.8


def test_free_space_refuses_bad_input(large_rotation_pairs) -> None:
    pair = large_rotation_pairs[0]
    a, b, d = pair.cloud_a, pair.cloud_b, view_direction(pair.cloud_a, pair.cloud_b)
    rotation, translation = pair.rotation[None], pair.translation[None]
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        free_space_violations(a[:, :3], b, rotation, translation, d)
    with pytest.raises(ValueError, match="rotations"):
        free_space_violations(a, b, rotation[0], translation, d)
    with pytest.raises(ValueError, match="unit 3-vector"):
        free_space_violations(a, b, rotation, translation, 2 * d)
    bad = a.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="cloud_a contains NaN"):
        free_space_violations(bad, b, rotation, translation, d)
    # Normals pointing every way (a full surface's, outwards) give no direction to a sensor.
    sphere = np.random.default_rng(0).normal(size=(200, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    with pytest.raises(ValueError, match="not oriented towards one sensor"):
        view_direction(np.hstack([sphere, sphere]), np.hstack([sphere, sphere]))


def test_the_global_search_solves_no_fewer_large_rotations(large_rotation_pairs) -> None:
    """Over large rotations between partial views the hybrid with its global search (fit and free space
    over 32 starts) is within 10 deg at least as often as without it (on 400 such pairs of the ceiling
    script's seeds 4242 / 4243, 64 starts: 43 / 53 pairs against 32 / 37); its first candidate is the
    hybrid's own estimate."""
    plain = PoseEstimator.pretrained()
    search = PoseEstimator(method="hybrid", model=plain.model, global_starts=32)
    solved = {"plain": 0, "search": 0}
    for pair in large_rotation_pairs:
        for name, estimator in (("plain", plain), ("search", search)):
            estimate = estimator.relative_rotation(pair.cloud_a, pair.cloud_b)
            solved[name] += int(np.rad2deg(angular_distance(estimate[None], pair.rotation[None])[0]) < 10)
    assert solved["search"] >= solved["plain"], solved


def test_the_global_search_options_are_checked() -> None:
    with pytest.raises(ValueError, match="global_starts"):
        PoseEstimator(method="hybrid", global_starts=-1)
    with pytest.raises(ValueError, match="global_starts"):
        PoseEstimator(method="hybrid", global_starts=2.5)
    with pytest.raises(ValueError, match="option of method 'hybrid'"):
        PoseEstimator(method="icp", global_starts=8)
    with pytest.raises(ValueError, match="free_space_weight"):
        PoseEstimator(method="hybrid", free_space_weight=-1.0)
    with pytest.raises(ValueError, match="free_space_weight"):
        PoseEstimator(method="hybrid", free_space_weight=float("nan"))
    assert PoseEstimator(method="icp").global_starts == 0


def test_pairs_not_seen_from_one_sensor_skip_the_global_search() -> None:
    """Whole surfaces (the paper's full-surface pairs) have normals facing every way: no sensor direction,
    so the search keeps the hybrid's own estimate (the fit alone would pick worse the more starts it sees)."""
    rng = np.random.default_rng(2)
    plain = PoseEstimator.pretrained()
    search = PoseEstimator(method="hybrid", model=plain.model, global_starts=16)
    meshes = default_object_split()[1].meshes
    for mesh, rotation in zip(meshes[:3], rotations_in_bin(45.0, 180.0, 3, rng)):
        a, b = sample_pair(mesh, rotation, rng, 128, 0.01)
        na, nb = search._prepare(a, b)
        with pytest.raises(ValueError, match="not oriented towards one sensor"):
            view_direction(na, nb)
        start, shift = random_rotations(1, rng), rng.normal(size=(1, 3))
        kept = search._global_search([(na, nb)], start, shift)
        np.testing.assert_array_equal(kept[0], start)
        np.testing.assert_array_equal(kept[1], shift)
        np.testing.assert_array_equal(search.relative_rotation(a, b), plain.relative_rotation(a, b))


def test_estimate_runs_the_global_search_as_the_batched_path_does(large_rotation_pairs) -> None:
    """``estimate`` (one pair, the tracker's call) ends its network path in the same search as
    ``relative_rotation``'s batched path; given the sensor's position it uses its true direction."""
    plain = PoseEstimator.pretrained()
    search = PoseEstimator(method="hybrid", model=plain.model, global_starts=16, polish_config=None)
    moved = 0
    for pair in large_rotation_pairs[:8]:
        single = search.estimate(pair.cloud_a, pair.cloud_b)
        np.testing.assert_allclose(
            single.rotation, search.relative_rotation(pair.cloud_a, pair.cloud_b), atol=1e-9
        )
        unsearched = plain.estimate(pair.cloud_a, pair.cloud_b)
        if single.source == "network":
            moved += not np.allclose(single.rotation, unsearched.rotation)
        # A sensor far along the normals' own direction: the same answer as without the viewpoint.
        far = pair.cloud_a[:, :3].mean(0) + 1e6 * view_direction(pair.cloud_a, pair.cloud_b)
        with_viewpoint = search.estimate(pair.cloud_a, pair.cloud_b, viewpoint=far)
        np.testing.assert_allclose(with_viewpoint.rotation, single.rotation, atol=1e-9)
    assert moved >= 1  # the search changed some network answers
