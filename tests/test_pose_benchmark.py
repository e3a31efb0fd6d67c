"""The pose benchmark's pieces (benchmarks/pose_estimation.py, sb3_cher.perception.benchmark_pairs) on a
handful of pairs: the clouds are view_pair's, the overlap and the bins measure what they say, the
RPM-Net crop keeps 70 %, the goals are judged from the numbers."""

import numpy as np
import pytest

from sb3_cher.common.so3 import random_rotations_with_angle, rotation_angle
from sb3_cher.perception import PoseEstimator, angular_distance, random_satellite_mesh
from sb3_cher.perception.benchmark_pairs import (
    RPMNetProtocol,
    crop_half_space,
    error_summary,
    rotations_in_bin,
    rpm_net_pair,
    view_overlap,
    view_pair_with_truth,
)
from sb3_cher.perception.objects import box_mesh
from sb3_cher.perception.views import view_pair


@pytest.fixture(scope="module")
def benchmark(benchmark_module):
    return benchmark_module("pose_estimation")


@pytest.fixture(scope="module")
def box():
    # No two faces alike and no rotational symmetry of a view: a turned box shows other faces.
    return box_mesh((1.0, 0.6, 0.3)).normalized()


def turned(degrees: float, count: int, seed: int) -> np.ndarray:
    return random_rotations_with_angle(np.full(count, np.deg2rad(degrees)), np.random.default_rng(seed))


def test_truth_pairs_are_view_pairs(box):
    satellite = random_satellite_mesh(np.random.default_rng(3)).normalized()
    for mesh, rotation in ((box, turned(90, 1, 0)[0]), (satellite, turned(7, 1, 1)[0])):
        a, b = view_pair(mesh, rotation, np.random.default_rng(11), noise_std=0.01)
        truth = view_pair_with_truth(mesh, rotation, np.random.default_rng(11), noise_std=0.01)
        np.testing.assert_array_equal(truth.cloud_a, a)
        np.testing.assert_array_equal(truth.cloud_b, b)
        # b is thinned from (or, with few returns, padded with repeats of) the returns kept as its surface.
        gaps = np.linalg.norm(b[:, None, :3] - truth.returns_b[None, :, :3], axis=2).min(axis=1)
        assert gaps.max() < 1e-9


def test_overlap_is_one_for_the_same_view_and_needs_the_true_translation(box):
    # Noise-free, not turned: both frames return the same points, so the true alignment puts every
    # point of a on b's surface; the same pair moved by 0.3 radii along the view leaves it.
    truth = view_pair_with_truth(box, np.eye(3), np.random.default_rng(5), noise_std=0.0)
    assert view_overlap(truth.cloud_a, truth.returns_b, np.eye(3), truth.translation) == 1.0
    normal = truth.returns_b[:, 3:].mean(axis=0)
    shifted = truth.translation + 0.3 * normal / np.linalg.norm(normal)
    assert view_overlap(truth.cloud_a, truth.returns_b, np.eye(3), shifted) < 0.5


def test_views_are_partial_a_quarter_turn_shows_other_faces(box):
    rng = np.random.default_rng(2)
    still, quarter = [], []
    for rotation in turned(90, 8, 4):
        truth = view_pair_with_truth(box, rotation, rng)
        quarter.append(view_overlap(truth.cloud_a, truth.returns_b, rotation, truth.translation))
        same = view_pair_with_truth(box, np.eye(3), rng)
        still.append(view_overlap(same.cloud_a, same.returns_b, np.eye(3), same.translation))
        # Each view is centred on its own visible part: the true translation is not zero.
        assert np.linalg.norm(truth.translation) > 0.01
    assert min(still) > 0.9
    assert max(quarter) < 1.0 and np.mean(quarter) < 0.75


def test_bins_hold_their_angles():
    rng = np.random.default_rng(0)
    for low, high in ((0.0, 10.0), (10.0, 45.0), (45.0, 180.0)):
        angles = np.rad2deg(rotation_angle(rotations_in_bin(low, high, 64, rng)))
        assert angles.shape == (64,)
        assert angles.min() >= low - 1e-6 and angles.max() < high + 1e-6
    with pytest.raises(ValueError, match="low_deg < high_deg"):
        rotations_in_bin(45.0, 10.0, 4, rng)
    with pytest.raises(ValueError, match="count"):
        rotations_in_bin(0.0, 10.0, 0, rng)


