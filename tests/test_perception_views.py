"""Partial views, the learned alignment iterations, ``PoseEstimator.estimate`` and degenerate clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_cher.common.so3 import random_rotations, random_rotations_with_angle
from sb3_cher.perception import PoseEstimator, angular_distance, cube_mesh, satellite_mesh
from sb3_cher.perception.objects import ObjectSet, random_satellite_mesh
from sb3_cher.perception.pointnet import (
    InferenceRotationNet,
    PointNetConfig,
    RelativeRotationNet,
    refine_alignment,
    weighted_procrustes,
)
from sb3_cher.perception.preprocess import check_not_degenerate
from sb3_cher.perception.sampling import RotationDistribution, sample_surface
from sb3_cher.perception.views import ViewConfig, ViewPairGenerator, render_view, view_pair


def test_view_of_a_cube_face_on_shows_only_the_near_face():
    rng = np.random.default_rng(0)
    mesh = cube_mesh().normalized()
    surface = sample_surface(mesh, 4000, rng)
    hits = render_view(surface, np.eye(3), np.array([0.0, 0.0, 1.0]), ViewConfig(), rng)
    half = np.abs(mesh.vertices).max()
    assert len(hits) > 100
    np.testing.assert_allclose(hits[:, 2], half, atol=1e-9)  # only the z = +half face faces the sensor


def test_view_hides_the_far_side_of_a_concave_object():
    """A satellite seen along its boom: every return is on the sensor's side of the centre plane, and
    the returns are far fewer than the samples (occlusion, not just back faces)."""
    rng = np.random.default_rng(1)
    mesh = satellite_mesh().normalized()
    surface = sample_surface(mesh, 4000, rng)
    direction = np.array([0.3, 1.0, 0.2])
    hits = render_view(surface, np.eye(3), direction, ViewConfig(), rng)
    depth = hits @ (direction / np.linalg.norm(direction))
    assert len(hits) < 0.5 * len(surface)
    # The returns' mean lies towards the sensor.
    assert depth.mean() > 0


def test_range_noise_moves_returns_along_the_rays():
    rng = np.random.default_rng(2)
    surface = sample_surface(cube_mesh().normalized(), 4000, rng)
    clean = render_view(surface, np.eye(3), np.array([0.0, 0.0, 1.0]), ViewConfig(), np.random.default_rng(5))
    noisy = render_view(
        surface, np.eye(3), np.array([0.0, 0.0, 1.0]), ViewConfig(), np.random.default_rng(5), 0.01
    )
    offsets = noisy - clean
    assert 0.005 < np.std(np.linalg.norm(offsets, axis=1)) < 0.02
    # A ray from a sensor on the z axis is mostly along z.
    assert np.mean(np.abs(offsets[:, 2])) > 3 * np.mean(np.abs(offsets[:, 0]))


def test_view_pair_shapes_and_partial_fraction():
    rng = np.random.default_rng(3)
    a, b = view_pair(satellite_mesh().normalized(), random_rotations(1, rng)[0], rng, num_points=64)
    assert a.shape == b.shape == (64, 6)
    np.testing.assert_allclose(np.linalg.norm(a[:, 3:], axis=1), 1.0, atol=1e-6)
    objects = ObjectSet([cube_mesh()])
    generator = ViewPairGenerator(objects, RotationDistribution(), 32, 0.0, seed=0, partial_fraction=0.0)
    batch = generator.sample(2)
    assert batch.cloud_a.shape == (2, 32, 6)
    with pytest.raises(ValueError, match="partial_fraction"):
        ViewPairGenerator(objects, partial_fraction=1.5)
    with pytest.raises(ValueError, match="distance"):
        ViewConfig(distance=0.5)


def test_weighted_procrustes_recovers_a_rigid_transform():
    rng = np.random.default_rng(4)
    rotation = torch.as_tensor(random_rotations(2, rng), dtype=torch.float32)
    source = torch.randn(2, 50, 3)
    target = source @ rotation.transpose(1, 2) + torch.tensor([0.3, -0.2, 0.1])
    r, t = weighted_procrustes(source, target, torch.full((2, 50), 1 / 50))
    assert torch.allclose(r, rotation, atol=1e-4)
    assert torch.allclose(t, torch.tensor([0.3, -0.2, 0.1]).expand(2, 3), atol=1e-4)


def test_refine_alignment_converges_from_a_nearby_start_with_spatial_matching_only():
    """With uninformative descriptors (all products equal) the iterations are a soft ICP: from 15 deg
    off they close in on the truth, and the inlier mass is high."""
    rng = np.random.default_rng(5)
    surface = sample_surface(satellite_mesh().normalized(), 200, rng)
    truth = random_rotations_with_angle(np.array([np.deg2rad(15.0)]), rng)[0]
    a = torch.as_tensor(surface[None], dtype=torch.float32)
    b = a.clone()
    b[..., :3] = a[..., :3] @ torch.as_tensor(truth.T, dtype=torch.float32)
    b[..., 3:] = a[..., 3:] @ torch.as_tensor(truth.T, dtype=torch.float32)
    k = 6
    rotations, _, mass = refine_alignment(
        a, b, torch.zeros(1, 200, 200), torch.zeros(1, 200), torch.eye(3)[None], torch.zeros(1, 3),
        torch.zeros(k), torch.log(2.0 * 4.0 ** torch.arange(k, dtype=torch.float32)),
        torch.zeros(k), torch.full((k,), -5.0),
    )  # fmt: skip
    errors = [np.degrees(angular_distance(r[0].numpy(), truth)) for r in rotations]
    assert errors[-1] < 2.0 < 15.0
    assert float(mass) > 0.9


def test_refined_network_and_its_inference_twin_agree():
    torch.manual_seed(0)
    config = PointNetConfig(encoder_channels=(16, 32), latent_dims=(32,), head_hidden=16,
                            descriptor_channels=(8, 16, 8), refine_iterations=3)  # fmt: skip
    model = RelativeRotationNet(config).eval()
    rng = np.random.default_rng(6)
    a, b = view_pair(satellite_mesh().normalized(), random_rotations(1, rng)[0], rng, num_points=48)
    ta, tb = torch.as_tensor(a[None], dtype=torch.float32), torch.as_tensor(b[None], dtype=torch.float32)
    with torch.no_grad():
        reference = model(ta, tb)[0]
        ranked = model.hypotheses(ta, tb)
    twin = InferenceRotationNet(model)
    assert torch.allclose(twin(ta, tb)[0], reference, atol=1e-4)
    assert ranked.shape == (1, 3, 3, 3)
    assert torch.allclose(ranked[:, 0], reference, atol=1e-5)  # the best-matching start comes first
    first, iterates, mass, _ = model.iterates(ta, tb, starts=2)
    assert len(iterates) == 3 and iterates[0].shape == (1, 2, 3, 3) and mass.shape == (1, 2)
    with pytest.raises(ValueError, match="correspondence"):
        RelativeRotationNet(PointNetConfig(correspondence=False, refine_iterations=2))


@pytest.fixture(scope="module")
def hybrid() -> PoseEstimator:
    return PoseEstimator.pretrained(method="hybrid")


def test_estimate_recovers_rotation_and_translation_of_partial_views(hybrid):
    rng = np.random.default_rng(7)
    mesh = satellite_mesh()
    surface = sample_surface(mesh, 6000, rng)
    base = random_rotations(1, rng)[0]
    truth = random_rotations_with_angle(np.array([np.deg2rad(4.0)]), rng)[0]
    direction = np.array([0.2, -0.4, 1.0])
    a = render_view(surface, base, direction, ViewConfig(), rng, 0.002)
    b = render_view(surface, truth @ base, direction, ViewConfig(), rng, 0.002)
    shift = np.array([0.5, -1.0, 2.0])
    sensor = 4.0 * np.sqrt((surface[:, :3] ** 2).sum(1).max()) * direction / np.linalg.norm(direction)
    estimate = hybrid.estimate(a, b + shift, viewpoint=sensor)
    assert estimate.source == "icp" and estimate.network_calls == 0
    assert np.degrees(angular_distance(estimate.rotation, truth)) < 2.0
    # b + shift ~ R a + t: the translation is the shift (the rotation is about the mesh origin).
    np.testing.assert_allclose(estimate.translation, shift, atol=0.05)
    guided = hybrid.relative_rotation(a, b, init=truth)
    assert np.degrees(angular_distance(guided, truth)) < 2.0


def test_estimate_uses_the_guess_and_falls_back_to_the_network(hybrid):
    rng = np.random.default_rng(8)
    surface = sample_surface(satellite_mesh(), 6000, rng)
    truth = random_rotations_with_angle(np.array([np.deg2rad(100.0)]), rng)[0]
    direction = np.array([0.0, 0.3, 1.0])
    a = render_view(surface, np.eye(3), direction, ViewConfig(), rng)
    b = render_view(surface, truth, direction, ViewConfig(), rng)
    # The object turns about its origin: the right translation guess is 0 (not the centroid shift).
    guided = hybrid.estimate(a, b, init=truth, init_translation=np.zeros(3))
    # The two views overlap only in part, so even the right alignment may match under the cascade's
    # share and the network be asked too; the refined guess fits better and is kept.
    assert guided.source == "icp"
    assert np.degrees(angular_distance(guided.rotation, truth)) < 6.0  # little overlap: a few degrees
    np.testing.assert_allclose(guided.translation, 0.0, atol=0.05)
    blind = hybrid.estimate(a, b)  # the identity is 100 deg off: ICP's fit is poor, the network runs
    assert blind.network_calls == 1
    with pytest.raises(ValueError, match="init"):
        hybrid.estimate(a, b, init=np.ones((3, 3)))
    with pytest.raises(ValueError, match="init_translation"):
        hybrid.estimate(a, b, init_translation=np.zeros(3))
    with pytest.raises(ValueError, match="viewpoint"):
        hybrid.estimate(a, b, viewpoint=np.array([np.nan, 0.0, 0.0]))


def test_large_clouds_are_thinned_before_any_stage(hybrid):
    rng = np.random.default_rng(9)
    cloud = sample_surface(cube_mesh(), 100_000, rng)
    estimator = PoseEstimator(method="symmetric_icp", max_input_points=512)
    rotation = estimator.relative_rotation(cloud, cloud.copy())
    assert np.degrees(angular_distance(rotation, np.eye(3))) < 1.0
    assert len(estimator._thin_input(cloud)) == 512
    with pytest.raises(ValueError, match="max_input_points"):
        PoseEstimator(method="icp", max_input_points=8)


@pytest.mark.parametrize(
    "cloud, message",
    [
        (np.c_[np.linspace(0, 1, 64), 2 * np.linspace(0, 1, 64), np.zeros(64)], "collinear"),
        (  # a flat disc: rings of 16 points at radii 0.25 ... 1
            np.c_[
                np.tile(np.cos(np.linspace(0, 2 * np.pi, 16, endpoint=False)), 4),
                np.tile(np.sin(np.linspace(0, 2 * np.pi, 16, endpoint=False)), 4),
                np.zeros(64),
            ]
            * np.repeat([0.25, 0.5, 0.75, 1.0], 16)[:, None],
            "disc",
        ),
    ],
)
def test_degenerate_clouds_are_refused(cloud, message, hybrid):
    with pytest.raises(ValueError, match=message):
        check_not_degenerate(cloud)
    with pytest.raises(ValueError, match=message):
        hybrid.relative_rotation(cloud, cloud.copy())


def test_flat_but_not_round_clouds_are_accepted():
    rng = np.random.default_rng(10)
    rectangle = np.c_[rng.uniform(-1, 1, 64), rng.uniform(-0.3, 0.3, 64), np.zeros(64)]
    check_not_degenerate(rectangle)


def test_network_runs_on_the_inference_thread_count_and_restores_it(monkeypatch):
    seen = []
    estimator = PoseEstimator.pretrained(method="network", inference_threads=1)
    original = estimator._inference.__class__.__call__

    def spy(self, a, b, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return original(self, a, b, *args, **kwargs)

    monkeypatch.setattr(estimator._inference.__class__, "__call__", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rng = np.random.default_rng(11)
        a, b = view_pair(satellite_mesh().normalized(), np.eye(3), rng, num_points=64)
        estimator.relative_rotation(a, b)
        # One pair runs the network's compiled kernel (no torch); a batch runs the tensor path.
        assert seen == [] and torch.get_num_threads() == 2
        estimator.relative_rotations([a, a], [b, b])
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="inference_threads"):
        PoseEstimator(method="icp", inference_threads=0)
    assert PoseEstimator.pretrained().method == "hybrid"  # the default is the most accurate method


def test_extra_inference_iterations_follow_their_beta_factors():
    torch.manual_seed(0)
    config = PointNetConfig(encoder_channels=(16, 32), latent_dims=(32,), head_hidden=16,
                            descriptor_channels=(8, 16, 8), refine_iterations=3,
                            refine_extra_iterations=2, refine_extra_beta_factor=4.0)  # fmt: skip
    model = RelativeRotationNet(config).eval()
    trained = model.refinement_parameters()
    assert all(len(p) == 3 for p in trained)
    # None: the config's copies at its factor; a sequence: one iteration per factor instead
    from_config = model.refinement_parameters(inference=True)
    explicit = model.refinement_parameters(inference=True, extra_beta_factors=[4.0, 4.0])
    for p, q in zip(from_config, explicit):
        assert torch.equal(p, q)
    log_alpha, log_beta, log_gamma, slack = model.refinement_parameters(
        inference=True, extra_beta_factors=[4.0, 16.0, 64.0]
    )
    assert len(log_beta) == 6
    expected = trained[1][-1] + torch.log(torch.tensor([4.0, 16.0, 64.0]))
    assert torch.allclose(log_beta[3:], expected)
    assert torch.equal(log_alpha[3:], trained[0][-1:].expand(3))
    assert torch.equal(slack[3:], trained[3][-1:].expand(3))
    assert all(len(p) == 3 for p in model.refinement_parameters(inference=True, extra_beta_factors=()))
    twin = InferenceRotationNet(model, extra_beta_factors=[4.0, 16.0])
    assert len(twin.refinement[1]) == 5
    np.testing.assert_allclose(twin.refinement[1][3:], np.exp(trained[1][-1].item()) * np.array([4.0, 16.0]))


def test_the_network_alone_runs_its_extra_iterations_and_the_hybrid_does_not():
    from sb3_cher.perception.estimator import NETWORK_ALONE_EXTRA_BETA_FACTORS

    network = PoseEstimator.pretrained(method="network")
    plain = PoseEstimator.pretrained(method="network", network_extra_beta_factors=())
    hybrid = PoseEstimator.pretrained(method="hybrid")
    trained = network.model.config.refine_iterations
    assert network.network_extra_beta_factors == NETWORK_ALONE_EXTRA_BETA_FACTORS
    assert len(network._inference.refinement[1]) == trained + len(NETWORK_ALONE_EXTRA_BETA_FACTORS)
    assert len(plain._inference.refinement[1]) == trained
    assert hybrid.network_extra_beta_factors is None and len(hybrid._inference.refinement[1]) == trained
    # The sharper matching closes the last degree: partial views of satellites never seen in training,
    # 2-8 deg apart (measured: median 0.6-0.7 deg with it, 1.3 deg without).
    rng = np.random.default_rng(11)
    errors = {"extra": [], "plain": []}
    for _ in range(24):
        mesh = random_satellite_mesh(rng).normalized()
        truth = random_rotations_with_angle(np.deg2rad(rng.uniform(2.0, 8.0, 1)), rng)[0]
        a, b = view_pair(mesh, truth, rng, num_points=128, noise_std=0.01)
        errors["extra"].append(np.degrees(angular_distance(network.relative_rotation(a, b), truth)))
        errors["plain"].append(np.degrees(angular_distance(plain.relative_rotation(a, b), truth)))
    assert np.median(errors["extra"]) < 0.8 * np.median(errors["plain"]), errors
    assert np.median(errors["extra"]) < 1.0, errors


@pytest.mark.parametrize(
    "factors, message",
    [
        ("4", "a sequence of positive numbers"),
        (4.0, "a sequence of positive numbers"),
        ([4.0, -1.0], "positive finite numbers"),
        ([float("nan")], "positive finite numbers"),
        ([True], "positive finite numbers"),
        ([2.0] * 65, "more than 64"),
    ],
)
def test_bad_extra_iteration_factors_are_refused(factors, message):
    with pytest.raises(ValueError, match=message):
        PoseEstimator(method="symmetric_icp", network_extra_beta_factors=factors)
