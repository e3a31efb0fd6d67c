"""Tests of Module II perception: SO(3) helpers, meshes and sampling, open3d preprocessing, ICP,
the PointNet estimator, bad input and a tiny training run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from sb3_cher.common.so3 import random_rotations_with_angle
from sb3_cher.perception import (
    ObjectSet,
    PoseEstimator,
    angular_distance,
    axis_angle_to_matrix,
    cube_mesh,
    geodesic_loss,
    icp_register,
    load_mesh_folder,
    preprocess_scan,
    project_to_so3,
    random_rotations,
    random_satellite_mesh,
    render_partial_view,
    rotation_axis_angle,
    sample_pair,
    sample_surface,
    symmetric_icp_register,
)
from sb3_cher.perception.icp import SymmetricICPConfig, batched_symmetric_icp, symmetric_icp_pair
from sb3_cher.perception.objects import box_mesh
from sb3_cher.perception.pointnet import InferenceRotationNet, PointNetConfig, RelativeRotationNet
from sb3_cher.perception.sampling import normalize_pair, transform_cloud

torch.set_num_threads(1)


def _is_rotation(matrices: np.ndarray, atol: float = 1e-5) -> bool:
    gram = np.swapaxes(matrices, -1, -2) @ matrices
    return bool(np.allclose(gram, np.eye(3), atol=atol) and np.all(np.linalg.det(matrices) > 0))


# ---------------------------------------------------------------------------- SO(3)
def test_svd_projection_gives_rotations_and_finite_gradient_at_identity():
    generator = torch.Generator().manual_seed(0)
    matrices = torch.randn(64, 9, generator=generator, dtype=torch.float64)
    rotations = project_to_so3(matrices)
    assert _is_rotation(rotations.numpy(), atol=1e-10)
    # Projecting a rotation is the identity map.
    assert torch.allclose(project_to_so3(rotations), rotations, atol=1e-10)
    # The closed-form gradient agrees with finite differences, including for det(M) < 0 inputs.
    sample = torch.randn(6, 3, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(project_to_so3, (sample,))
    # Repeated singular values (exact identity) would give NaN through autograd of torch.linalg.svd.
    identity = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1).requires_grad_(True)
    (
        project_to_so3(identity) * torch.randn(2, 3, 3, generator=generator, dtype=torch.float64)
    ).sum().backward()
    assert torch.all(torch.isfinite(identity.grad))


def test_geodesic_loss_equals_angle_and_stays_finite_near_180_degrees():
    rng = np.random.default_rng(0)
    angles = np.array([0.0, 1e-3, 0.1, 1.0, 2.0, 3.0, np.pi - 1e-3])
    base = random_rotations(len(angles), rng)
    relative = random_rotations_with_angle(angles, rng)
    predicted = torch.from_numpy(relative @ base)
    loss = geodesic_loss(predicted, torch.from_numpy(base), reduction="none")
    assert np.allclose(loss.numpy(), angles, atol=2e-3)  # the clamps move only the ends, by < 2e-3 rad
    assert np.allclose(loss.numpy()[1:-1], angles[1:-1], atol=1e-6)
    # Exactly opposite (180 deg) and exactly equal: gradients stay finite.
    flip = torch.from_numpy(axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.pi) @ base[0])
    for target in (flip, torch.from_numpy(base[0])):
        prediction = torch.from_numpy(base[0]).clone().requires_grad_(True)
        geodesic_loss(prediction[None], target[None]).backward()
        assert torch.all(torch.isfinite(prediction.grad))
    with pytest.raises(ValueError, match="shape mismatch"):
        geodesic_loss(predicted[:2], torch.from_numpy(base))


@pytest.mark.parametrize("angle", [1e-9, 1e-6, 1e-3, 0.5, 1.5, 2.5, np.pi - 1e-4, np.pi - 1e-8, np.pi])
def test_rotation_axis_angle_round_trip(angle):
    rng = np.random.default_rng(1)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rotation = axis_angle_to_matrix(axis, angle)
    estimated_axis, estimated_angle = rotation_axis_angle(rotation)
    assert abs(estimated_angle - angle) < 1e-7
    assert np.allclose(rotation @ estimated_axis, estimated_axis, atol=1e-7)  # R n = n (Eq. 17)
    if angle >= np.pi - 1e-6:
        assert abs(abs(estimated_axis @ axis) - 1.0) < 1e-6  # n and -n are the same rotation at pi
    else:
        assert np.allclose(estimated_axis, axis, atol=1e-6)
        assert np.allclose(axis_angle_to_matrix(estimated_axis, estimated_angle), rotation, atol=1e-9)


def test_rotation_axis_angle_batched_identity_and_bad_input():
    rng = np.random.default_rng(2)
    rotations = random_rotations(50, rng)
    axes, angles = rotation_axis_angle(rotations)
    assert axes.shape == (50, 3) and angles.shape == (50,)
    assert np.allclose(axis_angle_to_matrix(axes, angles), rotations, atol=1e-8)
    axis, angle = rotation_axis_angle(np.eye(3))
    assert angle == 0.0 and np.allclose(axis, [0, 0, 1])
    with pytest.raises(ValueError, match="not a rotation"):
        rotation_axis_angle(2 * np.eye(3))
    with pytest.raises(ValueError, match="not a rotation"):
        rotation_axis_angle(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="shape"):
        rotation_axis_angle(np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        rotation_axis_angle(np.full((3, 3), np.nan))


# ---------------------------------------------------------------------------- meshes and sampling
def test_box_faces_point_outwards_and_normalisation_gives_unit_rms_radius():
    box = box_mesh((0.5, 1.0, 2.0), centre=(3.0, -1.0, 0.5))
    outward = np.einsum("ij,ij->i", box.face_normals, box.corners.mean(axis=1) - np.array([3.0, -1.0, 0.5]))
    assert np.all(outward > 0)
    rng = np.random.default_rng(0)
    for mesh in (box, random_satellite_mesh(rng), cube_mesh(3.0)):
        points = sample_surface(mesh.normalized(), 20000, rng)[:, :3]
        assert np.allclose(points.mean(axis=0), 0.0, atol=0.03)
        assert abs(np.sqrt((points**2).sum(1).mean()) - 1.0) < 0.02


def test_sample_surface_shapes_and_points_lie_on_the_surface():
    rng = np.random.default_rng(0)
    cube = cube_mesh(2.0)
    cloud = sample_surface(cube, 128, rng)
    assert cloud.shape == (128, 6)
    assert np.allclose(np.linalg.norm(cloud[:, 3:], axis=1), 1.0)
    # Every point lies on a face: its largest coordinate is the half side, along its normal.
    assert np.allclose(np.abs(cloud[:, :3]).max(axis=1), 1.0)
    assert np.allclose(np.einsum("ij,ij->i", cloud[:, :3], cloud[:, 3:]), 1.0)


def test_sample_pair_follows_the_rotation_convention():
    """Frame b is frame a rotated by R (b ~ R a): rotating b back by R^T puts it on the same cube."""
    rng = np.random.default_rng(3)
    cube = cube_mesh(2.0)
    rotation = random_rotations(1, rng)[0]
    base = random_rotations(1, rng)[0]
    a, b = sample_pair(cube, rotation, rng, num_points=256, noise_std=0.0, base_rotation=base)
    assert a.shape == b.shape == (256, 6)
    assert not np.allclose(a, b)  # each frame samples its own points
    back_a = transform_cloud(a, base.T)
    back_b = transform_cloud(b, (rotation @ base).T)
    half_a, half_b = np.abs(back_a[:, :3]).max(axis=1), np.abs(back_b[:, :3]).max(axis=1)
    # Both clouds are normalised by the same scale, so both put the faces at the same distance.
    assert np.std(half_a) < 0.05 and np.std(half_b) < 0.05
    assert abs(half_a.mean() - half_b.mean()) < 0.05


def test_normalize_pair_and_degenerate_clouds():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100, 3)) * 5 + 10
    b = rng.normal(size=(100, 3)) * 5 - 3
    na, nb, scale = normalize_pair(a, b)
    assert np.allclose(na.mean(0), 0) and np.allclose(nb.mean(0), 0)
    assert abs(0.5 * ((na**2).sum(1).mean() + (nb**2).sum(1).mean()) - 1.0) < 1e-9
    assert scale > 1
    with pytest.raises(ValueError, match="degenerate"):
        normalize_pair(np.ones((20, 3)), np.ones((20, 3)))


def test_object_set_split_is_by_object_and_folder_loader(tmp_path):
    import open3d as o3d

    # YCB-like: <object>/google_16k/textured.obj preferred over <object>/poisson/textured.ply.
    box = o3d.geometry.TriangleMesh.create_box(1.0, 2.0, 3.0)
    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0)
    (tmp_path / "ycb" / "003_cracker_box" / "google_16k").mkdir(parents=True)
    (tmp_path / "ycb" / "003_cracker_box" / "poisson").mkdir(parents=True)
    o3d.io.write_triangle_mesh(str(tmp_path / "ycb" / "003_cracker_box" / "google_16k" / "textured.obj"), box)
    o3d.io.write_triangle_mesh(str(tmp_path / "ycb" / "003_cracker_box" / "poisson" / "textured.ply"), sphere)
    # ContactDB-like: flat folder of PLY files.
    (tmp_path / "contactdb").mkdir()
    o3d.io.write_triangle_mesh(str(tmp_path / "contactdb" / "mug.ply"), box)
    o3d.io.write_triangle_mesh(str(tmp_path / "contactdb" / "apple.stl"), sphere.compute_triangle_normals())
    ycb = load_mesh_folder(tmp_path / "ycb")
    assert [m.name for m in ycb] == ["003_cracker_box"]
    assert len(ycb[0].vertices) == 8  # the box (google_16k), not the sphere (poisson)
    contactdb = load_mesh_folder(tmp_path / "contactdb")
    assert [m.name for m in contactdb] == ["apple", "mug"]
    with pytest.raises(ValueError, match="no"):
        load_mesh_folder(tmp_path / "ycb" / "003_cracker_box" / "missing")

    objects = ObjectSet([*ycb, *contactdb, cube_mesh()], procedural_satellite=True)
    train, test = objects.split(test_fraction=0.34, seed=0)
    assert set(train.class_names).isdisjoint(test.class_names)
    assert "satellite" in train.class_names and "satellite" not in test.class_names
    assert len(train.class_names) + len(test.class_names) == objects.num_classes


def test_partial_view_sees_only_the_side_facing_the_sensor():
    rng = np.random.default_rng(0)
    cube = cube_mesh(1.0)
    sensor = np.array([3.0, 0.0, 0.0])
    view = render_partial_view(cube, np.eye(3), sensor, num_rays=400, rng=rng)
    assert 100 < len(view) <= 400
    # Axis-aligned cube seen from +x: every hit lies on the +x face, normals towards the sensor.
    assert np.allclose(view[:, 0], 0.5, atol=1e-3)
    assert np.allclose(view[:, 3:], [1.0, 0.0, 0.0], atol=1e-3)
    with pytest.raises(ValueError, match="inside"):
        render_partial_view(cube, np.eye(3), np.array([0.1, 0.0, 0.0]))


# ---------------------------------------------------------------------------- preprocessing
def test_preprocess_scan_returns_fixed_count_with_oriented_normals():
    rng = np.random.default_rng(0)
    dense = sample_surface(cube_mesh(1.0), 3000, rng)[:, :3]
    outliers = rng.uniform(5.0, 6.0, size=(5, 3))
    scan = np.concatenate([dense, outliers, [[np.nan, 0.0, 0.0]]])
    cloud = preprocess_scan(scan, num_points=128, voxel_size=0.02)
    assert cloud.shape == (128, 6)
    assert np.abs(cloud[:, :3]).max() < 0.6  # outliers and the NaN row are gone
    assert np.allclose(np.linalg.norm(cloud[:, 3:], axis=1), 1.0, atol=1e-6)
    # Outward orientation on a cube: normal . point > 0.
    assert np.mean(np.einsum("ij,ij->i", cloud[:, :3], cloud[:, 3:]) > 0) > 0.95
    with pytest.raises(ValueError, match="points remain"):
        preprocess_scan(dense[:200], num_points=128, voxel_size=0.5)


def test_voxel_thin_keeps_one_point_per_cube_so_a_dense_near_patch_no_longer_dominates():
    """A patch the sensor sees from close by holds most of a raw scan; on a 1 cm grid it keeps about as
    many points as its area earns, the sparse far surface keeps all of its own, normals stay unit."""
    from sb3_cher.perception.preprocess import voxel_thin

    rng = np.random.default_rng(0)
    near = np.column_stack([rng.uniform(0, 0.02, (900, 2)), np.zeros(900)])  # 2 x 2 cm, 900 returns
    far_grid = np.stack(np.meshgrid(np.arange(10) * 0.03, np.arange(10) * 0.03), -1).reshape(-1, 2)
    far = np.column_stack([far_grid + 0.5, np.zeros(100)])  # 100 returns 3 cm apart: one per cube
    cloud = np.vstack([near, far])
    normals = np.tile([0.0, 0.6, 0.8], (len(cloud), 1)) + rng.normal(0, 0.05, (len(cloud), 3))
    thinned = voxel_thin(np.hstack([cloud, normals]), 0.01)
    near_kept = int(np.sum(thinned[:, 0] < 0.1))
    assert 4 <= near_kept <= 9 and len(thinned) - near_kept == 100
    np.testing.assert_allclose(np.linalg.norm(thinned[:, 3:], axis=1), 1.0, atol=1e-9)
    assert voxel_thin(cloud, 0.01).shape[1] == 3
    for bad in (0.0, -0.01, np.nan, "0.01", True):
        with pytest.raises(ValueError, match="voxel_size"):
            voxel_thin(cloud, bad)


# ---------------------------------------------------------------------------- ICP
def _reference_farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """The textbook loop: start at point 0, then always the point farthest from those chosen."""
    chosen = [0]
    distance = np.sum((points - points[0]) ** 2, axis=1)
    for _ in range(1, count):
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.sum((points - points[chosen[-1]]) ** 2, axis=1))
    return np.array(chosen)


@pytest.mark.parametrize("size", [200, 1000])
def test_farthest_point_sample_selects_the_farthest_points(size):
    """open3d's sampler (used to thin the network's input) picks exactly the reference loop's points,
    normals with them, in the cloud's own order."""
    from sb3_cher.perception.preprocess import farthest_point_sample

    rng = np.random.default_rng(size)
    cloud = np.hstack([rng.normal(size=(size, 3)) * [1.0, 0.5, 0.2], rng.normal(size=(size, 3))])
    sample = farthest_point_sample(cloud, 64)
    expected = cloud[np.sort(_reference_farthest_points(cloud[:, :3], 64))]
    np.testing.assert_array_equal(sample, expected)
    np.testing.assert_array_equal(farthest_point_sample(cloud[:50], 64), cloud[:50])