def test_rpm_net_crop_keeps_seventy_percent():
    rng = np.random.default_rng(1)
    cloud = np.concatenate([rng.normal(size=(2048, 3)), np.tile([0.0, 0.0, 1.0], (2048, 1))], axis=1)
    kept = [len(crop_half_space(cloud, 0.7, rng)) for _ in range(5)]
    assert all(abs(n - 0.7 * 2048) <= 1 for n in kept)
    # A crop is a half space: the kept points are those farthest along one direction, not a random subset.
    crop = crop_half_space(cloud, 0.7, np.random.default_rng(9))
    direction = np.random.default_rng(9).normal(size=3)
    heights = (cloud[:, :3] - cloud[:, :3].mean(axis=0)) @ direction
    assert heights[np.isin(cloud[:, 0], crop[:, 0])].min() >= np.percentile(heights, 30) - 1e-9
    with pytest.raises(ValueError, match="keep"):
        crop_half_space(cloud, 0.0, rng)


def test_rpm_net_pairs(box):
    rng = np.random.default_rng(3)
    for sampling, limit in (("axis_angle", 45.0), ("euler", 80.0)):
        a, b, rotation = rpm_net_pair(box, rng, RPMNetProtocol(rotation=sampling))
        assert a.shape == b.shape == (717, 6)
        assert np.rad2deg(rotation_angle(rotation[None]))[0] <= limit
    # Without the crop, resampling and noise, b is a rotated and translated copy of a.
    exact = RPMNetProtocol(surface_points=512, num_points=512, keep=1.0, noise_std=0.0)
    a, b, rotation = rpm_net_pair(box, np.random.default_rng(4), exact)
    centred_a = (a[:, :3] - a[:, :3].mean(axis=0)) @ rotation.T
    centred_b = b[:, :3] - b[:, :3].mean(axis=0)
    nearest = np.linalg.norm(centred_a[:, None] - centred_b[None], axis=2).min(axis=1)
    assert nearest.max() < 1e-9
    with pytest.raises(ValueError, match="rotation"):
        RPMNetProtocol(rotation="quaternion")
    with pytest.raises(ValueError, match="num_points"):
        RPMNetProtocol(num_points=2000)


def test_error_summary():
    stats = error_summary(np.array([1.0, 2.0, 3.0, 20.0]))
    assert stats["median_deg"] == 2.5 and stats["mean_deg"] == 6.5
    assert stats["within_5deg"] == 0.75 and stats["within_10deg"] == 0.75
    with pytest.raises(ValueError, match="no errors"):
        error_summary(np.array([]))
    with pytest.raises(ValueError, match="NaN"):
        error_summary(np.array([1.0, np.nan]))


def test_methods_run_on_partial_pairs_and_strata_hold_their_pairs(benchmark, box):
    maker = benchmark.PairMaker("partial", 0.01)
    rotations = turned(5, 3, 6)
    pairs, overlaps = maker.pairs([box] * 3, rotations, np.random.default_rng(8))
    assert np.all((overlaps > 0) & (overlaps <= 1))
    estimators = {"symmetric_icp": PoseEstimator(method="symmetric_icp")}
    stats, errors = benchmark.run_methods(estimators, pairs, rotations)
    assert stats["symmetric_icp"]["median_deg"] < 5.0  # a 5-deg turn of a box: ICP's easy case
    np.testing.assert_allclose(
        errors["symmetric_icp"],
        np.rad2deg(angular_distance(estimators["symmetric_icp"].relative_rotations(*zip(*pairs)), rotations)),
    )
    strata = benchmark.overlap_strata(np.array([0.1, 0.5, 0.55, 0.9]), {"m": np.array([1.0, 2.0, 3.0, 4.0])})
    assert [s["pairs"] for s in strata.values()] == [1, 2, 1]
    assert next(iter(strata.values()))["methods"]["m"]["median_deg"] == 1.0
    full = benchmark.PairMaker("full_surface", 0.01)
    assert np.isnan(full.pair(box, np.eye(3), np.random.default_rng(0))[1])
    with pytest.raises(ValueError, match="views"):
        benchmark.PairMaker("sideways", 0.01)


