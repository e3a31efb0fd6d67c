"""The compiled pieces of the pose estimator's fast path against the plain numpy / torch computations
they replace: the softmax's exponential, the starting poses of the learned alignment, the one-pair ICP
call, the principal spreads of the degenerate-cloud check, the one-pair network kernel."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_cher.perception import random_rotations, random_satellite_mesh, sample_pair
from sb3_cher.perception.icp import batched_symmetric_icp, symmetric_icp_pair
from sb3_cher.perception.kernels import (
    _MAX_LANES,
    _exp_nonpositive,
    _exp_nonpositive_f32,
    _maximum,
    alignment_starts_kernel,
    network_pair_kernel,
    point_spreads_kernel,
)
from sb3_cher.perception.pointnet import (
    InferenceRotationNet,
    PointNetConfig,
    RelativeRotationNet,
    _starts,
    soft_correspondence_covariance,
)
from sb3_cher.perception.preprocess import check_not_degenerate

torch.set_num_threads(1)


def test_exponential_of_the_alignment_softmax_is_exact_to_double_round_off():
    x = -np.linspace(0.0, 30.0, 3001)
    got = np.array([_exp_nonpositive(v) for v in x])
    assert np.max(np.abs(got / np.exp(x) - 1.0)) < 1e-12
    # Below the floor every value counts as exp(-30), 1e-13 of a softmax's top term.
    assert _exp_nonpositive(-1000.0) == pytest.approx(np.exp(-30.0), rel=1e-12)


def test_float32_exponential_of_the_alignment_iterations_is_exact_to_float32_round_off():
    x = -np.linspace(0.0, 30.0, 3001).astype(np.float32)
    got = np.array([_exp_nonpositive_f32(v) for v in x], dtype=np.float64)
    assert np.max(np.abs(got / np.exp(x.astype(np.float64)) - 1.0)) < 1e-5
    assert _exp_nonpositive_f32(np.float32(-1000.0)) == pytest.approx(np.exp(-30.0), rel=1e-5)


@pytest.mark.parametrize("count", [1, _MAX_LANES - 1, _MAX_LANES, 3 * _MAX_LANES + 5, 128])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_blocked_maximum_is_the_maximum(count, dtype):
    rng = np.random.default_rng(count)
    values = rng.normal(size=count).astype(dtype) * 50
    lanes = np.empty(_MAX_LANES, dtype=dtype)
    assert _maximum(values, dtype(-np.inf), lanes) == values.max()  # exact: any order, one maximum
    assert _maximum(values, dtype(1e6), lanes) == dtype(1e6)  # the initial value counts too
    values[count // 2] = 1e4  # wherever the largest value sits
    assert _maximum(values, dtype(-np.inf), lanes) == dtype(1e4)


def test_compiled_starting_poses_equal_the_torch_ones():
    torch.manual_seed(0)
    config = PointNetConfig(encoder_channels=(16, 32), latent_dims=(32,), head_hidden=16,
                            descriptor_channels=(8, 16, 8), refine_iterations=2)  # fmt: skip
    model = RelativeRotationNet(config).eval()
    rng = np.random.default_rng(3)
    a, b = sample_pair(random_satellite_mesh(rng).normalized(), random_rotations(1, rng)[0], rng, 64, 0.01)
    ta, tb = torch.as_tensor(a[None], dtype=torch.float32), torch.as_tensor(b[None], dtype=torch.float32)
    with torch.no_grad():
        head, covariance, _, (similarity, weight_logits) = model._matrices(ta, tb)
        expected = _starts(head, covariance, 3)[0].double().numpy()
        # The covariance the kernel rebuilds from the descriptor products is the torch one.
        descriptors, _ = model.descriptor(torch.cat([ta, tb]))
        again = soft_correspondence_covariance(
            ta, tb, descriptors[:1], descriptors[1:], model.match_log_scale, weight_logits
        )
    assert torch.allclose(again, covariance, atol=1e-6)
    starts = alignment_starts_kernel(
        np.ascontiguousarray(ta[0, :, :3].double().numpy()),
        np.ascontiguousarray(tb[0, :, :3].double().numpy()),
        similarity[0].numpy(),
        float(model.match_log_scale.detach().exp()),
        weight_logits[0].numpy(),
        head[0].double().numpy(),
        3,
    )
    assert starts.shape == (3, 3, 3)
    assert np.allclose(starts, expected, atol=1e-5)
    assert np.allclose(starts[2], np.eye(3))


def test_one_pair_icp_equals_the_batched_call():
    rng = np.random.default_rng(4)
    rotation = random_rotations(1, rng)[0]
    a, b = sample_pair(random_satellite_mesh(rng).normalized(), rotation, rng, 96, 0.01)
    init = random_rotations(1, rng)[0]
    single = symmetric_icp_pair(a, b, init, init_translation=np.array([0.01, -0.02, 0.0]))
    batch = batched_symmetric_icp(
        a[None], b[None], init[None], init_translation=np.array([[0.01, -0.02, 0.0]])
    )
    assert np.array_equal(single.rotation, batch[0][0]) and np.array_equal(single.translation, batch[1][0])
    assert single.fitness == batch[2][0] and single.inlier_rmse == batch[3][0]


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_principal_spreads_equal_numpy(scale):
    rng = np.random.default_rng(5)
    for widths in ([3.0, 1.0, 1e-4], [1.0, 1.0, 1.0], [2.0, 1e-5, 1e-5]):
        cloud = rng.normal(size=(200, 6)) * scale * np.array([*widths, 1, 1, 1]) + 5 * scale
        expected = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(cloud[:, :3].T)), 0.0))[::-1]
        assert np.allclose(point_spreads_kernel(cloud), expected, rtol=1e-9, atol=1e-12 * scale)


def test_degenerate_check_names_a_cloud_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"cloud_a must have shape \(N, 3\)"):
        check_not_degenerate(np.zeros(12), "cloud_a")
    with pytest.raises(ValueError, match="collinear"):
        check_not_degenerate(np.c_[np.linspace(0, 1, 32), np.zeros(32), np.zeros(32)])


def _angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r1 @ r2.T) - 1.0) / 2.0, -1.0, 1.0))))


def test_one_pair_network_kernel_gives_the_tensor_features():
    """M_head, the descriptor products and the point weights of the compiled one-pair kernel are the
    inference twin's tensor outputs (float32 round-off), also for clouds of different sizes."""
    torch.manual_seed(1)
    config = PointNetConfig(encoder_channels=(16, 32), latent_dims=(32, 24), head_hidden=16,
                            descriptor_channels=(8, 16, 8), refine_iterations=2)  # fmt: skip
    model = RelativeRotationNet(config)
    for module in model.modules():  # batch-norm statistics other than the defaults, so folding matters
        if isinstance(module, torch.nn.BatchNorm1d):
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 2.0)
    twin = InferenceRotationNet(model.eval())
    assert twin.has_one_pair_kernel
    rng = np.random.default_rng(5)
    a, b = sample_pair(random_satellite_mesh(rng).normalized(), random_rotations(1, rng)[0], rng, 64, 0.01)
    for cloud_a, cloud_b in ((a, b), (a[:50], b)):
        ta = torch.as_tensor(cloud_a[None], dtype=torch.float32)
        tb = torch.as_tensor(cloud_b[None], dtype=torch.float32)
        with torch.inference_mode():
            head, _, (similarity, logits) = twin._features(ta, tb)
        got = network_pair_kernel(
            ta[0].numpy(), tb[0].numpy(), *twin._packed, config.neighbors
        )  # fmt: skip
        assert got[1].shape == (len(cloud_a), len(cloud_b))
        for mine, theirs in zip(got, (head[0], similarity[0], logits[0])):
            np.testing.assert_allclose(mine, theirs.numpy(), atol=2e-5 * (1 + float(theirs.abs().max())))