def test_icp_variants_recover_a_small_rotation():
    rng = np.random.default_rng(4)
    satellite = random_satellite_mesh(rng).normalized()
    errors_open3d, errors_symmetric = [], []
    for _ in range(8):
        rotation = random_rotations_with_angle(np.array([np.deg2rad(6.0)]), rng)[0]
        a, b = sample_pair(satellite, rotation, rng, num_points=128, noise_std=0.01)
        errors_open3d.append(np.rad2deg(angular_distance(icp_register(a, b).rotation, rotation)))
        errors_symmetric.append(np.rad2deg(angular_distance(symmetric_icp_register(a, b).rotation, rotation)))
    # The identity is 6 deg off: both must do much better; the symmetric variant is the more accurate.
    assert np.median(errors_open3d) < 4.0
    assert np.median(errors_symmetric) < 1.5
    assert np.median(errors_symmetric) < np.median(errors_open3d)


# ---------------------------------------------------------------------------- estimator and bad input
@pytest.fixture(scope="module")
def small_network_estimator() -> PoseEstimator:
    torch.manual_seed(0)
    model = RelativeRotationNet(
        PointNetConfig(encoder_channels=(16, 32, 64), latent_dims=(64, 32), head_hidden=16)
    )
    return PoseEstimator(method="network", model=model.eval())