def test_goals_are_judged_from_the_numbers(benchmark):
    def row(median, within_5, within_10):
        return {"median_deg": median, "within_5deg": within_5, "within_10deg": within_10}

    results = {
        "magnitude": {
            "0-10 deg": {
                "network": row(2.0, 0.9, 1.0),
                "icp": row(2.5, 0.9, 1.0),
                "hybrid": row(0.5, 1.0, 1.0),
            },
            "10-45 deg": {
                "network": row(3.5, 0.5, 0.9),
                "icp": row(9.0, 0.4, 0.6),
                "hybrid": row(0.6, 0.97, 1.0),
            },
            "45-180 deg": {
                "network": row(4.0, 0.6, 0.92),
                "icp": row(150.0, 0.0, 0.0),
                "hybrid": row(0.9, 0.9, 0.95),
            },
        },
        "latency_ms": {
            "regimes": {
                "tracking regime (satellite)": {
                    "per_pair": {"hybrid": {"batch_1_cpu": 1.5, "batch_1_wall": 3.0}}
                },
            }
        },
        "classification": {"full_surface": {"accuracy_mean": 0.95}},
    }
    verdicts = {g["goal"]: g["met"] for g in benchmark.evaluate_goals(results)}
    assert verdicts["network alone: median <= 3 deg at 0-10 deg"] is True
    assert verdicts["network alone: median <= 3 deg at 10-45 deg"] is False
    assert verdicts["network alone: >= 90 % within 10 deg at 45-180 deg"] is True
    assert verdicts["network alone better than open3d ICP at 0-10 deg (lower median)"] is True
    assert verdicts["network + refinement (hybrid): median <= 1 deg in every bin"] is True
    assert verdicts["network + refinement (hybrid): >= 95 % within 5 deg in every bin"] is False
    latency = [g for g in verdicts if g.startswith("hybrid at batch 1")]
    assert [verdicts[g] for g in latency] == [True, None]  # the uniform regime was not measured
    assert [verdicts[g] for g in verdicts if g.startswith("classification")] == [True, None]


def test_latency_only_refuses_other_weights_and_old_reports(benchmark, tmp_path):
    weights, other = tmp_path / "a.pt", tmp_path / "b.pt"
    weights.write_bytes(b"weights a")
    other.write_bytes(b"weights b")
    report = tmp_path / "report.json"
    with pytest.raises(ValueError, match="run the full benchmark first"):
        benchmark.load_report_for_latency(report, weights)
    report.write_text('{"meta": {"weights": "old.pt (SHA-256 7176e195e54d8a84)"}}')
    with pytest.raises(ValueError, match="earlier version"):
        benchmark.load_report_for_latency(report, weights)
    sha = benchmark._sha256(weights)
    report.write_text(f'{{"meta": {{"views": "partial", "weights": "a.pt", "weights_sha256": "{sha}"}}}}')
    assert benchmark.load_report_for_latency(report, weights)["meta"]["views"] == "partial"
    with pytest.raises(ValueError, match="same --weights"):
        benchmark.load_report_for_latency(report, other)


def test_the_refinement_ceiling_script_prints_a_row_per_seed(tmp_path, capsys, benchmark_module):
    module = benchmark_module("pose_refinement_ceiling")
    output = tmp_path / "ceiling.md"
    module.main(["--seeds", "5", "6", "--pairs", "3", "--output", str(output)])
    rows = [line for line in output.read_text().splitlines() if line.startswith(("| 5 |", "| 6 |"))]
    assert len(rows) == 2 and all(row.count("%") == 4 for row in rows)
    for row in rows:  # share / median (mug's pairs within 5 deg of 1: bunny, mug, stone are the first three)
        assert row.strip("| ").split(" | ")[1] == "0"  # none refused as degenerate
        for cell in row.strip("| ").split(" | ")[2:]:
            share, rest = cell.split("% / ")
            median, mug = rest.split(" (")
            assert 0.0 <= float(share) <= 100.0 and 0.0 <= float(median) <= 180.0
            assert mug in ("0 of 1)", "1 of 1)")
    with pytest.raises(ValueError, match="--pairs"):
        module.main(["--pairs", "0"])


def test_the_ceiling_scripts_search_columns_bound_each_other(tmp_path, benchmark_module):
    """With ``--global-starts`` the nearest of the refined starts is at least as often within 5 deg as either
    choice among them (by the fit, or by fit and free space)."""
    module = benchmark_module("pose_refinement_ceiling")
    output = tmp_path / "ceiling.md"
    module.main(
        [
            "--seeds",
            "7",
            "--pairs",
            "4",
            "--bin",
            "45",
            "180",
            "--global-starts",
            "8",
            "--output",
            str(output),
        ]
    )
    header = next(line for line in output.read_text().splitlines() if line.startswith("| seed |"))
    assert header.rstrip(" |").endswith("best by fit and free space of 8 starts | any of 8 starts")
    row = next(line for line in output.read_text().splitlines() if line.startswith("| 7 |"))
    cells = row.strip("| ").split(" | ")
    share = {name: float(cells[i].split("%")[0]) for i, name in ((6, "fit"), (8, "free space"), (9, "any"))}
    assert share["any"] >= max(share["fit"], share["free space"])