def test_one_pair_rotation_of_the_shipped_network_is_the_tensor_paths():
    """The estimator's batch-1 network path (rotation_one_pair) answers as the batched tensor path, to
    float32 round-off amplified by the alignment iterations' sharp matching (measured: at most 0.015 deg
    on 128 benchmark pairs); without a one-pair kernel (no alignment iterations) it says so."""
    from sb3_cher.perception import PoseEstimator

    estimator = PoseEstimator.pretrained(method="network")
    twin = estimator._inference
    rng = np.random.default_rng(6)
    for rotation in random_rotations(4, rng):
        a, b = sample_pair(random_satellite_mesh(rng).normalized(), rotation, rng, 128, 0.01)
        a, b = estimator._prepare(a, b)
        one = estimator.relative_rotation(a, b)  # batch 1: the kernel
        ta, tb = torch.as_tensor(a[None], dtype=torch.float32), torch.as_tensor(b[None], dtype=torch.float32)
        tensors = twin(ta, tb, classify=False)[0][0].double().numpy()
        assert np.allclose(one @ one.T, np.eye(3), atol=1e-9)
        assert _angle_deg(one, tensors) < 0.05
    plain = InferenceRotationNet(RelativeRotationNet(PointNetConfig(refine_iterations=0)).eval())
    assert not plain.has_one_pair_kernel
    with pytest.raises(ValueError, match="no one-pair kernel"):
        plain.rotation_one_pair(a, b)
    with pytest.raises(ValueError, match=r"need \(N, 6\)"):
        twin.rotation_one_pair(a[:, :3], b[:, :3])