def test_estimator_output_is_a_rotation_for_any_input_layout(small_network_estimator):
    rng = np.random.default_rng(0)
    a, b = sample_pair(cube_mesh(), np.eye(3), rng, num_points=200)
    rotation = small_network_estimator.relative_rotation(a, b)
    assert rotation.shape == (3, 3) and _is_rotation(rotation)
    # (N, 3) input: normals estimated; float32 accepted; batched equals single.
    assert _is_rotation(
        small_network_estimator.relative_rotation(a[:, :3].astype(np.float32), b[:, :3].astype(np.float32))
    )
    batched = small_network_estimator.relative_rotations(np.stack([a, a]), np.stack([b, b]))
    assert batched.shape == (2, 3, 3) and np.allclose(batched[0], batched[1], atol=1e-6)
    # A single pair runs the compiled kernel, a batch the tensor path: their features agree to float32
    # round-off (test_perception_kernels.py), which this untrained network's alignment iterations amplify
    # into a small rotation (measured 0.051 deg on 2026-12-24's CI machine; equal to 1e-5 on another CPU).
    # A pairing or layout error would be degrees off.
    gap = np.degrees(angular_distance(batched[0], rotation))
    assert gap < 0.2, gap
    # Translation and a common scale do not change the estimate (the estimator normalises).
    shifted = small_network_estimator.relative_rotation(
        a * [7, 7, 7, 1, 1, 1] + [1, 2, 3, 0, 0, 0], b * [7, 7, 7, 1, 1, 1]
    )
    assert np.allclose(shifted, rotation, atol=1e-4)


