"""The hybrid's polish (:data:`~sb3_cher.perception.estimator.POLISH_REFINEMENT`): its last, tight ICP stage
for global estimates, started from the refined rotation and translation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sb3_cher.perception import PoseEstimator, angular_distance
from sb3_cher.perception.benchmark_pairs import rotations_in_bin
from sb3_cher.perception.estimator import POLISH_REFINEMENT
from sb3_cher.perception.icp import symmetric_icp_pair
from sb3_cher.perception.objects import default_object_split
from sb3_cher.perception.views import view_pair


@pytest.fixture(scope="module")
def estimators() -> tuple[PoseEstimator, PoseEstimator]:
    polished = PoseEstimator.pretrained()
    plain = PoseEstimator(method="hybrid", model=polished.model, polish_config=None)
    return polished, plain


@pytest.fixture(scope="module")
def pairs() -> tuple[list, np.ndarray]:
    """Partial noisy views of the unseen objects turned by 10-45 deg (seed 99: neither the seeds the
    polish was chosen on, 4242-4243, nor the benchmark's 123)."""
    rng = np.random.default_rng(99)
    meshes = default_object_split()[1].meshes
    rotations = rotations_in_bin(10.0, 45.0, 40, rng)
    made = [
        view_pair(meshes[i % len(meshes)], r, rng, num_points=128, noise_std=0.01)
        for i, r in enumerate(rotations)
    ]
    return made, rotations


def test_the_polish_sharpens_global_estimates_of_partial_views(estimators, pairs) -> None:
    polished, plain = estimators
    clouds, truth = pairs
    errors = {}
    for name, estimator in (("polished", polished), ("plain", plain)):
        rotations = estimator.relative_rotations([a for a, _ in clouds], [b for _, b in clouds])
        errors[name] = np.rad2deg(angular_distance(rotations, truth))
    assert np.median(errors["polished"]) < np.median(errors["plain"])
    assert (errors["polished"] <= 5).sum() >= (errors["plain"] <= 5).sum()
    # The default and the pretrained estimator polish; the batched path equals single calls.
    assert PoseEstimator(method="hybrid", model=polished.model).polish_config == POLISH_REFINEMENT
    single = np.stack([polished.estimate(a, b).rotation for a, b in clouds[:5]])
    batched = polished.relative_rotations([a for a, _ in clouds[:5]], [b for _, b in clouds[:5]])
    assert np.rad2deg(angular_distance(single, batched)).max() < 1e-6


def test_an_estimate_from_an_init_is_not_polished_and_fitness_keeps_its_scale(estimators, pairs) -> None:
    polished, plain = estimators
    (a, b), truth = pairs[0][3], pairs[1][3]
    guess = polished.estimate(a, b, init=truth)
    assert np.allclose(guess.rotation, plain.estimate(a, b, init=truth).rotation)
    # A global estimate's fitness is the refinement's score of the pose it returns.
    estimate = polished.estimate(a, b)
    assert estimate.source in ("icp", "network")
    na, nb, centroid_a, centroid_b, scale = polished._prepare_scaled(a, b)
    shift = (estimate.translation - centroid_b + estimate.rotation @ centroid_a) / scale
    scoring = replace(polished.refinement_config, max_iterations=0)
    score = symmetric_icp_pair(na, nb, estimate.rotation, scoring, shift)
    assert estimate.fitness == pytest.approx(score.fitness, abs=1e-9)
    assert np.allclose(score.rotation, estimate.rotation)


def test_a_bad_polish_config_is_refused() -> None:
    with pytest.raises(ValueError, match="polish_config must be a SymmetricICPConfig or None"):
        PoseEstimator(method="symmetric_icp", polish_config=(0.1, 0.7))
