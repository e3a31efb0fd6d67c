"""Benchmark of the relative-rotation estimators (Module II, paper Sec. 6.3 / Fig. 5a).

Every method sees the same clouds: 128 points per frame, each frame with its own surface samples and
Gaussian point noise, on objects never seen in training (the test split of ``default_object_split``) for
the magnitude bins, and on the tracking targets (the cube and freshly drawn satellites) for the spin-speed
bins at ``dt = 0.05 s``. Reports median and 90th-percentile angular error (degrees), the classification
accuracy on held-out samples, and the latency per pair (batch 1 and batched).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --pairs-per-bin 100 \\
        --output benchmarks/results/pose_estimation.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from sb3_cher.perception import (
    PoseEstimator,
    angular_distance,
    cube_mesh,
    preprocess_scan,
    random_satellite_mesh,
    render_partial_view,
)
from sb3_cher.perception.objects import default_object_split
from sb3_cher.perception.rotations import random_rotations, random_rotations_with_angle, rotation_angle
from sb3_cher.perception.sampling import PairGenerator, RotationDistribution, sample_pair

MAGNITUDE_BINS_DEG = ((0.0, 10.0), (10.0, 45.0), (45.0, 180.0))
SPIN_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5)  # rad/s, the paper's tracking range
DT = 0.05  # s, the control step of the tracking task


def rotations_in_bin(low_deg: float, high_deg: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """Rotations with angle in ``[low, high)`` degrees: uniform over SO(3) restricted to the bin (rejection)
    for the widest bin, uniform angle about a uniform axis otherwise."""
    if high_deg >= 180.0:
        out = []
        while len(out) < count:
            candidates = random_rotations(4 * count, rng)
            keep = np.rad2deg(rotation_angle(candidates)) >= low_deg
            out.extend(candidates[keep])
        return np.array(out[:count])
    angles = np.deg2rad(rng.uniform(low_deg, high_deg, size=count))
    return random_rotations_with_angle(angles, rng)


def partial_view_pair(
    mesh, rotation: np.ndarray, rng: np.random.Generator, noise: float, sensor: np.ndarray, client: int
) -> tuple[np.ndarray, np.ndarray]:
    """Two ray-cast LiDAR views of ``mesh`` from a fixed sensor, the object turned by ``rotation`` in
    between; points get Gaussian noise, then open3d preprocessing (outliers, normals towards the sensor,
    farthest-point sampling to 128) as for a real scan. The hit normals are discarded."""
    base = random_rotations(1, rng)[0]
    clouds = []
    for pose in (base, rotation @ base):
        # Thin shapes (satellite panels seen edge-on) fill little of the ray disc: cast more rays until
        # there are enough returns to preprocess.
        rays = 2048
        hits = render_partial_view(mesh, pose, sensor, num_rays=rays, rng=rng, physics_client=client)[:, :3]
        while len(hits) < 512 and rays < 32768:
            rays *= 2
            hits = render_partial_view(mesh, pose, sensor, num_rays=rays, rng=rng, physics_client=client)[
                :, :3
            ]
        hits += rng.normal(scale=noise, size=hits.shape)
        clouds.append(preprocess_scan(hits, num_points=128, viewpoint=sensor))
    return clouds[0], clouds[1]


def error_stats(errors: np.ndarray) -> dict[str, float]:
    return {
        "median_deg": float(np.median(errors)),
        "p90_deg": float(np.percentile(errors, 90)),
        # Errors on large rotations are bimodal (right basin or a near-symmetric flip), so the share of
        # pairs solved says more than a median there.
        "within_5deg": float(np.mean(errors < 5.0)),
    }


def run_methods(estimators: dict[str, PoseEstimator], pairs: list, rotations: np.ndarray) -> dict[str, dict]:
    results = {}
    for name, estimator in estimators.items():
        start = time.perf_counter()
        estimates = estimator.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
        elapsed = time.perf_counter() - start
        errors = np.rad2deg(angular_distance(estimates, rotations))
        results[name] = {**error_stats(errors), "ms_per_pair": 1e3 * elapsed / len(pairs)}
    return results


def latency(estimator: PoseEstimator, pair: tuple[np.ndarray, np.ndarray], repeats: int) -> float:
    """Median wall time (ms) of one ``relative_rotation`` call, after a warm-up."""
    for _ in range(3):
        estimator.relative_rotation(*pair)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        estimator.relative_rotation(*pair)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def batched_latency(estimator: PoseEstimator, pairs: list, repeats: int = 3) -> float:
    """Best-of-``repeats`` wall time per pair (ms) of one batched call."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        estimator.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
        best = min(best, time.perf_counter() - start)
    return 1e3 * best / len(pairs)