@pytest.mark.parametrize("method", ["network", "icp", "hybrid"])
def test_bad_input_raises_value_error(method, small_network_estimator):
    estimators = {
        "network": small_network_estimator,
        "icp": PoseEstimator(method="icp"),
        "hybrid": PoseEstimator(method="hybrid", model=small_network_estimator.model),
    }
    estimator = estimators[method]
    rng = np.random.default_rng(0)
    good, _ = sample_pair(cube_mesh(), np.eye(3), rng, num_points=64)
    nan_cloud = good.copy()
    nan_cloud[3, 1] = np.nan
    inf_cloud = good.copy()
    inf_cloud[0, 0] = np.inf
    cases = {
        "empty": (np.zeros((0, 6)), good),
        "at least": (good[:5], good),
        "NaN or inf": (nan_cloud, good),
        "NaN or inf ": (good, inf_cloud),
        "shape": (good[:, :4], good[:, :4]),
        "shape ": (good[None], good[None]),
        "mismatched dtypes": (good.astype(np.float32), good),
        "columns": (good[:, :3], good),
        "degenerate": (np.ones((64, 3)), np.ones((64, 3))),
        "float32 or float64": (good.astype(np.int64), good.astype(np.int64)),
        "zero-length normals": (np.concatenate([good[:, :3], np.zeros((64, 3))], axis=1), good),
    }
    for message, (a, b) in cases.items():
        with pytest.raises(ValueError, match=message.strip()):
            estimator.relative_rotation(a, b)
    with pytest.raises(ValueError, match="unknown method"):
        PoseEstimator(method="magic")
    with pytest.raises(ValueError, match="clouds a"):
        estimator.relative_rotations([good], [good, good])


# ---------------------------------------------------------------------------- shipped weights
def test_shipped_weights_load_and_beat_the_identity():
    from sb3_cher.perception import pretrained_weights_path, random_urdf_mesh

    assert pretrained_weights_path().is_file(), "sb3_cher/pretrained/pose_estimator.pt is missing"
    network = PoseEstimator.pretrained(method="network")
    hybrid = PoseEstimator.pretrained(method="hybrid")
    rng = np.random.default_rng(7)
    unseen = [random_urdf_mesh(999 - i).normalized() for i in range(4)]  # held out from training
    rotations = random_rotations_with_angle(np.deg2rad(rng.uniform(30.0, 90.0, size=12)), rng)
    pairs = [sample_pair(unseen[i % 4], rotations[i], rng, 128, 0.01) for i in range(12)]
    estimates = network.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
    errors = np.rad2deg(angular_distance(estimates, rotations))
    identity_errors = np.rad2deg(angular_distance(np.eye(3), rotations))
    # Shipped weights: 36 deg vs 63 deg for the identity on these pairs; an untrained network is no better
    # than the identity (its head starts at zero, the correspondence branch at random).
    assert np.median(errors) < 0.75 * np.median(identity_errors)
    # Tracking regime (1.4-7.2 deg per frame): the hybrid reaches about half a degree.
    small = random_rotations_with_angle(np.deg2rad(np.full(6, 5.0)), rng)
    satellite_pairs = [sample_pair(random_satellite_mesh(rng).normalized(), r, rng, 128, 0.01) for r in small]
    small_errors = np.rad2deg(
        angular_distance(
            hybrid.relative_rotations([a for a, _ in satellite_pairs], [b for _, b in satellite_pairs]), small
        )
    )
    assert np.median(small_errors) < 1.5
    name, probabilities = network.classify(*satellite_pairs[0])
    assert name in network.class_names and abs(probabilities.sum() - 1.0) < 1e-5


