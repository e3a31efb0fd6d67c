"""Class-head accuracy of two PoseEstimator weight files on the benchmark's classification chunks.

Runs ``benchmarks/pose_estimation.py``'s classification section (5 chunks of 256 held-out pairs of the
training objects, full-surface pairs seeded ``seed + 1 + k`` and partial views ``seed + 101 + k``, noise
1 %) for both files, and checks whether the two files' rotation paths (every tensor outside
``classifier.*``) are bitwise equal, as head-only training keeps them.

    OMP_NUM_THREADS=1 python benchmarks/pose_classification_ab.py --weights-b OTHER.pt [--weights-a A.pt]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from pose_estimation import CLASSIFICATION_CHUNKS, classification_section  # benchmarks/ is on sys.path

from sb3_cher.perception import PoseEstimator
from sb3_cher.perception.estimator import file_sha256, pretrained_weights_path
from sb3_cher.perception.objects import default_object_split
from sb3_cher.perception.views import ViewConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights-a", type=Path, default=None, help="default: the shipped weights")
    parser.add_argument("--weights-b", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=123, help="the benchmark's seed (its default: 123)")
    parser.add_argument("--noise", type=float, default=0.01)
    args = parser.parse_args()
    torch.set_num_threads(1)
    paths = {"a": args.weights_a or pretrained_weights_path(), "b": args.weights_b}
    estimators = {k: PoseEstimator.pretrained(method="network", path=p) for k, p in paths.items()}
    states = {k: e.model.state_dict() for k, e in estimators.items()}
    outside = [name for name in states["a"] if not name.startswith("classifier.")]
    same = set(outside) == {n for n in states["b"] if not n.startswith("classifier.")} and all(
        torch.equal(states["a"][n], states["b"][n]) for n in outside
    )
    train_objects, _ = default_object_split()
    print(f"rotation path (the {len(outside)} tensors outside classifier.*) bitwise equal: {same}")
    for key, estimator in estimators.items():
        section = classification_section(estimator, train_objects, args.noise, args.seed + 1, ViewConfig())
        text = "; ".join(
            f"{views} {100 * r['accuracy_mean']:.2f} +- {100 * r['accuracy_std']:.2f} % "
            f"(chunks {', '.join(f'{100 * a:.1f}' for a in r['accuracies'])})"
            for views, r in section.items()
        )
        print(f"{key}: {paths[key]} (SHA-256 {file_sha256(paths[key])[:12]}...): {text}")
    inputs = {key: estimator.model.config.classifier_input for key, estimator in estimators.items()}
    print(f"{CLASSIFICATION_CHUNKS} chunks per setting; the heads read: {inputs}")


if __name__ == "__main__":
    main()