def classification_accuracy(
    estimator: PoseEstimator, train_objects, sets: int, pairs: int, seed: int
) -> list[float]:
    """Accuracy of the class head on fresh samples of the training objects (held-out samples)."""
    model = estimator.model
    accuracies = []
    for k in range(sets):
        generator = PairGenerator(train_objects, RotationDistribution(), 128, 0.01, seed=seed + k)
        batch = generator.sample(pairs)
        with torch.inference_mode():
            _, logits, _ = model(torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b))
        accuracies.append(float((logits.argmax(1).numpy() == batch.class_id).mean()))
    return accuracies


def measure_latency(
    estimators: dict[str, PoseEstimator],
    network: PoseEstimator,
    meshes,
    noise: float,
    rng: np.random.Generator,
) -> dict[str, dict[str, float]]:
    """Per-pair latency (ms) of each method at batch 1 and batch 64, plus the bare model forward pass."""
    rotation = random_rotations_with_angle(np.array([np.deg2rad(5.0)]), rng)[0]
    pair = sample_pair(cube_mesh().normalized(), rotation, rng, 128, noise)
    batch = [sample_pair(meshes[i % len(meshes)], rotation, rng, 128, noise) for i in range(64)]
    latency_ms = {
        m: {
            "batch_1": latency(e, pair, 50 if m in ("network", "icp") else 10),
            "batch_64": batched_latency(e, batch),
        }
        for m, e in estimators.items()
    }
    with torch.inference_mode():
        model = network.model
        a = torch.as_tensor(pair[0][None], dtype=torch.float32)
        b = torch.as_tensor(pair[1][None], dtype=torch.float32)
        for _ in range(5):
            model(a, b)
        times = []
        for _ in range(100):
            start = time.perf_counter()
            model(a, b)
            times.append(time.perf_counter() - start)
    latency_ms["network (model forward only)"] = {
        "batch_1": 1e3 * float(np.median(times)),
        "batch_64": float("nan"),
    }
    latency_ms["load_average_1min"] = {"batch_1": os.getloadavg()[0], "batch_64": float("nan")}
    return latency_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped ones)")
    parser.add_argument("--pairs-per-bin", type=int, default=100)
    parser.add_argument("--noise", type=float, default=0.01, help="point noise std in object RMS radii")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument(
        "--methods", nargs="+", default=["network", "icp", "symmetric_icp", "fpfh_ransac", "hybrid"]
    )
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/pose_estimation.md"))
    parser.add_argument(
        "--latency-only",
        action="store_true",
        help="re-measure only the latency (e.g. when the machine is quieter) and update the existing report",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)

    network = PoseEstimator.pretrained(method="network", path=args.weights)
    estimators = {
        m: (
            network
            if m == "network"
            else PoseEstimator(method=m, model=network.model, class_names=network.class_names)
        )
        for m in args.methods
    }
    train_objects, test_objects = default_object_split()
    test_meshes = test_objects.meshes
    if args.latency_only:
        results = json.loads(args.output.with_suffix(".json").read_text())
        results["latency_ms"] = measure_latency(estimators, network, test_meshes, args.noise, rng)
        results["meta"]["latency_command"] = (
            "OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --latency-only "
            + datetime.now(timezone.utc).strftime("(%Y-%m-%d %H:%M UTC)")
        )
        print("latency", json.dumps(results["latency_ms"]))
        write_report(results, args.output)
        return
    results: dict = {"magnitude": {}, "spin": {}}

    # 1. Relative-rotation magnitude on unseen objects.
    for low, high in MAGNITUDE_BINS_DEG:
        rotations = rotations_in_bin(low, high, args.pairs_per_bin, rng)
        pairs = [
            sample_pair(test_meshes[i % len(test_meshes)], rotations[i], rng, 128, args.noise)
            for i in range(args.pairs_per_bin)
        ]
        key = f"{low:.0f}-{high:.0f} deg"
        results["magnitude"][key] = run_methods(estimators, pairs, rotations)
        print(
            key,
            json.dumps(
                {m: {k: round(v, 2) for k, v in r.items()} for m, r in results["magnitude"][key].items()}
            ),
        )

    # 2. Spin speeds of the tracking task (frame interval DT): the cube and unseen random satellites.
    for target in ("cube", "satellite"):
        for speed in SPIN_SPEEDS:
            angle = speed * DT
            rotations = random_rotations_with_angle(np.full(args.pairs_per_bin, angle), rng)
            meshes = (
                [cube_mesh().normalized()] * args.pairs_per_bin
                if target == "cube"
                else [random_satellite_mesh(rng).normalized() for _ in range(args.pairs_per_bin)]
            )
            pairs = [
                sample_pair(meshes[i], rotations[i], rng, 128, args.noise) for i in range(args.pairs_per_bin)
            ]
            key = f"{target} {speed:.1f} rad/s ({np.rad2deg(angle):.2f} deg/frame)"
            results["spin"][key] = run_methods(estimators, pairs, rotations)
            print(key, json.dumps({m: round(r["median_deg"], 2) for m, r in results["spin"][key].items()}))

    # 3. Partial, self-occluded views ray-cast from a fixed sensor 4 object radii away.
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    sensor = np.array([4.0, 0.0, 0.0])
    results["partial"] = {}
    partial_cases = [
        ("unseen objects, 0-10 deg", None, (0.0, 10.0)),
        ("unseen objects, 10-45 deg", None, (10.0, 45.0)),
    ]
    partial_cases += [(f"satellite {w:.1f} rad/s", w, None) for w in (0.5, 2.5)]
    for key, speed, bin_deg in partial_cases:
        count = max(10, args.pairs_per_bin // 2)
        if speed is None:
            rotations = rotations_in_bin(*bin_deg, count, rng)
            meshes = [test_meshes[i % len(test_meshes)] for i in range(count)]
        else:
            rotations = random_rotations_with_angle(np.full(count, speed * DT), rng)
            meshes = [random_satellite_mesh(rng).normalized() for _ in range(count)]
        pairs = [
            partial_view_pair(meshes[i], rotations[i], rng, args.noise, sensor, client) for i in range(count)
        ]
        results["partial"][key] = run_methods(estimators, pairs, rotations)
        print(
            "partial",
            key,
            json.dumps({m: round(r["median_deg"], 2) for m, r in results["partial"][key].items()}),
        )
    pb.disconnect(client)

    # 4. Latency per pair on this CPU (one torch thread).
    results["latency_ms"] = measure_latency(estimators, network, test_meshes, args.noise, rng)
    print("latency", json.dumps(results["latency_ms"]))

    # 5. Classification head on P_c, held-out samples of the training objects.
    accuracies = classification_accuracy(network, train_objects, sets=5, pairs=256, seed=args.seed + 1)
    results["classification"] = {
        "accuracy_mean": float(np.mean(accuracies)),
        "accuracy_std": float(np.std(accuracies)),
        "sets": 5,
        "pairs_per_set": 256,
        "num_classes": train_objects.num_classes,
    }
    print("classification", json.dumps(results["classification"]))

    results["meta"] = {
        "command": "OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py "
        + f"--pairs-per-bin {args.pairs_per_bin} --noise {args.noise} --seed {args.seed}",
        "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other jobs, "
        f"torch {torch.__version__}, 1 torch thread",
        "load_average_1min_at_end": os.getloadavg()[0],
        "noise_std": args.noise,
        "points_per_frame": 128,
        "test_objects": test_objects.class_names,
    }
    write_report(results, args.output)


def _cell(stats: dict) -> str:
    return f"{stats['median_deg']:.2f} / {stats['p90_deg']:.2f} ({100 * stats['within_5deg']:.0f} %)"


def write_report(results: dict, output: Path) -> None:
    output.parent.mkdir(parents=True, exist_ok=True)
    output.with_suffix(".json").write_text(json.dumps(results, indent=1))
    meta = results["meta"]
    methods = list(next(iter(results["magnitude"].values())))
    lines = [
        "# Relative-rotation estimation benchmark",
        "",
        f"Command: `{meta['command']}`  ",
        f"Date (UTC): {meta['date_utc']}; machine: {meta['machine']} "
        f"(1-min load average at the end: {meta['load_average_1min_at_end']:.1f}).",
        "",
        f"Clouds: {meta['points_per_frame']} points per frame, each frame its own surface samples, "
        f"Gaussian point noise {meta['noise_std']} (object RMS radius = 1). Angular error = geodesic angle "
        "between estimate and truth, degrees: median / 90th percentile (share of pairs within 5 deg). "
        "Every method sees the same clouds.",
        "",
        "## By relative-rotation magnitude (objects never seen in training)",
        "",
        "| bin | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for key, row in results["magnitude"].items():
        lines.append(f"| {key} | " + " | ".join(_cell(row[m]) for m in methods) + " |")
    lines += [
        "",
        "## By spin speed, frame interval dt = 0.05 s (the tracking task)",
        "",
        "Cube: the paper's target (24 symmetries; per-frame rotations here stay far below 45 deg). "
        "Satellite: a freshly drawn procedural satellite per pair (proportions never seen in training).",
        "",
        "| target, speed | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for key, row in results["spin"].items():
        lines.append(f"| {key} | " + " | ".join(_cell(row[m]) for m in methods) + " |")
    lines += [
        "",
        "## Partial LiDAR-like views (ray-cast, self-occluded)",
        "",
        "Sensor fixed 4 object radii away, 2048 rays per frame (doubled until at least 512 hit; PyBullet "
        "`rayTestBatch`), point noise as "
        "above, then open3d preprocessing (outlier removal, normals estimated and oriented to the sensor, "
        "farthest-point sampling to 128). The network was trained on full-surface samples only.",
        "",
        "| case | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for key, row in results["partial"].items():
        lines.append(f"| {key} | " + " | ".join(_cell(row[m]) for m in methods) + " |")
    lines += [
        "",
        "## Latency per pair (ms, this CPU, 1 thread)",
        "",
        "| method | batch 1 | batch 64 |",
        "|---|---|---|",
    ]
    for name, row in results["latency_ms"].items():
        if name == "load_average_1min":
            continue
        batch = "n/a" if np.isnan(row["batch_64"]) else f"{row['batch_64']:.2f}"
        lines.append(f"| {name} | {row['batch_1']:.2f} | {batch} |")
    load = results["latency_ms"].get("load_average_1min", {}).get("batch_1")
    if load is not None:
        lines.append("")
        lines.append(
            f"1-min load average when the latency was measured: {load:.1f} on 2 cores "
            "(other jobs were running; the timings include their contention)."
        )
    if "latency_command" in results["meta"]:
        lines.append(f"Latency re-measured with `{results['meta']['latency_command']}`.")
    cls = results["classification"]
    lines += [
        "",
        "## Classification head on P_c",
        "",
        f"Accuracy on held-out samples of the {cls['num_classes']} training objects: "
        f"{100 * cls['accuracy_mean']:.2f} +- {100 * cls['accuracy_std']:.2f} % "
        f"(mean +- std over {cls['sets']} sets of {cls['pairs_per_set']} pairs; paper: 93.34 +- 5.3 %).",
        "",
        f"Unseen test objects: {', '.join(meta['test_objects'])}.",
        "",
    ]
    output.write_text("\n".join(lines))
    print(f"wrote {output} and {output.with_suffix('.json')}")


if __name__ == "__main__":
    main()