# ---------------------------------------------------------------------------- training entry point
def test_tiny_training_run_checkpoints_and_resumes(tmp_path):
    import yaml

    from sb3_cher.perception.estimator import load_weights
    from sb3_cher.perception.train import train_pose_main

    config = {
        "steps": 4,
        "batch_size": 4,
        "n_random_train": 3,
        "n_random_test": 2,
        "named_test": ["bunny"],
        "eval_pairs": 8,
        "eval_every": 2,
        "checkpoint_every": 2,
        "log_every": 1,
        "model": {"encoder_channels": [16, 32, 64], "latent_dims": [64, 32], "head_hidden": 16},
    }
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump(config))
    output = tmp_path / "run"
    args = [
        "--config",
        str(path),
        "--seed",
        "1",
        "--output",
        str(output),
        "--tensorboard-log",
        str(output / "tb"),
    ]
    assert train_pose_main(args) == 0
    checkpoint = torch.load(output / "checkpoint.pt", weights_only=False)
    assert checkpoint["step"] == 4
    model, class_names, metadata = load_weights(output / "pose_estimator.pt")
    assert metadata["steps"] == 4 and "cube" in class_names and "satellite" in class_names
    assert "bunny" not in class_names  # split by object
    assert any((output / "tb").iterdir())
    before = {k: v.clone() for k, v in checkpoint["model"].items()}
    assert train_pose_main([*args, "--resume", str(output / "checkpoint.pt"), "--steps", "6"]) == 0
    resumed = torch.load(output / "checkpoint.pt", weights_only=False)
    assert resumed["step"] == 6
    assert any(not torch.equal(before[k], resumed["model"][k]) for k in before)  # it kept training
    # An interrupted run's checkpoint exports to loadable weights.
    assert (
        train_pose_main(["--export", str(output / "checkpoint.pt"), "--output", str(tmp_path / "export")])
        == 0
    )
    _, _, exported = load_weights(tmp_path / "export" / "pose_estimator.pt")
    assert exported["steps"] == 6 and exported["planned_steps"] == 6
    with pytest.raises(ValueError, match="unknown keys"):
        (tmp_path / "bad.yml").write_text("stepz: 3\n")
        train_pose_main(["--config", str(tmp_path / "bad.yml"), "--output", str(output)])


def test_network_branches_and_hypotheses_are_rotations():
    torch.manual_seed(0)
    clouds = torch.from_numpy(
        np.stack(
            [
                np.concatenate(sample_pair(cube_mesh(), np.eye(3), np.random.default_rng(i), 64))
                for i in range(3)
            ]
        )
    ).float()
    a, b = clouds[:, :64], clouds[:, 64:]
    small = {"encoder_channels": (16, 32, 64), "latent_dims": (64, 32), "head_hidden": 16, "num_classes": 5}
    for correspondence, count in ((True, 2), (False, 1)):
        model = RelativeRotationNet(PointNetConfig(correspondence=correspondence, **small)).eval()
        rotation, logits, latent = model(a, b)
        assert rotation.shape == (3, 3, 3) and logits.shape == (3, 5) and latent.shape == (3, 32)
        assert _is_rotation(rotation.detach().numpy())
        hypotheses = model.hypotheses(a, b)
        assert hypotheses.shape == (3, count, 3, 3) and _is_rotation(hypotheses.detach().numpy())
        assert torch.allclose(hypotheses[:, 0], rotation, atol=1e-5)
    # The paper branch alone starts at the identity; a channel mismatch is refused.
    assert torch.allclose(rotation, torch.eye(3).expand(3, 3, 3), atol=1e-5)
    with pytest.raises(ValueError, match="channels"):
        model(a[..., :3], b[..., :3])


def test_correspondence_branch_is_rotation_equivariant():
    """Turning both clouds by Q turns the correspondence estimate R into Q R Q^T (by construction)."""
    torch.manual_seed(1)
    rng = np.random.default_rng(0)
    model = RelativeRotationNet(PointNetConfig(encoder_channels=(16, 32, 64), latent_dims=(64, 32))).eval()
    relative = random_rotations(1, rng)[0]
    a, b = sample_pair(random_satellite_mesh(rng).normalized(), relative, rng, 96)
    q = random_rotations(1, rng)[0]
    turned_a, turned_b = transform_cloud(a, q), transform_cloud(b, q)
    model = model.double()
    ta = torch.tensor(np.stack([a, turned_a]), dtype=torch.float64)
    tb = torch.tensor(np.stack([b, turned_b]), dtype=torch.float64)
    with torch.no_grad():
        hypotheses = model.hypotheses(ta, tb)[:, 1].numpy()
    assert np.allclose(q @ hypotheses[0] @ q.T, hypotheses[1], atol=1e-8)


