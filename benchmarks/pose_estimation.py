"""Benchmark of the relative-rotation estimators (Module II, paper Sec. 6.3 / Fig. 5a).

Every method sees the same clouds, 128 points per frame. ``--views partial`` (the default): each pair is
two LiDAR-like views of one object from one fixed sensor, the object turned by the relative rotation
between them (:func:`sb3_cher.perception.views.view_pair`: self-occluded, normals estimated towards the
sensor, range noise ``--noise``); each view is centred on the centroid of its *visible* part, as a real
scan would be, so the methods must cope with ``b ~ R a + t``. ``--views full_surface``: the paper's
idealised setting, every frame its own samples of the whole surface with Gaussian point noise.

Sections: (1) rotation magnitude bins 0-10 / 10-45 / 45-180 deg on objects never seen in training (the
test split of ``default_object_split``), with the views' overlap under the true alignment and, for the
widest bin, the errors by overlap; (2) the tracking regime: the cube and freshly drawn satellites at
0.5-3.0 rad/s, ``dt = 0.05 s``; (3) RPM-Net's partial, noisy protocol on the unseen objects
(:mod:`sb3_cher.perception.benchmark_pairs`), next to published ModelNet40 results; (4) the class head's
accuracy on held-out samples of the training objects, full-surface and partial; (5) the latency per pair
at batch 1 and batched with one torch thread (set here), the old paths (``hybrid_reference``, the fast
hybrid network-first, the network's ``nn.Module`` path) timed round-robin with the new ones; (6) the goals
met or not. Statistics per case: median, 90th percentile, mean, share within 5 and 10 deg.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --pairs-per-bin 100 --noise 0.01 --seed 123
    OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --views full_surface \\
        --weights sb3_cher/pretrained/pose_estimator_full_surface.pt --output OUT.md
    OMP_NUM_THREADS=1 python benchmarks/pose_estimation.py --latency-only   # re-time, update the report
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
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from sb3_cher.common.so3 import random_rotations, random_rotations_with_angle
from sb3_cher.perception import (
    PoseEstimator,
    angular_distance,
    cube_mesh,
    random_satellite_mesh,
)
from sb3_cher.perception.benchmark_pairs import (
    RPMNetProtocol,
    error_summary,
    rotations_in_bin,
    rpm_net_pair,
    view_overlap,
    view_pair_with_truth,
)
from sb3_cher.perception.estimator import CASCADE_FITNESS, load_weights, pretrained_weights_path
from sb3_cher.perception.objects import Mesh, default_object_split
from sb3_cher.perception.sampling import PairGenerator, RotationDistribution, sample_pair
from sb3_cher.perception.views import ViewConfig, ViewPairGenerator

VIEWS = ("partial", "full_surface")
MAGNITUDE_BINS_DEG = ((0.0, 10.0), (10.0, 45.0), (45.0, 180.0))
SPIN_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)  # rad/s: the paper's tracking range and 3.0 beyond it
DT = 0.05  # s, the control step of the tracking task
POINTS_PER_FRAME = 128
NETWORK_FIRST = "hybrid (network first)"  # the fast hybrid with its identity-first cascade turned off
GLOBAL_STARTS = 64
#: The hybrid with its global search (``PoseEstimator(global_starts=64)``): fit and free space over 64 starts.
GLOBAL_SEARCH = f"hybrid ({GLOBAL_STARTS} global starts)"
DEFAULT_METHODS = (
    "network",
    "hybrid",
    GLOBAL_SEARCH,
    NETWORK_FIRST,
    "icp",
    "symmetric_icp",
    "fpfh_ransac",
    "hybrid_reference",
)
#: Strata of the 45-180 deg bin by the views' overlap under the true alignment: [low, high).
OVERLAP_STRATA = ((0.0, 0.3), (0.3, 0.6), (0.6, 1.01))
#: Settings of :func:`~sb3_cher.perception.benchmark_pairs.view_overlap`.
OVERLAP_THRESHOLD = 0.05  # RMS radii off b's surface
OVERLAP_REACH = 1.5  # return spacings
OVERLAP_MIN_COSINE = 0.5  # normals within 60 deg
#: Classification: chunks of held-out pairs (mean +- std over chunks), as the paper reports a spread.
CLASSIFICATION_CHUNKS, CLASSIFICATION_PAIRS = 5, 256
#: Mean isotropic rotation error on partial, noisy ModelNet40 in RPM-Net's protocol (unseen categories
#: not implied; ModelNet40 is not available offline here, so these are a different data set).
PUBLISHED_ANCHORS = (
    {
        "method": "DCP-v2",
        "mean_deg": 12.6,
        "ms_per_pair": None,
        "source": "Wang & Solomon, Deep Closest Point, ICCV 2019; as evaluated in RPM-Net's table",
    },
    {
        "method": "RPM-Net",
        "mean_deg": 1.71,
        "ms_per_pair": 58.0,
        "source": "Yew & Lee, RPM-Net: Robust Point Matching using Learned Features, CVPR 2020, its tables",
    },
    {
        "method": "cascading feature extraction",
        "mean_deg": 1.23,
        "ms_per_pair": 17.0,
        "source": "cascading feature extraction for fast registration, BMVC 2021, as reported in that paper",
    },
)


# ---------------------------------------------------------------------------------------------- pairs
class PairMaker:
    """Builds the benchmark's pairs in one of :data:`VIEWS`, with the views' overlap when partial.

    :param views: ``"partial"`` or ``"full_surface"``.
    :param noise: range noise (partial) or point noise (full surface), RMS radii.
    :param view_config: the sensor of the partial views.
    :param points_per_frame: points per view (the benchmark's :data:`POINTS_PER_FRAME`; other values are for
        diagnostics such as ``benchmarks/pose_refinement_ceiling.py --points``).
    """

    def __init__(
        self,
        views: str,
        noise: float,
        view_config: ViewConfig | None = None,
        points_per_frame: int = POINTS_PER_FRAME,
    ) -> None:
        if views not in VIEWS:
            raise ValueError(f"views must be one of {VIEWS}, got {views!r}")
        if not noise >= 0:
            raise ValueError(f"noise must be non-negative, got {noise}")
        self.views = views
        self.noise = float(noise)
        self.view_config = view_config or ViewConfig()
        self.points_per_frame = int(points_per_frame)
        self.redrawn = 0  # partial views redrawn because 8 sensor directions gave too few returns
        #: The last partial pair's ground truth (:class:`~sb3_cher.perception.benchmark_pairs.ViewPairTruth`:
        #: its true translation too), for diagnostics such as ``benchmarks/pose_refinement_ceiling.py``.
        self.last_truth = None

    def pair(self, mesh: Mesh, rotation: np.ndarray, rng: np.random.Generator) -> tuple:
        """``((cloud_a, cloud_b), overlap)``; the overlap is ``nan`` for full-surface pairs (whose
        frames sample the same whole surface)."""
        if self.views == "full_surface":
            return sample_pair(mesh, rotation, rng, self.points_per_frame, self.noise), float("nan")
        for attempt in range(3):
            try:
                truth = view_pair_with_truth(
                    mesh, rotation, rng, self.points_per_frame, self.noise, self.view_config
                )
                break
            except ValueError:
                self.redrawn += 1
                if attempt == 2:
                    raise
        self.last_truth = truth
        overlap = view_overlap(
            truth.cloud_a,
            truth.returns_b,
            rotation,
            truth.translation,
            OVERLAP_THRESHOLD,
            OVERLAP_REACH,
            OVERLAP_MIN_COSINE,
        )
        return (truth.cloud_a, truth.cloud_b), overlap

    def pairs(
        self, meshes: Sequence[Mesh], rotations: np.ndarray, rng: np.random.Generator
    ) -> tuple[list, np.ndarray]:
        """Pairs of ``meshes[i]`` turned by ``rotations[i]`` and their overlaps ``(len,)``."""
        made = [self.pair(mesh, rotation, rng) for mesh, rotation in zip(meshes, rotations)]
        return [pair for pair, _ in made], np.array([overlap for _, overlap in made])


# ---------------------------------------------------------------------------------------------- accuracy
def run_methods(
    estimators: dict[str, PoseEstimator], pairs: list, rotations: np.ndarray
) -> tuple[dict[str, dict], dict[str, np.ndarray]]:
    """Every estimator on the same pairs, batched: ``(statistics and batched ms per pair per method,
    per-pair errors in degrees per method)``."""
    results, errors = {}, {}
    for name, estimator in estimators.items():
        start = time.perf_counter()
        estimates = estimator.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
        elapsed = time.perf_counter() - start
        errors[name] = np.rad2deg(angular_distance(estimates, rotations))
        results[name] = {**error_summary(errors[name]), "ms_per_pair": 1e3 * elapsed / len(pairs)}
    return results, errors


def overlap_strata(overlaps: np.ndarray, errors: dict[str, np.ndarray]) -> dict[str, dict]:
    """Statistics of every method in each :data:`OVERLAP_STRATA` stratum (``None`` for an empty one)."""
    strata = {}
    for low, high in OVERLAP_STRATA:
        members = (overlaps >= low) & (overlaps < high)
        label = f"overlap < {high:.1f}" if low == 0 else f"overlap >= {low:.1f}"
        if 0 < low and high <= 1.0:
            label = f"{low:.1f} <= overlap < {high:.1f}"
        strata[label] = {
            "pairs": int(members.sum()),
            "mean_overlap": float(overlaps[members].mean()) if members.any() else None,
            "methods": {m: error_summary(e[members]) if members.any() else None for m, e in errors.items()},
        }
    return strata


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


def warm_up(estimators: dict[str, PoseEstimator], views: str, noise: float, mesh: Mesh, seed: int) -> None:
    """Call every estimator once on a few pairs before anything is timed: the first calls compile the
    numba kernels and import open3d (seconds), which would otherwise count as the first bin's ms/pair.
    The pairs come from their own generator, so the benchmark's pairs do not depend on this."""
    rng = np.random.default_rng([seed, 1])
    maker = PairMaker(views, noise)
    pairs, _ = maker.pairs([mesh] * 2, rotations_in_bin(0.0, 10.0, 2, rng), rng)
    for estimator in estimators.values():
        estimator.relative_rotations([a for a, _ in pairs], [b for _, b in pairs])
        estimator.relative_rotation(*pairs[0])


