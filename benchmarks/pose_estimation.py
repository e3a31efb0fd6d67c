"""Benchmark of the relative-rotation estimators (Module II, paper Sec. 6.3 / Fig. 5a).

Every method sees the same clouds: 128 points per frame, each frame with its own surface samples and
Gaussian point noise, on objects never seen in training (the test split of ``default_object_split``) for
the magnitude bins, and on the tracking targets (the cube and freshly drawn satellites) for the spin-speed
bins at ``dt = 0.05 s``. Reports median and 90th-percentile angular error (degrees), the classification
accuracy on held-out samples, and the latency per pair (batch 1 and batched, wall and CPU time) in the
tracking regime and for uniform random rotations, with the old paths (``hybrid_reference``: the nn.Module
forward and one float64 symmetric-ICP call per pair and candidate; the fast hybrid in the network-first
order; the network's nn.Module path) timed round-robin with the new ones in the same run.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --pairs-per-bin 100 --noise 0.01 --seed 123
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shlex
import sys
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
from sb3_cher.perception.estimator import CASCADE_FITNESS, pretrained_weights_path
from sb3_cher.perception.objects import default_object_split
from sb3_cher.perception.rotations import random_rotations, random_rotations_with_angle, rotation_angle
from sb3_cher.perception.sampling import PairGenerator, RotationDistribution, sample_pair

MAGNITUDE_BINS_DEG = ((0.0, 10.0), (10.0, 45.0), (45.0, 180.0))
SPIN_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5)  # rad/s, the paper's tracking range
DT = 0.05  # s, the control step of the tracking task
NETWORK_FIRST = "hybrid (network first)"  # the fast hybrid with its identity-first cascade turned off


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


class _TimedCall:
    """One latency sample: wall time and this thread's CPU time (ms). On a shared machine the wall time
    includes waiting for the other jobs; the CPU time is what the call itself costs."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __call__(self, fn, *args) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        fn(*args)
        self.cpu.append(1e3 * (time.thread_time() - cpu))
        self.wall.append(1e3 * (time.perf_counter() - wall))


class ModulePathNetwork:
    """The network on its original path (the ``nn.Module`` forward, not the inference twin), for the
    old-versus-new latency comparison."""

    def __init__(self, estimator: PoseEstimator) -> None:
        self.estimator = estimator

    def relative_rotation(self, cloud_a: np.ndarray, cloud_b: np.ndarray) -> np.ndarray:
        return self.estimator._network([self.estimator._prepare(cloud_a, cloud_b)], reference=True)[0]

    def relative_rotations(self, clouds_a, clouds_b) -> np.ndarray:
        pairs = [self.estimator._prepare(a, b) for a, b in zip(clouds_a, clouds_b)]
        return self.estimator._network(pairs, reference=True)


def interleaved_latency(
    estimators: dict, pairs: list, repeats: int, batch_repeats: int
) -> dict[str, dict[str, float]]:
    """Latency per pair (ms) of every estimator at batch 1 and batch ``len(pairs)``, round-robin: each
    round times every estimator once, so the old and new paths see the same machine load. Batch-1 round
    ``r`` uses ``pairs[r % len(pairs)]`` (the cascade's cost depends on the pair: median and mean are
    both reported). Medians of wall and CPU time; FPFH + RANSAC (tens of ms) gets a quarter of the
    rounds."""
    single = {name: _TimedCall() for name in estimators}
    batched = {name: _TimedCall() for name in estimators}
    clouds_a, clouds_b = [a for a, _ in pairs], [b for _, b in pairs]
    for estimator in estimators.values():  # warm-up
        estimator.relative_rotation(*pairs[0])
        estimator.relative_rotations(clouds_a[:4], clouds_b[:4])
    for round_ in range(repeats):
        for name, estimator in estimators.items():
            if name == "fpfh_ransac" and round_ % 4:
                continue
            single[name](estimator.relative_rotation, *pairs[round_ % len(pairs)])
    for round_ in range(batch_repeats):
        for name, estimator in estimators.items():
            if name == "fpfh_ransac" and round_:
                continue
            batched[name](estimator.relative_rotations, clouds_a, clouds_b)
    n = len(pairs)
    return {
        name: {
            "batch_1_wall": float(np.median(single[name].wall)),
            "batch_1_cpu": float(np.median(single[name].cpu)),
            "batch_1_cpu_mean": float(np.mean(single[name].cpu)),
            "batched_wall": float(np.median(batched[name].wall)) / n,
            "batched_cpu": float(np.median(batched[name].cpu)) / n,
            "batch_size": n,
        }
        for name in estimators
    }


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