# ---------------------------------------------------------------------------- fast inference path
def test_inference_twin_reproduces_the_shipped_network():
    """Folded batch norms and the rest of the inference path give the nn.Module's outputs (eval mode)."""
    from sb3_cher.perception import pretrained_weights_path
    from sb3_cher.perception.estimator import load_weights

    model, _, _ = load_weights(pretrained_weights_path())
    twin = InferenceRotationNet(model)
    rng = np.random.default_rng(11)
    rotations = random_rotations(3, rng)
    pairs = [sample_pair(random_satellite_mesh(rng).normalized(), r, rng, 128, 0.01) for r in rotations]
    a = torch.tensor(np.stack([p[0] for p in pairs]), dtype=torch.float32)
    b = torch.tensor(np.stack([p[1] for p in pairs]), dtype=torch.float32)
    with torch.inference_mode():
        expected = model(a, b)
        expected_hypotheses = model.hypotheses(a, b)
        expected_uneven = model.hypotheses(a[:, :100], b)  # clouds of different sizes: separate passes
    rotation, logits, latent = twin(a, b)
    assert torch.allclose(rotation, expected[0], atol=1e-4)
    assert torch.allclose(logits, expected[1], atol=1e-3 * (1 + expected[1].abs().max()))
    assert torch.allclose(latent, expected[2], atol=1e-4 * (1 + expected[2].abs().max()))
    assert torch.allclose(twin.hypotheses(a, b), expected_hypotheses, atol=1e-4)
    assert torch.allclose(twin.hypotheses(a[:, :100], b), expected_uneven, atol=1e-4)
    with pytest.raises(ValueError, match="channels"):
        twin(a[..., :3], b[..., :3])


def _satellite_and_cube_pairs(seed: int, n_each: int, max_deg: float):
    """``n_each`` satellite then ``n_each`` cube pairs rotated by 2..max_deg deg, stacked (a, b), the
    true rotations and initial guesses 3 deg off the truth."""
    rng = np.random.default_rng(seed)
    rotations = random_rotations_with_angle(np.deg2rad(rng.uniform(2.0, max_deg, size=2 * n_each)), rng)
    meshes = [random_satellite_mesh(rng).normalized() for _ in range(n_each)]
    meshes += [cube_mesh().normalized()] * n_each
    pairs = [sample_pair(m, r, rng, 128, 0.01) for m, r in zip(meshes, rotations)]
    a, b = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    init = random_rotations_with_angle(np.deg2rad(np.full(2 * n_each, 3.0)), rng) @ rotations
    return a, b, rotations, init


def test_batched_symmetric_icp_agrees_with_the_reference():
    a, b, rotations, init = _satellite_and_cube_pairs(12, 3, 8.0)
    rotation, translation, fitness, rmse = batched_symmetric_icp(a, b, init)
    reference = [symmetric_icp_register(a[i], b[i], init[i]) for i in range(6)]
    angles = np.rad2deg(angular_distance(rotation, np.stack([r.rotation for r in reference])))
    # Same algorithm, stopping rules and precision (float64); the compiled search scans only the slab
    # within the match distance, which must find the same matches as the reference's full search.
    assert angles.max() < 1e-6
    assert np.allclose(fitness, [r.fitness for r in reference])
    assert np.allclose(rmse, [r.inlier_rmse for r in reference], atol=1e-9)
    assert np.allclose(translation, np.stack([r.translation for r in reference]), atol=1e-9)
    # Both recover the truth on these easy pairs; so does open3d's point-to-plane ICP, less closely.
    assert np.median(np.rad2deg(angular_distance(rotation, rotations))) < 1.5
    open3d = np.stack([icp_register(a[i], b[i], init[i]).rotation for i in range(6)])
    assert np.median(np.rad2deg(angular_distance(rotation, open3d))) < 3.0
    with pytest.raises(ValueError, match="need"):
        batched_symmetric_icp(a[..., :3], b[..., :3])


def test_compiled_point_pair_features_equal_the_torch_features():
    from sb3_cher.perception.kernels import point_pair_features_kernel
    from sb3_cher.perception.pointnet import invariant_point_features

    rng = np.random.default_rng(16)
    clouds = np.stack([sample_pair(random_satellite_mesh(rng).normalized(), np.eye(3), rng, 128, 0.01)[0]])
    clouds = np.concatenate([clouds, clouds[:, ::-1]]).astype(np.float32)  # reordered copy: same sets
    pair, point = point_pair_features_kernel(clouds, 12)
    expected_pair, expected_point = invariant_point_features(torch.from_numpy(clouds), 12)
    assert pair.shape == (2, 128, 12, 4) and point.shape == (2, 128, 2)
    assert np.allclose(point, expected_point.numpy(), atol=1e-6)
    # The neighbours are unordered: compare each point's features sorted by neighbour distance.
    order = np.argsort(pair[..., 0], axis=2)[..., None]
    expected = expected_pair.numpy()
    expected_order = np.argsort(expected[..., 0], axis=2)[..., None]
    assert np.allclose(
        np.take_along_axis(pair, order, 2), np.take_along_axis(expected, expected_order, 2), atol=1e-5
    )
    assert np.allclose(pair[1], pair[0, ::-1], atol=1e-6)