def magnitude_section(
    estimators: dict[str, PoseEstimator],
    maker: PairMaker,
    meshes: Sequence[Mesh],
    count: int,
    rng: np.random.Generator,
) -> dict:
    """Section 1: the magnitude bins on the unseen objects (cycled), with overlaps and strata."""
    section: dict = {"magnitude": {}, "overlap": {}, "cascade_accepted": {}}
    for low, high in MAGNITUDE_BINS_DEG:
        rotations = rotations_in_bin(low, high, count, rng)
        pairs, overlaps = maker.pairs([meshes[i % len(meshes)] for i in range(count)], rotations, rng)
        key = f"{low:.0f}-{high:.0f} deg"
        section["magnitude"][key], errors = run_methods(estimators, pairs, rotations)
        if "hybrid" in estimators:
            # How often the cascade accepts the refined identity (a wrong local minimum if it fits well).
            section["cascade_accepted"][key] = cascade_acceptance(estimators["hybrid"], pairs)
        if maker.views == "partial":
            section["overlap"][key] = {
                "mean": float(overlaps.mean()),
                "median": float(np.median(overlaps)),
                "min": float(overlaps.min()),
                "max": float(overlaps.max()),
            }
            if high >= 180.0:
                section["overlap_strata"] = {"bin": key, "strata": overlap_strata(overlaps, errors)}
        print(key, json.dumps({m: round(r["median_deg"], 2) for m, r in section["magnitude"][key].items()}))
    return section


