"""Latency of two PoseEstimator weight files, interleaved call by call in one process.

Both networks see the same pairs (uniform random rotations of the unseen test objects) in the same
order; every round times the forward pass, ``method="network"`` and ``method="hybrid"`` of each file in
turn, so that drifts of a shared machine's speed hit both alike. Prints the median CPU time per call.

    OMP_NUM_THREADS=1 python benchmarks/pose_weights_ab.py --weights-b OTHER.pt [--weights-a A.pt]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from pose_estimation import latency_regimes  # benchmarks/ is the script's folder, on sys.path

from sb3_cher.perception import PoseEstimator
from sb3_cher.perception.objects import default_object_split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights-a", type=Path, default=None, help="default: the shipped weights")
    parser.add_argument("--weights-b", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=3, help="passes over the 64 pairs")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    _, test_objects = default_object_split()
    pairs = latency_regimes(test_objects.meshes, 0.01, rng)["uniform random rotations (unseen objects)"]
    networks = {
        "a": PoseEstimator.pretrained(method="network", path=args.weights_a),
        "b": PoseEstimator.pretrained(method="network", path=args.weights_b),
    }
    hybrids = {k: PoseEstimator(method="hybrid", model=v.model) for k, v in networks.items()}
    tensors = []
    for pair in pairs:
        a, b = networks["a"]._prepare(*pair)
        tensors.append(
            (torch.as_tensor(a[None], dtype=torch.float32), torch.as_tensor(b[None], dtype=torch.float32))
        )
    calls = {
        "forward": lambda k, i: networks[k]._inference(*tensors[i]),
        "network": lambda k, i: networks[k].relative_rotation(*pairs[i]),
        "hybrid": lambda k, i: hybrids[k].relative_rotation(*pairs[i]),
    }
    times: dict[tuple[str, str], list[float]] = {(k, c): [] for k in networks for c in calls}
    for round_ in range(args.rounds + 1):  # the first pass warms up and is not counted
        for i in range(len(pairs)):
            for key in networks:
                for name, call in calls.items():
                    start = time.thread_time()
                    call(key, i)
                    if round_:
                        times[(key, name)].append(time.thread_time() - start)
    for name in calls:
        a, b = (1e3 * float(np.median(times[(k, name)])) for k in ("a", "b"))
        print(f"{name}: a {a:.2f} ms, b {b:.2f} ms, b / a {b / a:.2f}")
    print("1-min load average:", open("/proc/loadavg").read().split()[0])


if __name__ == "__main__":
    main()