def test_fast_hybrid_matches_the_reference_hybrid():
    network = PoseEstimator.pretrained(method="network")
    # The network-first order of the fast path makes the reference's decisions; the default cascade is
    # tested below.
    # ... and without the polish, which the reference does not run (tested below).
    hybrid = PoseEstimator(method="hybrid", model=network.model, cascade_fitness=None, polish_config=None)
    reference = PoseEstimator(method="hybrid_reference", model=network.model)
    rng = np.random.default_rng(13)
    rotations = random_rotations_with_angle(np.deg2rad(rng.uniform(1.4, 7.2, size=6)), rng)
    meshes = [random_satellite_mesh(rng).normalized() for _ in range(3)] + [cube_mesh().normalized()] * 3
    pairs = [sample_pair(m, r, rng, 128, 0.01) for m, r in zip(meshes, rotations)]
    pairs[1] = (pairs[1][0][:100], pairs[1][1])  # uneven sizes go in their own group
    clouds_a, clouds_b = [p[0] for p in pairs], [p[1] for p in pairs]
    fast = hybrid.relative_rotations(clouds_a, clouds_b)
    slow = reference.relative_rotations(clouds_a, clouds_b)
    assert np.rad2deg(angular_distance(fast, slow)).max() < 0.05
    assert np.median(np.rad2deg(angular_distance(fast, rotations))) < 1.5
    # Single calls equal the batch; (N, 3) input estimates normals once per cloud.
    assert np.allclose(hybrid.relative_rotation(*pairs[0]), fast[0], atol=1e-6)
    assert _is_rotation(hybrid.relative_rotation(pairs[0][0][:, :3], pairs[0][1][:, :3]))


def test_the_robust_kernel_agrees_with_the_reference_and_changes_the_answer():
    """``SymmetricICPConfig(robust_scale=)``: the compiled kernel and the numpy reference weight the
    residuals alike (same answer), and the weighting changes it (it is not ignored)."""
    a, b, rotations, init = _satellite_and_cube_pairs(12, 3, 8.0)
    robust = SymmetricICPConfig(robust_scale=0.01)
    rotation, translation, fitness, rmse = batched_symmetric_icp(a, b, init, robust)
    reference = [symmetric_icp_register(a[i], b[i], init[i], robust) for i in range(6)]
    angles = np.rad2deg(angular_distance(rotation, np.stack([r.rotation for r in reference])))
    assert angles.max() < 1e-6
    assert np.allclose(translation, np.stack([r.translation for r in reference]), atol=1e-9)
    assert np.allclose(fitness, [r.fitness for r in reference])
    plain = batched_symmetric_icp(a, b, init)[0]
    assert np.rad2deg(angular_distance(rotation, plain)).max() > 1e-4
    assert np.median(np.rad2deg(angular_distance(rotation, rotations))) < 1.5
    single = symmetric_icp_pair(a[0], b[0], init[0], robust)
    assert np.array_equal(single.rotation, rotation[0])
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="robust_scale"):
            SymmetricICPConfig(robust_scale=bad)


def test_symmetric_icp_pair_equals_the_batched_refinement():
    a, b, _, init = _satellite_and_cube_pairs(14, 2, 40.0)
    for start in (None, init):
        rotation, translation, fitness, rmse = batched_symmetric_icp(a, b, start)
        for k in range(4):
            single = symmetric_icp_pair(a[k], b[k], None if start is None else start[k])
            assert np.rad2deg(angular_distance(single.rotation, rotation[k])) < 1e-4
            assert np.allclose(single.translation, translation[k], atol=1e-5)
            assert single.fitness == pytest.approx(fitness[k]) and single.inlier_rmse == pytest.approx(
                rmse[k]
            )
    with pytest.raises(ValueError, match="need"):
        symmetric_icp_pair(a[0, :, :3], b[0, :, :3])


def _count_network_calls(estimator: PoseEstimator, monkeypatch) -> list[int]:
    """Patch ``estimator._network`` to record how many pairs each call gets."""
    calls: list[int] = []
    network = estimator._network

    def counting(pairs, *args, **kwargs):
        calls.append(len(pairs))
        return network(pairs, *args, **kwargs)

    monkeypatch.setattr(estimator, "_network", counting)
    return calls


def test_cascade_skips_the_network_on_tracking_pairs_and_not_on_large_rotations(monkeypatch):
    from sb3_cher.perception import random_urdf_mesh

    network = PoseEstimator.pretrained(method="network")
    hybrid = PoseEstimator(method="hybrid", model=network.model)
    assert hybrid.cascade_fitness is not None  # the cascade is the default
    first = PoseEstimator(method="hybrid", model=network.model, cascade_fitness=None)
    calls, first_calls = _count_network_calls(hybrid, monkeypatch), _count_network_calls(first, monkeypatch)
    rng = np.random.default_rng(15)
    # Tracking regime: consecutive scans 3-7 deg apart are accepted from the identity, no network.
    small = random_rotations_with_angle(np.deg2rad(rng.uniform(3.0, 7.2, size=4)), rng)
    tracking = [sample_pair(random_satellite_mesh(rng).normalized(), r, rng, 128, 0.01) for r in small]
    estimates = hybrid.relative_rotations([a for a, _ in tracking], [b for _, b in tracking])
    assert calls == [] and np.median(np.rad2deg(angular_distance(estimates, small))) < 1.5
    assert np.allclose(hybrid.relative_rotation(*tracking[0]), estimates[0], atol=1e-6)  # batch 1 path
    assert calls == []
    first.relative_rotations([a for a, _ in tracking], [b for _, b in tracking])
    assert first_calls == [4]  # the old order always runs the network
    # A large rotation of an asymmetric object leaves ICP from the identity in a poor fit: the pair
    # goes on to the network, alone (the accepted pairs of the batch do not).
    large = random_rotations_with_angle(np.deg2rad(np.array([150.0])), rng)[0]
    hard = sample_pair(random_urdf_mesh(999).normalized(), large, rng, 128, 0.01)
    identity_fit = symmetric_icp_pair(*hybrid._prepare(*hard), None, hybrid.refinement_config).fitness
    assert identity_fit < hybrid.cascade_fitness
    hybrid.relative_rotations([tracking[0][0], hard[0]], [tracking[0][1], hard[1]])
    assert calls == [1]
    hybrid.relative_rotation(*hard)
    assert calls == [1, 1]