def spin_section(
    estimators: dict[str, PoseEstimator], maker: PairMaker, count: int, rng: np.random.Generator
) -> dict[str, dict]:
    """Section 2: the tracking regime, the cube and a freshly drawn satellite per pair at each spin
    speed, one frame interval :data:`DT` apart."""
    rows = {}
    for target in ("cube", "satellite"):
        for speed in SPIN_SPEEDS:
            angle = speed * DT
            rotations = random_rotations_with_angle(np.full(count, angle), rng)
            meshes = (
                [cube_mesh().normalized()] * count
                if target == "cube"
                else [random_satellite_mesh(rng).normalized() for _ in range(count)]
            )
            pairs, _ = maker.pairs(meshes, rotations, rng)
            key = f"{target} {speed:.1f} rad/s ({np.rad2deg(angle):.2f} deg/frame)"
            rows[key] = run_methods(estimators, pairs, rotations)[0]
            print(key, json.dumps({m: round(r["median_deg"], 2) for m, r in rows[key].items()}))
    return rows


def rpm_net_section(
    estimators: dict[str, PoseEstimator], meshes: Sequence[Mesh], count: int, rng: np.random.Generator
) -> dict:
    """Section 3: RPM-Net's partial, noisy protocol on the unseen objects, in both rotation samplings
    (the single-axis one and RPM-Net's Euler angles). Each method runs pair by pair (batch 1), so
    its ms per pair compares with published per-pair timings; wall and this thread's CPU time."""
    section: dict = {}
    for sampling in ("axis_angle", "euler"):
        protocol = RPMNetProtocol(rotation=sampling)
        made = [rpm_net_pair(meshes[i % len(meshes)], rng, protocol) for i in range(count)]
        rotations = np.stack([rotation for _, _, rotation in made])
        methods = {}
        for name, estimator in estimators.items():
            estimates, wall, cpu = [], [], []
            for a, b, _ in made:
                start_wall, start_cpu = time.perf_counter(), time.thread_time()
                estimates.append(estimator.relative_rotation(a, b))
                cpu.append(1e3 * (time.thread_time() - start_cpu))
                wall.append(1e3 * (time.perf_counter() - start_wall))
            errors = np.rad2deg(angular_distance(np.stack(estimates), rotations))
            methods[name] = {
                **error_summary(errors),
                "ms_per_pair_wall": float(np.mean(wall)),
                "ms_per_pair_cpu": float(np.mean(cpu)),
            }
        section[sampling] = {
            "protocol": protocol.to_dict(),
            "pairs": count,
            "points_per_frame": int(len(made[0][0])),
            "true_angle_deg": {
                "mean": float(np.rad2deg(angular_distance(rotations, np.eye(3)[None])).mean()),
                "max": float(np.rad2deg(angular_distance(rotations, np.eye(3)[None])).max()),
            },
            "methods": methods,
        }
        print(
            "RPM-Net protocol", sampling, json.dumps({m: round(r["mean_deg"], 2) for m, r in methods.items()})
        )
    return section


def classification_section(
    estimator: PoseEstimator, train_objects, noise: float, seed: int, view_config: ViewConfig
) -> dict[str, dict]:
    """Section 4: accuracy of the class head on fresh samples of the training objects (held-out
    samples), full-surface pairs (the paper's setting; chunk ``k`` seeded ``seed + k``) and partial views
    (seeded ``seed + 100 + k``)."""
    model = estimator.model
    out = {}
    for views, offset in (("full_surface", 0), ("partial", 100)):
        accuracies = []
        for k in range(CLASSIFICATION_CHUNKS):
            if views == "full_surface":
                generator = PairGenerator(
                    train_objects, RotationDistribution(), POINTS_PER_FRAME, noise, seed=seed + offset + k
                )
            else:
                generator = ViewPairGenerator(
                    train_objects,
                    RotationDistribution(),
                    POINTS_PER_FRAME,
                    noise,
                    config=view_config,
                    seed=seed + offset + k,
                    partial_fraction=1.0,
                )
            batch = generator.sample(CLASSIFICATION_PAIRS)
            with torch.inference_mode():
                _, logits, _ = model(torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b))
            accuracies.append(float((logits.argmax(1).numpy() == batch.class_id).mean()))
        out[views] = {
            "accuracy_mean": float(np.mean(accuracies)),
            "accuracy_std": float(np.std(accuracies)),
            "accuracies": accuracies,
            "chunks": CLASSIFICATION_CHUNKS,
            "pairs_per_chunk": CLASSIFICATION_PAIRS,
            "seeds": [seed + offset + k for k in range(CLASSIFICATION_CHUNKS)],
            "num_classes": train_objects.num_classes,
        }
        print(
            "classification", views, json.dumps({k: out[views][k] for k in ("accuracy_mean", "accuracy_std")})
        )
    return out


