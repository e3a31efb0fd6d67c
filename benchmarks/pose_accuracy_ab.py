"""Accuracy of this checkout's PoseEstimator against an earlier commit's, on the benchmark's own clouds.

Draws the magnitude bins and the tracking rows exactly as ``benchmarks/pose_estimation.py`` does (its
seed, order, partial views and noise: the same clouds as a full benchmark run), runs ``method="network"``
and ``method="hybrid"`` of both code versions on them with the same weights (this checkout's shipped
file), and reports per bin or row and method the median / p90 error and the share within 5 deg of each
version, the largest angle between the two versions' answers, and how many answers moved by more than
``--moved-deg``. The baseline package is imported as ``benchmarks/pose_latency_ab.py`` does.

    OMP_NUM_THREADS=1 python benchmarks/pose_accuracy_ab.py --baseline 20323ba [--output OUT.md]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from pose_estimation import PairMaker, magnitude_section, spin_section  # benchmarks/ is on sys.path
from pose_latency_ab import angle_deg, checkout_versions, import_baseline, provenance_lines

from sb3_cher.perception import PoseEstimator
from sb3_cher.perception.estimator import pretrained_weights_path
from sb3_cher.perception.objects import default_object_split

METHODS = ("network", "hybrid")
VERSIONS = ("baseline", "this checkout")


class _Recording:
    """An estimator whose batched answers are kept, so the two versions' answers can be compared pair by
    pair after the benchmark's sections have scored them."""

    def __init__(self, estimator) -> None:
        self.estimator = estimator
        self.answers: list[np.ndarray] = []
        self.method = estimator.method
        self.cascade_fitness = getattr(estimator, "cascade_fitness", None)

    def relative_rotations(self, clouds_a, clouds_b) -> np.ndarray:
        rotations = self.estimator.relative_rotations(clouds_a, clouds_b)
        self.answers.append(np.asarray(rotations))
        return rotations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the commit to compare with (any git revision)")
    parser.add_argument("--pairs-per-bin", type=int, default=100)
    parser.add_argument("--seed", type=int, default=123, help="the benchmark's seed (its default: 123)")
    parser.add_argument("--noise", type=float, default=0.01)
    parser.add_argument("--moved-deg", type=float, default=1e-3, help="an answer 'moved' beyond this angle")
    parser.add_argument("--output", type=Path, default=None, help="also write the tables to this .md file")
    args = parser.parse_args()
    if args.pairs_per_bin < 1:
        raise ValueError(f"--pairs-per-bin must be positive, got {args.pairs_per_bin}")
    torch.set_num_threads(1)
    baseline_commit, head, dirty = checkout_versions(args.baseline)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        BaselineEstimator = import_baseline(args.baseline, Path(folder))
        current = PoseEstimator.pretrained(method="network")
        baseline = BaselineEstimator.pretrained(method="network", path=pretrained_weights_path())
        estimators = {
            ("baseline", "network"): baseline,
            ("baseline", "hybrid"): BaselineEstimator(method="hybrid", model=baseline.model),
            ("this checkout", "network"): current,
            ("this checkout", "hybrid"): PoseEstimator(method="hybrid", model=current.model),
        }
        recording = {key: _Recording(estimator) for key, estimator in estimators.items()}
        named = {f"{method} ({version})": recording[(version, method)] for version, method in recording}
        rng = np.random.default_rng(args.seed)  # the benchmark draws its bins, then its rows, from this
        _, test_objects = default_object_split()
        maker = PairMaker("partial", args.noise)
        bins = magnitude_section(named, maker, test_objects.meshes, args.pairs_per_bin, rng)["magnitude"]
        rows = spin_section(named, maker, args.pairs_per_bin, rng)
    sections = list(bins.items()) + list(rows.items())
    lines = [
        "| bin / row | method | baseline median | this median | baseline p90 | this p90 | "
        "baseline within 5 deg | this within 5 deg | largest angle between the answers (deg) | "
        f"answers moved > {args.moved_deg:g} deg |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for index, (key, stats) in enumerate(sections):
        for method in METHODS:
            old, new = stats[f"{method} (baseline)"], stats[f"{method} (this checkout)"]
            answers = [recording[(version, method)].answers[index] for version in VERSIONS]
            angles = np.array([angle_deg(r1, r2) for r1, r2 in zip(*answers)])
            lines.append(
                f"| {key} | {method} | {old['median_deg']:.2f} | {new['median_deg']:.2f} | "
                f"{old['p90_deg']:.2f} | {new['p90_deg']:.2f} | {100 * old['within_5deg']:.0f} % | "
                f"{100 * new['within_5deg']:.0f} % | {angles.max():.2g} | "
                f"{int((angles > args.moved_deg).sum())} of {len(angles)} |"
            )
            print(lines[-1], flush=True)
    header = [
        "# Pose-estimator accuracy: a baseline commit against this checkout, on the benchmark's clouds",
        "",
        "Both code versions on the same weights and the same clouds (the magnitude bins and tracking rows "
        "of `benchmarks/pose_estimation.py`, drawn from its seed in its order; partial views), batched as "
        "the benchmark runs them. Errors: geodesic angle to the truth, degrees.",
        "",
        *provenance_lines(
            "pose_accuracy_ab.py",
            baseline_commit,
            head,
            dirty,
            f"torch {torch.__version__}, 1 torch thread, {os.cpu_count()} cores; wall time "
            f"{(time.perf_counter() - started) / 60:.1f} min.",
        ),
        "",
    ]
    print("\n".join(header))
    if args.output is not None:
        args.output.write_text("\n".join(header + lines) + "\n")


if __name__ == "__main__":
    main()