def test_network_starts_choose_the_first_starting_poses_and_default_to_the_weights():
    """``network_starts`` runs the alignment iterations from the first 1-3 starting poses (first
    estimate, correspondence branch, identity); by default every method uses the weights' setting."""
    hybrid = PoseEstimator.pretrained(method="hybrid")
    assert hybrid.network_starts is None and hybrid.model.config.refine_hypotheses == 3
    two = PoseEstimator(method="hybrid", model=hybrid.model, network_starts=2)
    assert two.network_starts == 2
    rng = np.random.default_rng(11)
    a, b = sample_pair(random_satellite_mesh(rng).normalized(), random_rotations(1, rng)[0], rng, 128, 0.01)
    ta, tb = torch.as_tensor(a[None], dtype=torch.float32), torch.as_tensor(b[None], dtype=torch.float32)
    twin = hybrid._inference
    assert twin.hypotheses(ta, tb).shape == (1, 3, 3, 3)
    assert twin.hypotheses(ta, tb, 2).shape == (1, 2, 3, 3)
    # The starting poses come in a fixed order: two starts are the first two of three.
    head, _, matching = twin._features(ta, tb)
    three, _ = twin._refined(ta, tb, head, matching)
    first_two, _ = twin._refined(ta, tb, head, matching, 2)
    assert np.array_equal(three[:, :2], first_two)
    for bad in (0, 4, 1.5, True):
        with pytest.raises(ValueError, match="network_starts"):
            PoseEstimator(method="hybrid", model=hybrid.model, network_starts=bad)
        with pytest.raises(ValueError, match="starts must be 1, 2 or 3"):
            twin(ta, tb, starts=bad)


def test_hybrid_refines_the_network_estimate_with_its_own_settings(monkeypatch):
    """The identity (or ``init``) is refined with ``refinement_config``, the network's estimate with
    ``network_refinement_config`` (at most 4 steps per stage by default), then polished with
    ``polish_config``, on the batch-1, batched and ``estimate`` paths."""
    from sb3_cher.perception import estimator as estimator_module
    from sb3_cher.perception import random_urdf_mesh
    from sb3_cher.perception.estimator import FAST_REFINEMENT, NETWORK_REFINEMENT, POLISH_REFINEMENT

    assert NETWORK_REFINEMENT.max_iterations == 4 and NETWORK_REFINEMENT.stages == FAST_REFINEMENT.stages
    network = PoseEstimator.pretrained(method="network")
    own = SymmetricICPConfig(max_iterations=3, tolerance=1e-3)
    hybrid = PoseEstimator(method="hybrid", model=network.model, network_refinement_config=own)
    assert hybrid.network_refinement_config is own and hybrid.refinement_config is FAST_REFINEMENT
    used: list[SymmetricICPConfig] = []
    pair_icp, batched_icp = estimator_module.symmetric_icp_pair, estimator_module.batched_symmetric_icp

    def recording_pair(a, b, init=None, config=None, init_translation=None):
        used.append(config)
        return pair_icp(a, b, init, config, init_translation)

    def recording_batched(a, b, init=None, config=None, init_translation=None):
        used.append(config)
        return batched_icp(a, b, init, config, init_translation)

    monkeypatch.setattr(estimator_module, "symmetric_icp_pair", recording_pair)
    monkeypatch.setattr(estimator_module, "batched_symmetric_icp", recording_batched)
    rng = np.random.default_rng(16)
    large = random_rotations_with_angle(np.deg2rad(np.array([150.0])), rng)[0]
    hard = sample_pair(random_urdf_mesh(999).normalized(), large, rng, 128, 0.01)  # goes to the network
    hybrid.relative_rotation(*hard)
    assert used == [FAST_REFINEMENT, own, POLISH_REFINEMENT]
    used.clear()
    hybrid.relative_rotations([hard[0], hard[0]], [hard[1], hard[1]])
    assert used == [FAST_REFINEMENT, own, POLISH_REFINEMENT]
    used.clear()
    assert hybrid.estimate(*hard).source in ("network", "icp")
    # ... and estimate() scores the polished pose as the refinement would (no iteration).
    assert used == [FAST_REFINEMENT, own, POLISH_REFINEMENT, replace(FAST_REFINEMENT, max_iterations=0)]