# ---------------------------------------------------------------------------------------------- latency
class _TimedCall:
    """One latency sample: wall time and this thread's CPU time (ms). On a shared machine the wall time
    includes waiting for the other jobs; the CPU time is what the call itself costs."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __call__(self, fn: Callable, *args) -> None:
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


def latency_regimes(
    meshes: Sequence[Mesh],
    noise: float,
    rng: np.random.Generator,
    count: int = 64,
    views: str = "full_surface",
    speeds: Sequence[float] = (1.0, 2.5),
) -> dict[str, list]:
    """The pairs the latency is measured on: the tracking regime (a freshly drawn satellite per pair,
    the spin ``speeds`` in rad/s in equal shares, one frame interval apart) and uniform random rotations
    on the unseen test objects, in ``views``. The defaults are the full-surface regimes of the earlier
    reports (``benchmarks/pose_weights_ab.py`` draws its pairs here)."""
    maker = PairMaker(views, noise)
    angles = np.repeat(np.asarray(speeds, dtype=np.float64) * DT, -(-count // len(speeds)))[:count]
    tracking = [
        maker.pair(random_satellite_mesh(rng).normalized(), rotation, rng)[0]
        for rotation in random_rotations_with_angle(angles, rng)
    ]
    uniform = [
        maker.pair(meshes[i % len(meshes)], rotation, rng)[0]
        for i, rotation in enumerate(random_rotations(count, rng))
    ]
    speed_text = ", ".join(f"{s:.1f}" for s in speeds)
    return {
        f"tracking regime (satellite, {speed_text} rad/s)": tracking,
        "uniform random rotations (unseen objects)": uniform,
    }


def measure_latency(
    estimators: dict[str, PoseEstimator],
    network: PoseEstimator,
    regimes: dict[str, list],
    repeats: int = 64,
    batch_repeats: int = 5,
) -> dict:
    """Per-pair latency (ms) of each method at batch 1 and batched in each of ``regimes``, the old paths
    interleaved with the new (``hybrid_reference``, the fast hybrid in the network-first order, the
    network's ``nn.Module`` path), with the 1-min load average before and after each regime; plus the
    bare model forward passes."""
    timed = dict(estimators)
    if "hybrid" in timed and NETWORK_FIRST not in timed:
        timed[NETWORK_FIRST] = PoseEstimator(
            method="hybrid", model=network.model, class_names=network.class_names, cascade_fitness=None
        )
    if "network" in timed:
        timed["network (nn.Module path)"] = ModulePathNetwork(network)
    results = {}
    for name, pairs in regimes.items():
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
        results[name] = {
            "per_pair": per_pair,
            "ratios_old_over_new": ratios,
            "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
            "cascade_accepted": cascade_acceptance(estimators["hybrid"], pairs)
            if "hybrid" in estimators
            else None,
            "pairs": len(pairs),
        }
        print("latency", name, json.dumps({k: round(v["batch_1_cpu"], 2) for k, v in per_pair.items()}))
    a, b = network._prepare(*next(iter(regimes.values()))[0])
    a = torch.as_tensor(network._thin(a)[None], dtype=torch.float32)
    b = torch.as_tensor(network._thin(b)[None], dtype=torch.float32)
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
        "regimes": results,
        "network_forward_only": forward_only,
        "repeats": {"batch_1": repeats, "batched": batch_repeats},
        "torch_threads": torch.get_num_threads(),
    }


def regimes_for(views: str, meshes: Sequence[Mesh], noise: float, rng: np.random.Generator) -> dict:
    """The latency regimes of a report in ``views``: partial views span the whole tracking range
    (:data:`SPIN_SPEEDS`); the full-surface regimes are those of the earlier reports."""
    if views == "partial":
        return latency_regimes(meshes, noise, rng, views="partial", speeds=SPIN_SPEEDS)
    return latency_regimes(meshes, noise, rng)


# ---------------------------------------------------------------------------------------------- goals
def _goal(goal: str, values: dict[str, float | None], test: Callable[..., bool], unit: str) -> dict:
    """One goal: ``values`` (label -> measured value, ``None`` if its method was not run) shown with
    ``unit`` (``"deg"``, ``"%"`` for shares, ``"ms"``), ``met = test(*values)`` (``None`` if any is
    missing)."""

    def shown(value: float | None) -> str:
        if value is None:
            return "not run"
        return f"{100 * value:.1f} %" if unit == "%" else f"{value:.2f} {unit}"

    measured = "; ".join(f"{label} {shown(value)}" for label, value in values.items())
    met = None if any(v is None for v in values.values()) else bool(test(*values.values()))
    return {"goal": goal, "measured": measured, "met": met}


def evaluate_goals(results: dict) -> list[dict]:
    """The goals on partial views of unseen objects, each ``{"goal", "measured", "met"}`` (``met`` is
    ``None`` where a method was not run). Latency goals are judged on the hybrid's batch-1 median CPU
    time (its wall time, which includes waiting for the other jobs of a shared machine, is shown)."""
    bins = [f"{low:.0f}-{high:.0f} deg" for low, high in MAGNITUDE_BINS_DEG]

    def stat(key: str, method: str, name: str) -> float | None:
        row = results["magnitude"].get(key, {}).get(method)
        return None if row is None else row[name]

    goals = [
        _goal(
            f"network alone: median <= 3 deg at {key}",
            {"median": stat(key, "network", "median_deg")},
            lambda v: v <= 3.0,
            "deg",
        )
        for key in bins[:2]
    ]
    goals.append(
        _goal(
            f"network alone: >= 90 % within 10 deg at {bins[2]}",
            {"within 10 deg": stat(bins[2], "network", "within_10deg")},
            lambda v: v >= 0.9,
            "%",
        )
    )
    for key in bins:
        goals.append(
            _goal(
                f"network alone better than open3d ICP at {key} (lower median)",
                {"network": stat(key, "network", "median_deg"), "icp": stat(key, "icp", "median_deg")},
                lambda net, icp: net < icp,
                "deg",
            )
        )
    goals.append(
        _goal(
            "network + refinement (hybrid): median <= 1 deg in every bin",
            {key: stat(key, "hybrid", "median_deg") for key in bins},
            lambda *v: max(v) <= 1.0,
            "deg",
        )
    )
    goals.append(
        _goal(
            "network + refinement (hybrid): >= 95 % within 5 deg in every bin",
            {key: stat(key, "hybrid", "within_5deg") for key in bins},
            lambda *v: min(v) >= 0.95,
            "%",
        )
    )
    regimes = results.get("latency_ms", {}).get("regimes", {})
    for prefix, limit in (("tracking regime", 2.0), ("uniform random rotations", 5.0)):
        regime = next((data for name, data in regimes.items() if name.startswith(prefix)), None)
        row = None if regime is None else regime["per_pair"].get("hybrid")
        goals.append(
            _goal(
                f"hybrid at batch 1, {prefix}: <= {limit:.0f} ms per pair (1 torch thread)",
                {
                    "CPU": None if row is None else row["batch_1_cpu"],
                    "wall": None if row is None else row["batch_1_wall"],
                },
                lambda cpu, wall, limit=limit: cpu <= limit,
                "ms",
            )
        )
    for views, label in (
        ("full_surface", "full-surface pairs, the paper's setting"),
        ("partial", "partial views"),
    ):
        cls = results.get("classification", {}).get(views)
        goals.append(
            _goal(
                f"classification head >= 93.3 % ({label}; paper 93.34 +- 5.3 %)",
                {"accuracy": None if cls is None else cls["accuracy_mean"]},
                lambda v: v >= 0.933,
                "%",
            )
        )
    return goals


# ---------------------------------------------------------------------------------------------- report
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


def _cell(stats: dict | None) -> str:
    if stats is None:
        return "-"
    return f"{stats['median_deg']:.2f} / {stats['p90_deg']:.2f} ({100 * stats['within_5deg']:.0f} %)"


def _method_table(first_column: str, rows: dict[str, dict], methods: list[str]) -> list[str]:
    """Markdown table: one row per case, one :func:`_cell` per method."""
    header = ["| " + first_column + " | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    return header + [
        f"| {key} | " + " | ".join(_cell(row.get(m)) for m in methods) + " |" for key, row in rows.items()
    ]


def magnitude_lines(results: dict, methods: list[str]) -> list[str]:
    """Section 1 of the report: one row per bin and method, then the overlap strata."""
    partial = results["meta"]["views"] == "partial"
    lines = [
        "",
        "## By relative-rotation magnitude (objects never seen in training)",
        "",
        "Errors in degrees. ms/pair: the whole bin in one batched call, wall time."
        + (
            " Overlap: share of a's points on b's visible surface after the true alignment (within "
            f"{OVERLAP_THRESHOLD} RMS radii of the tangent plane of b's nearest return, that return within "
            f"{OVERLAP_REACH} return spacings, normals agreeing to a cosine of {OVERLAP_MIN_COSINE}); "
            "mean over the bin's pairs."
            if partial
            else ""
        ),
        "",
        "| bin | method | median | p90 | mean | within 5 deg | within 10 deg | ms/pair |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, rows in results["magnitude"].items():
        label = key
        if partial:
            label += f" (overlap {results['overlap'][key]['mean']:.2f})"
        for m in methods:
            r = rows[m]
            lines.append(
                f"| {label} | {m} | {r['median_deg']:.2f} | {r['p90_deg']:.2f} | {r['mean_deg']:.2f} | "
                f"{100 * r['within_5deg']:.0f} % | {100 * r['within_10deg']:.0f} % | {r['ms_per_pair']:.2f} |"
            )
    accepted = {k: v for k, v in results.get("cascade_accepted", {}).items() if v is not None}
    if accepted:
        lines += [
            "",
            "Share of pairs the hybrid's identity-first cascade accepted without the network: "
            + ", ".join(f"{key} {100 * share:.0f} %" for key, share in accepted.items())
            + ".",
        ]
    if partial:
        lines += [
            "",
            "Overlap per bin (min / median / max): "
            + "; ".join(
                f"{key} {o['min']:.2f} / {o['median']:.2f} / {o['max']:.2f}"
                for key, o in results["overlap"].items()
            )
            + ".",
        ]
    strata = results.get("overlap_strata")
    if strata:
        lines += [
            "",
            f"### {strata['bin']} by overlap",
            "",
            "Median / p90 (share within 5 deg) per stratum of the views' overlap under the true alignment.",
            "",
            "| stratum | pairs | mean overlap | " + " | ".join(methods) + " |",
            "|---|---|---|" + "---|" * len(methods),
        ]
        for label, s in strata["strata"].items():
            mean = "-" if s["mean_overlap"] is None else f"{s['mean_overlap']:.2f}"
            lines.append(
                f"| {label} | {s['pairs']} | {mean} | "
                + " | ".join(_cell(s["methods"][m]) for m in methods)
                + " |"
            )
    return lines


def rpm_net_lines(section: dict, methods: list[str]) -> list[str]:
    """Section 3 of the report: the RPM-Net protocol and the published anchors."""
    first = next(iter(section.values()))
    p = first["protocol"]
    lines = [
        "",
        "## RPM-Net's partial, noisy protocol on our unseen objects",
        "",
        f"Per pair: {p['surface_points']} surface samples (with face normals) copied to both frames, each "
        f"copy cropped to the {100 * p['keep']:.0f} % of its points on one side of its own random plane, "
        f"{p['num_points']} points kept per frame, frame b rotated by at most {p['max_angle_deg']:.0f} deg "
        f"and translated uniformly in [-{p['max_translation']}, {p['max_translation']}] RMS radii per axis, "
        f"Gaussian noise sigma {p['noise_std']} clipped at {p['noise_clip']} on each frame's points "
        "(RPM-Net's `data_loader/transforms.py`: SplitSourceRef, RandomCrop, RandomTransformSE3, Resampler, "
        "RandomJitter). Axis-angle: one angle uniform in [0, 45] deg about a random axis; Euler: RPM-Net's "
        "own sampling, three angles each uniform in [0, 45] deg. Each method runs pair by pair (batch 1); "
        "ms/pair is the mean wall time (CPU time in brackets). Errors: geodesic angle (RPM-Net's isotropic "
        "rotation error), degrees.",
        "",
        "| method | " + " | ".join(f"{s}: mean | {s}: median | {s}: ms/pair" for s in section) + " |",
        "|---|" + "---|---|---|" * len(section),
    ]
    for m in methods:
        cells = []
        for data in section.values():
            r = data["methods"][m]
            cells.append(
                f"{r['mean_deg']:.2f} | {r['median_deg']:.2f} | {r['ms_per_pair_wall']:.2f} "
                f"({r['ms_per_pair_cpu']:.2f})"
            )
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    angles = "; ".join(
        f"{s} mean {d['true_angle_deg']['mean']:.1f}, max {d['true_angle_deg']['max']:.1f}"
        for s, d in section.items()
    )
    lines += [
        "",
        f"{first['pairs']} pairs per sampling (unseen objects cycled); true rotation angles (deg): {angles}.",
        "",
        "Published results, **a different data set** (partial, noisy ModelNet40 in RPM-Net's protocol with "
        "its Euler sampling; ModelNet40 cannot be downloaded on this machine), mean isotropic rotation "
        "error as reported in those papers (DCP-v2 as evaluated in RPM-Net's table), their timings on "
        "their hardware:",
        "",
        "| method | mean error (deg) | ms/pair | source |",
        "|---|---|---|---|",
    ]
    for anchor in PUBLISHED_ANCHORS:
        ms = "-" if anchor["ms_per_pair"] is None else f"{anchor['ms_per_pair']:.0f}"
        lines.append(f"| {anchor['method']} | {anchor['mean_deg']} | {ms} | {anchor['source']} |")
    return lines


def latency_lines(latency: dict) -> list[str]:
    """The latency section of the report."""

    def ms(value: float) -> str:
        return "n/a" if np.isnan(value) else f"{value:.2f}"

    lines = [
        "",
        f"## Latency per pair (ms, this CPU, {latency.get('torch_threads', 1)} torch thread)",
        "",
        "The benchmark sets `torch.set_num_threads(1)` itself before any timing (single-pair inference "
        "gains nothing from more threads, and they contend on a shared machine). Old and new paths timed "
        "round-robin in the same run (each round calls every method once), so they share the machine's "
        "load. Wall = elapsed time (includes waiting for the other jobs on this shared machine); CPU = "
        "this thread's CPU time (what the call itself costs). Batch 1: "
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
        lines += ["", f"### {regime}", "", f"| method {columns}", "|---|---|---|---|---|---|"]
        for name, row in per_pair.items():
            lines.append(
                f"| {name} | {ms(row['batch_1_wall'])} | {ms(row['batch_1_cpu'])} | "
                f"{ms(row['batch_1_cpu_mean'])} | {ms(row['batched_wall'])} | {ms(row['batched_cpu'])} |"
            )
        if data["ratios_old_over_new"]:
            lines += ["", "Speed-up of the new path (old / new, same run):", ""]
            lines += [f"| ratio {columns}", "|---|---|---|---|---|---|"]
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


def classification_lines(classification: dict) -> list[str]:
    lines = ["", "## Classification head on P_c", ""]
    for views, label in (
        ("full_surface", "full-surface pairs (the paper's setting)"),
        ("partial", "partial views"),
    ):
        cls = classification.get(views)
        if cls is None:
            continue
        lines.append(
            f"- {label}: {100 * cls['accuracy_mean']:.2f} +- {100 * cls['accuracy_std']:.2f} % on held-out "
            f"samples of the {cls['num_classes']} training objects (mean +- std over {cls['chunks']} chunks "
            f"of {cls['pairs_per_chunk']} pairs, generator seeds {cls['seeds'][0]}-{cls['seeds'][-1]})."
        )
    lines.append("- paper: 93.34 +- 5.3 %.")
    return lines


def goal_lines(goals: list[dict]) -> list[str]:
    verdict = {True: "met", False: "not met", None: "not measured"}
    lines = [
        "",
        "## Goals (partial views of unseen objects, noise as above)",
        "",
        "| goal | measured | |",
        "|---|---|---|",
    ]
    lines += [f"| {g['goal']} | {g['measured']} | {verdict[g['met']]} |" for g in goals]
    lines += [
        "",
        "Latency goals are judged on the batch-1 median CPU time (the wall time includes waiting for the "
        "other jobs on this shared 2-core machine).",
    ]
    return lines


def weights_line(meta: dict) -> str:
    """What the report needs to know about the network: its alignment iterations, how it was trained
    (from the weights' own record) and whether any test object was among its training objects."""
    config = meta.get("model_config", {})
    record = meta.get("weights_metadata", {})
    parts = [
        f"Network: {config.get('refine_iterations', 0)} learned alignment iterations after the first "
        f"estimate, from {config.get('refine_hypotheses', 0)} starting poses"
    ]
    if "steps" in record:
        planned = record.get("planned_steps", record["steps"])
        parts.append(f"trained with seed {record.get('seed')} for {record['steps']} of {planned} steps")
    train_config = record.get("config", {})
    if "views" in train_config:
        parts.append(
            f"on {train_config['views']} views (partial fraction {train_config.get('partial_fraction', 1.0)})"
        )
    if "exported_from" in record:
        parts.append(f"exported from `{record['exported_from']}`")
    seen = meta.get("test_objects_in_training")
    if seen is not None:
        parts.append("test objects among its training objects: " + (", ".join(seen) if seen else "none"))
    return "; ".join(parts) + "."


def write_report(results: dict, output: Path) -> None:
    output.parent.mkdir(parents=True, exist_ok=True)
    output.with_suffix(".json").write_text(json.dumps(results, indent=1))
    meta = results["meta"]
    methods = list(next(iter(results["magnitude"].values())))
    partial = meta["views"] == "partial"
    if partial:
        v = meta["view_config"]
        clouds = (
            f"Clouds: partial views (`--views partial`), {meta['points_per_frame']} points per frame. "
            "Each pair: one object, one sensor at a random direction "
            f"{v['distance']} bounding radii from its centre, a {v['grid']} x {v['grid']} ray grid over the "
            f"object's bounding cone (`sb3_cher.perception.views.view_pair`, {v['surface_samples']} "
            "surface samples in the depth buffer), the object at a random pose in frame a and turned by the "
            f"relative rotation in frame b; range noise {meta['noise_std']} RMS radii along each ray; "
            "normals estimated from the returns and oriented to the sensor; each view thinned to the points "
            "per frame and centred on its own (visible) centroid, so the two centroids differ. "
            f"Views redrawn for too few returns: {meta.get('views_redrawn', 0)}."
        )
    else:
        clouds = (
            f"Clouds: full surface (`--views full_surface`, the paper's setting), {meta['points_per_frame']} "
            f"points per frame, each frame its own surface samples, Gaussian point noise {meta['noise_std']} "
            "(object RMS radius = 1)."
        )
    lines = [
        "# Relative-rotation estimation benchmark" + ("" if partial else " (full-surface clouds)"),
        "",
        f"Command: `{meta['command']}`  ",
        f"Date (UTC): {meta['date_utc']}; wall time {meta['wall_time_min']:.1f} min; "
        f"machine: {meta['machine']} "
        f"(1-min load average at the end: {meta['load_average_1min_at_end']:.1f}).  ",
        f"Weights: `{meta['weights']}`, SHA-256 `{meta['weights_sha256']}`.  ",
        weights_line(meta) + "  ",
        f"Seed {meta['seed']}: one generator draws, in this order, the magnitude bins, the tracking rows, "
        "the RPM-Net pairs (axis-angle, then Euler) and the latency pairs; the classification chunks have "
        f"their own seeds. Pairs per bin / row: {meta['pairs_per_bin']}; RPM-Net pairs per sampling: "
        f"{meta['rpm_pairs']}.",
        "",
        clouds,
        "",
        "Angular error = geodesic angle between estimate and truth, degrees. Every method sees the same "
        'clouds. Methods: `network` = the network alone (`PoseEstimator(method="network")`, with its '
        "learned alignment iterations if the weights have them; no ICP); `hybrid` = network + symmetric ICP "
        "with the identity-first cascade, then the polish (the full estimator); `hybrid (network first)` = "
        "cascade off; `hybrid (64 global starts)` = the hybrid whose pairs the cascade sends on to the "
        "network also refine 64 fixed starting rotations, the best pose by fit and free space kept "
        "(`PoseEstimator(global_starts=64)`); `icp` = open3d point-to-plane ICP from the identity; "
        "`symmetric_icp` = this package's "
        "symmetric ICP from the identity; `fpfh_ransac` = open3d FPFH + RANSAC, then ICP; `hybrid_reference` "
        "= the hybrid on its original, slow path (no polish).",
    ]
    if partial and results.get("goals"):
        lines += goal_lines(results["goals"])
    elif not partial:
        lines += ["", "The goals are judged on partial views (`--views partial`), not in this report."]
    lines += magnitude_lines(results, methods)
    lines += [
        "",
        f"## By spin speed, frame interval dt = {DT} s (the tracking task)",
        "",
        "Median / p90 (share within 5 deg). Cube: the paper's target (24 symmetries; per-frame rotations "
        "here stay far below 45 deg). Satellite: a freshly drawn procedural satellite per pair "
        "(proportions never seen in training).",
        "",
        *_method_table("target, speed", results["spin"], methods),
    ]
    if results.get("rpm_net"):
        lines += rpm_net_lines(results["rpm_net"], methods)
    lines += classification_lines(results["classification"])
    lines += latency_lines(results["latency_ms"])
    if "latency_command" in meta:
        when = meta.get("latency_date_utc")
        lines.append(
            f"Latency re-measured with `{meta['latency_command']}`" + (f" ({when} UTC)." if when else ".")
        )
    lines += ["", f"Unseen test objects: {', '.join(meta['test_objects'])}.", ""]
    output.write_text("\n".join(lines))
    print(f"wrote {output} and {output.with_suffix('.json')}")


# ---------------------------------------------------------------------------------------------- main
def build_estimators(methods: Sequence[str], weights: Path) -> tuple[dict[str, PoseEstimator], PoseEstimator]:
    """``({method: estimator}, the network estimator)``, all sharing one loaded model."""
    network = PoseEstimator.pretrained(method="network", path=weights)
    estimators = {
        m: (
            network
            if m == "network"
            else PoseEstimator(
                method="hybrid" if m in (NETWORK_FIRST, GLOBAL_SEARCH) else m,
                model=network.model,
                class_names=network.class_names,
                cascade_fitness=None if m == NETWORK_FIRST else CASCADE_FITNESS,
                global_starts=GLOBAL_STARTS if m == GLOBAL_SEARCH else 0,
            )
        )
        for m in methods
    }
    return estimators, network


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--views", choices=VIEWS, default="partial", help="partial views (default) or the full surface"
    )
    parser.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped ones)")
    parser.add_argument(
        "--pairs-per-bin", type=int, default=100, help="pairs per magnitude bin and per tracking row"
    )
    parser.add_argument(
        "--rpm-pairs", type=int, default=None, help="pairs per RPM-Net sampling (default: pairs-per-bin)"
    )
    parser.add_argument(
        "--noise", type=float, default=0.01, help="range (partial) or point noise std, RMS radii"
    )
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(DEFAULT_METHODS),
        help=f"PoseEstimator methods, {NETWORK_FIRST!r} (the fast hybrid with the cascade off) and "
        f"{GLOBAL_SEARCH!r} (the hybrid with its global search)",
    )
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/pose_estimation.md"))
    parser.add_argument(
        "--latency-only",
        action="store_true",
        help="re-measure only the latency (e.g. when the machine is quieter) and update the existing report",
    )
    parser.add_argument("--latency-repeats", type=int, default=64, help="batch-1 rounds per latency regime")
    return parser


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse settings the benchmark cannot run with a clear message."""
    if args.pairs_per_bin < 2:
        raise ValueError(f"--pairs-per-bin must be at least 2, got {args.pairs_per_bin}")
    if args.rpm_pairs is not None and args.rpm_pairs < 1:
        raise ValueError(f"--rpm-pairs must be positive, got {args.rpm_pairs}")
    if args.noise < 0:
        raise ValueError(f"--noise must be non-negative, got {args.noise}")
    if args.latency_repeats < 1:
        raise ValueError(f"--latency-repeats must be positive, got {args.latency_repeats}")
    allowed = (*DEFAULT_METHODS,)
    unknown = [m for m in args.methods if m not in allowed]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {allowed}")
    if args.weights is not None and not args.weights.is_file():
        raise ValueError(f"--weights {args.weights} does not exist")


def load_report_for_latency(path: Path, weights: Path) -> dict:
    """The results of an earlier full run, to re-measure its latency with the same weights.

    :raises ValueError: if the file is missing, was written by an earlier version of this benchmark
        (no ``views`` in its ``meta``), or was measured with other weights.
    """
    if not path.is_file():
        raise ValueError(f"--latency-only needs an earlier report's {path}; run the full benchmark first")
    results = json.loads(path.read_text())
    meta = results.get("meta", {})
    if "views" not in meta or "weights_sha256" not in meta:
        raise ValueError(f"{path} was written by an earlier version of this benchmark; run it in full")
    if meta["weights_sha256"] != _sha256(weights):
        raise ValueError(
            f"{path} was measured with weights {meta['weights']} (SHA-256 {meta['weights_sha256'][:16]}), "
            f"not {weights}: pass the same --weights"
        )
    return results


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    check_arguments(args)
    torch.set_num_threads(1)  # single-pair inference: more threads only contend (see the latency section)
    started = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    weights = args.weights or pretrained_weights_path()
    estimators, network = build_estimators(args.methods, weights)
    train_objects, test_objects = default_object_split()
    test_meshes = test_objects.meshes
    if args.latency_only:
        results = load_report_for_latency(args.output.with_suffix(".json"), weights)
        views = results["meta"]["views"]
        regimes = regimes_for(views, test_meshes, results["meta"]["noise_std"], rng)
        results["latency_ms"] = measure_latency(estimators, network, regimes, repeats=args.latency_repeats)
        results["meta"]["latency_command"] = invocation()
        results["meta"]["latency_date_utc"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M")
        if views == "partial":
            results["goals"] = evaluate_goals(results)
        write_report(results, args.output)
        return

    maker = PairMaker(args.views, args.noise)
    warm_up(estimators, args.views, args.noise, test_meshes[0], args.seed)
    results: dict = magnitude_section(estimators, maker, test_meshes, args.pairs_per_bin, rng)
    results["spin"] = spin_section(estimators, maker, args.pairs_per_bin, rng)
    results["rpm_net"] = rpm_net_section(estimators, test_meshes, args.rpm_pairs or args.pairs_per_bin, rng)
    results["latency_ms"] = measure_latency(
        estimators,
        network,
        regimes_for(args.views, test_meshes, args.noise, rng),
        repeats=args.latency_repeats,
    )
    results["classification"] = classification_section(
        network, train_objects, args.noise, args.seed + 1, maker.view_config
    )
    _, _, weights_metadata = load_weights(weights)
    view_config = maker.view_config
    results["meta"] = {
        "command": invocation(),
        "views": args.views,
        "weights": _shown_path(weights),
        "weights_sha256": _sha256(weights),
        "weights_metadata": weights_metadata,
        "model_config": network.model.config.to_dict(),
        "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "wall_time_min": (time.perf_counter() - started) / 60.0,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other jobs, "
        f"torch {torch.__version__}, {torch.get_num_threads()} torch thread",
        "load_average_1min_at_end": os.getloadavg()[0],
        "seed": args.seed,
        "pairs_per_bin": args.pairs_per_bin,
        "rpm_pairs": args.rpm_pairs or args.pairs_per_bin,
        "noise_std": args.noise,
        "points_per_frame": POINTS_PER_FRAME,
        "methods": list(args.methods),
        "spin_speeds_rad_s": list(SPIN_SPEEDS),
        "dt_s": DT,
        "view_config": {
            "distance": view_config.distance,
            "grid": view_config.grid,
            "surface_samples": view_config.surface_samples,
            "min_returns": view_config.min_returns,
        },
        "views_redrawn": maker.redrawn,
        "overlap": {
            "threshold": OVERLAP_THRESHOLD,
            "reach_spacings": OVERLAP_REACH,
            "min_normal_cosine": OVERLAP_MIN_COSINE,
        },
        "cascade_fitness": CASCADE_FITNESS,
        "test_objects": test_objects.class_names,
        # None when the weights do not record their training objects.
        "test_objects_in_training": (
            sorted(set(weights_metadata["train_objects"]) & set(test_objects.class_names))
            if "train_objects" in weights_metadata
            else None
        ),
    }
    if args.views == "partial":
        results["goals"] = evaluate_goals(results)
    write_report(results, args.output)


if __name__ == "__main__":
    main()
