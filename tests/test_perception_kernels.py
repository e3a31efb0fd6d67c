"""The compiled pieces of the pose estimator's fast path against the plain numpy / torch computations
they replace: the softmax's exponential, the starting poses of the learned alignment, the one-pair ICP
call, the principal spreads of the degenerate-cloud check."""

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
    point_spreads_kernel,
)
from sb3_cher.perception.pointnet import (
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