def latency_regimes(meshes, noise: float, rng: np.random.Generator, count: int = 64) -> dict[str, list]:
    """The pairs the latency is measured on: the tracking regime (a freshly drawn satellite per pair,
    half at 1.0 and half at 2.5 rad/s, i.e. 2.9 and 7.2 deg per frame) and uniform random rotations on
    the unseen test objects."""
    angles = np.repeat(np.array([1.0, 2.5]) * DT, count // 2)
    tracking = [
        sample_pair(random_satellite_mesh(rng).normalized(), rotation, rng, 128, noise)
        for rotation in random_rotations_with_angle(angles, rng)
    ]
    uniform = [
        sample_pair(meshes[i % len(meshes)], rotation, rng, 128, noise)
        for i, rotation in enumerate(random_rotations(count, rng))
    ]
    return {
        "tracking regime (satellite, 1.0 and 2.5 rad/s)": tracking,
        "uniform random rotations (unseen objects)": uniform,
    }


def cascade_acceptance(estimator: PoseEstimator, pairs: list) -> float | None:
    """Share of ``pairs`` the hybrid's identity-first cascade accepts without the network."""
    if estimator.method != "hybrid" or estimator.cascade_fitness is None:
        return None
    calls = []
    network = estimator._network

    def counting(subset, *args, **kwargs):
        calls.append(len(subset))
        return network(subset, *args, **kwargs)

    estimator._network = counting
    try:
        estimator.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
    finally:
        del estimator._network
    return 1.0 - sum(calls) / len(pairs)


def measure_latency(
    estimators: dict[str, PoseEstimator],
    network: PoseEstimator,
    meshes,
    noise: float,
    rng: np.random.Generator,
    repeats: int = 64,
    batch_repeats: int = 5,
) -> dict:
    """Per-pair latency (ms) of each method at batch 1 and batch 64 in two regimes
    (:func:`latency_regimes`), the old paths interleaved with the new (``hybrid_reference``, the fast
    hybrid in the network-first order, the network's ``nn.Module`` path), with the 1-min load average
    before and after each regime; plus the bare model forward passes."""
    timed = dict(estimators)
    if "hybrid" in timed and NETWORK_FIRST not in timed:
        timed[NETWORK_FIRST] = PoseEstimator(
            method="hybrid", model=network.model, class_names=network.class_names, cascade_fitness=None
        )
    if "network" in timed:
        timed["network (nn.Module path)"] = ModulePathNetwork(network)
    regimes = {}
    for name, pairs in latency_regimes(meshes, noise, rng).items():
        load_before = os.getloadavg()[0]
        per_pair = interleaved_latency(timed, pairs, repeats, batch_repeats)
        ratios = {}
        for old, new in (
            ("hybrid_reference", "hybrid"),
            (NETWORK_FIRST, "hybrid"),
            ("network (nn.Module path)", "network"),
        ):
            if old in per_pair and new in per_pair:
                ratios[f"{old} / {new}"] = {
                    key: per_pair[old][key] / per_pair[new][key]
                    for key in (
                        "batch_1_wall",
                        "batch_1_cpu",
                        "batch_1_cpu_mean",
                        "batched_wall",
                        "batched_cpu",
                    )
                }
        regimes[name] = {
            "per_pair": per_pair,
            "ratios_old_over_new": ratios,
            "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
            "cascade_accepted": cascade_acceptance(estimators["hybrid"], pairs)
            if "hybrid" in estimators
            else None,
            "pairs": len(pairs),
        }
        print("latency", name, json.dumps({k: round(v["batch_1_cpu"], 2) for k, v in per_pair.items()}))
    pair = next(iter(latency_regimes(meshes, noise, rng, count=2).values()))[0]
    a = torch.as_tensor(network._prepare(*pair)[0][None], dtype=torch.float32)
    b = torch.as_tensor(network._prepare(*pair)[1][None], dtype=torch.float32)
    forward = {"twin": _TimedCall(), "module": _TimedCall()}
    with torch.inference_mode():
        for _ in range(5):
            network.model(a, b)
            network._inference(a, b)
        for _ in range(100):
            forward["twin"](network._inference, a, b)
            forward["module"](network.model, a, b)
    forward_only = {
        label: {
            "batch_1_wall": float(np.median(forward[key].wall)),
            "batch_1_cpu": float(np.median(forward[key].cpu)),
        }
        for key, label in (("twin", "inference twin"), ("module", "nn.Module"))
    }
    return {
        "regimes": regimes,
        "network_forward_only": forward_only,
        "repeats": {"batch_1": repeats, "batched": batch_repeats},
    }


def _shown_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def invocation() -> str:
    """The command line this run was started with (what reproduces the report)."""
    return "OMP_NUM_THREADS=1 python " + " ".join(shlex.quote(arg) for arg in sys.argv)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped ones)")
    parser.add_argument("--pairs-per-bin", type=int, default=100)
    parser.add_argument("--noise", type=float, default=0.01, help="point noise std in object RMS radii")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument(
        "--methods",
        nargs="+",
        default=[
            "network",
            "icp",
            "symmetric_icp",
            "fpfh_ransac",
            "hybrid",
            NETWORK_FIRST,
            "hybrid_reference",
        ],
        help=f"PoseEstimator methods, and {NETWORK_FIRST!r}: the fast hybrid with the cascade off",
    )
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/pose_estimation.md"))
    parser.add_argument(
        "--latency-only",
        action="store_true",
        help="re-measure only the latency (e.g. when the machine is quieter) and update the existing report",
    )
    parser.add_argument("--latency-repeats", type=int, default=64, help="batch-1 rounds per latency regime")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)

    weights = args.weights or pretrained_weights_path()
    network = PoseEstimator.pretrained(method="network", path=weights)
    estimators = {
        m: (
            network
            if m == "network"
            else PoseEstimator(
                method="hybrid" if m == NETWORK_FIRST else m,
                model=network.model,
                class_names=network.class_names,
                cascade_fitness=None if m == NETWORK_FIRST else CASCADE_FITNESS,
            )
        )
        for m in args.methods
    }
    train_objects, test_objects = default_object_split()
    test_meshes = test_objects.meshes
    if args.latency_only:
        results = json.loads(args.output.with_suffix(".json").read_text())
        results["latency_ms"] = measure_latency(
            estimators, network, test_meshes, args.noise, rng, repeats=args.latency_repeats
        )
        results["meta"]["latency_command"] = invocation()
        results["meta"]["latency_date_utc"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M")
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
        if "hybrid" in estimators:
            # How often the cascade accepts the refined identity (a wrong local minimum if it fits well).
            results.setdefault("cascade_accepted", {})[key] = cascade_acceptance(estimators["hybrid"], pairs)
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
    results["latency_ms"] = measure_latency(
        estimators, network, test_meshes, args.noise, rng, repeats=args.latency_repeats
    )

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
        "command": invocation(),
        "weights": f"{_shown_path(weights)} (SHA-256 {_sha256(weights)[:16]})",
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


def latency_lines(latency: dict) -> list[str]:
    """The latency section of the report."""

    def ms(value: float) -> str:
        return "n/a" if np.isnan(value) else f"{value:.2f}"

    lines = [
        "",
        "## Latency per pair (ms, this CPU, 1 torch thread)",
        "",
        "Old and new paths timed round-robin in the same run (each round calls every method once), so "
        "they share the machine's load. Wall = elapsed time (includes waiting for the other jobs on "
        "this shared machine); CPU = this thread's CPU time (what the call itself costs). Batch 1: "
        f"median (and mean) over {latency['repeats']['batch_1']} rounds, round r on pair r of the regime; "
        f"batched: median over {latency['repeats']['batched']} rounds of the whole regime "
        "(FPFH + RANSAC: a quarter of the batch-1 rounds, one batched round). `hybrid` is the "
        "identity-first cascade, `hybrid (network first)` the same fast path in the old order, "
        "`hybrid_reference` the original path.",
    ]
    for regime, data in latency["regimes"].items():
        per_pair = data["per_pair"]
        batch = data["pairs"]
        columns = (
            f"| batch 1 wall | batch 1 CPU | batch 1 CPU (mean) | batch {batch} wall | batch {batch} CPU |"
        )
        lines += [
            "",
            f"### {regime}",
            "",
            f"| method {columns}",
            "|---|---|---|---|---|---|",
        ]
        for name, row in per_pair.items():
            lines.append(
                f"| {name} | {ms(row['batch_1_wall'])} | {ms(row['batch_1_cpu'])} | "
                f"{ms(row['batch_1_cpu_mean'])} | {ms(row['batched_wall'])} | {ms(row['batched_cpu'])} |"
            )
        if data["ratios_old_over_new"]:
            lines += ["", "Speed-up of the new path (old / new, same run):", ""]
            lines += [f"| ratio {columns}"]
            lines += ["|---|---|---|---|---|---|"]
            for name, row in data["ratios_old_over_new"].items():
                lines.append(
                    f"| {name} | {row['batch_1_wall']:.2f} | {row['batch_1_cpu']:.2f} | "
                    f"{row['batch_1_cpu_mean']:.2f} | {row['batched_wall']:.2f} | {row['batched_cpu']:.2f} |"
                )
        load = data["load_average_1min"]
        accepted = data.get("cascade_accepted")
        lines += [""]
        if accepted is not None:
            lines.append(
                f"The hybrid's cascade accepted {100 * accepted:.0f} % of these pairs without the network.  "
            )
        lines.append(
            f"1-min load average: {load['before']:.1f} before and {load['after']:.1f} after, "
            f"on {os.cpu_count()} cores."
        )
    forward = latency["network_forward_only"]
    lines += [
        "",
        "Network forward pass alone, batch 1 (CPU ms): "
        + ", ".join(f"{label} {row['batch_1_cpu']:.2f}" for label, row in forward.items())
        + ".",
    ]
    return lines


def _method_table(first_column: str, rows: dict[str, dict], methods: list[str]) -> list[str]:
    """Markdown table: one row per case, one :func:`_cell` per method."""
    header = ["| " + first_column + " | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    return header + [
        f"| {key} | " + " | ".join(_cell(row[m]) for m in methods) + " |" for key, row in rows.items()
    ]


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
        f"(1-min load average at the end: {meta['load_average_1min_at_end']:.1f}).  ",
        f"Weights: {meta.get('weights', 'the shipped ones')}.",
        "",
        f"Clouds: {meta['points_per_frame']} points per frame, each frame its own surface samples, "
        f"Gaussian point noise {meta['noise_std']} (object RMS radius = 1). Angular error = geodesic angle "
        "between estimate and truth, degrees: median / 90th percentile (share of pairs within 5 deg). "
        "Every method sees the same clouds.",
        "",
        "## By relative-rotation magnitude (objects never seen in training)",
        "",
        *_method_table("bin", results["magnitude"], methods),
    ]
    lines += [
        "",
        "## By spin speed, frame interval dt = 0.05 s (the tracking task)",
        "",
        "Cube: the paper's target (24 symmetries; per-frame rotations here stay far below 45 deg). "
        "Satellite: a freshly drawn procedural satellite per pair (proportions never seen in training).",
        "",
        *_method_table("target, speed", results["spin"], methods),
    ]
    lines += [
        "",
        "## Partial LiDAR-like views (ray-cast, self-occluded)",
        "",
        "Sensor fixed 4 object radii away, 2048 rays per frame (doubled until at least 512 hit; PyBullet "
        "`rayTestBatch`), point noise as "
        "above, then open3d preprocessing (outlier removal, normals estimated and oriented to the sensor, "
        "farthest-point sampling to 128). The network was trained on full-surface samples only.",
        "",
        *_method_table("case", results["partial"], methods),
    ]
    if results.get("cascade_accepted"):
        lines += [
            "",
            "Share of pairs the hybrid's identity-first cascade accepted without the network: "
            + ", ".join(
                f"{key} {100 * share:.0f} %"
                for key, share in results["cascade_accepted"].items()
                if share is not None
            )
            + ".",
        ]
    lines += latency_lines(results["latency_ms"])
    if "latency_command" in results["meta"]:
        when = results["meta"].get("latency_date_utc")
        lines.append(
            f"Latency re-measured with `{results['meta']['latency_command']}`"
            + (f" ({when} UTC)." if when else ".")
        )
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
