"""Cheaper candidate sets for the hybrid's global search at 45-180 deg (``docs/modules/perception.md``).

For each of the ceiling script's 45-180 deg partial-view pairs (``benchmarks/pose_refinement_ceiling.py``'s
draws: seed, ``rotations_in_bin``, the unseen objects cycled, 1 % range noise): the hybrid's estimate (its
cascade, no polish), then searches by fit and free space (``fitness - FREE_SPACE_WEIGHT * violations``) over
that estimate and its flips by 180 deg about the principal axes of b; of a and b; those and 8 random starts;
or 64 random starts. Every answer is then polished as the hybrid polishes. Prints the share within 5 / 10 deg,
the median, and the CPU time per pair of the hybrid's cascade and of each search on top of it. Run from the
repository root::

    OMP_NUM_THREADS=1 python benchmarks/results/global_search_candidates.py 4243 200
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pose_estimation import PairMaker  # noqa: E402  (the benchmark's own pairs)

from sb3_cher.common.so3 import random_rotations  # noqa: E402
from sb3_cher.perception import PoseEstimator, angular_distance  # noqa: E402
from sb3_cher.perception.benchmark_pairs import rotations_in_bin  # noqa: E402
from sb3_cher.perception.free_space import fit_and_free_space  # noqa: E402
from sb3_cher.perception.icp import batched_symmetric_icp  # noqa: E402
from sb3_cher.perception.objects import default_object_split  # noqa: E402
from sb3_cher.perception.views import ViewConfig  # noqa: E402


def principal_flips(cloud: np.ndarray) -> list[np.ndarray]:
    """The three rotations by 180 deg about the principal axes of ``cloud``'s points."""
    centred = cloud[:, :3] - cloud[:, :3].mean(axis=0)
    axes = np.linalg.eigh(centred.T @ centred)[1].T
    return [2.0 * np.outer(axis, axis) - np.eye(3) for axis in axes]


def best_by_free_space(estimator, a, b, rotation, translation, candidates):
    """The refinement of ``rotation`` (from ``translation``) and of every candidate (centroids aligned)
    scoring best by fit and free space: ``(rotation, translation)``."""
    init = np.concatenate([rotation[None], candidates])
    shift = np.full((len(init), 3), np.nan)
    shift[0] = translation
    count = len(init)
    config = estimator.refinement_config
    r, t, fitness, _ = batched_symmetric_icp(
        np.repeat(a[None], count, 0), np.repeat(b[None], count, 0), init, config, shift
    )
    best = int(np.argmax(fit_and_free_space(a, b, r, t, fitness)))
    return r[best], t[best]


def main(seed: int, count: int) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    unpolished = PoseEstimator.pretrained(polish_config=None)
    polished = PoseEstimator.pretrained()
    meshes = default_object_split()[1].meshes
    maker = PairMaker("partial", 0.01, ViewConfig())
    rotations = rotations_in_bin(45, 180, count, rng)
    random_8 = random_rotations(8, np.random.default_rng(0))
    random_64 = random_rotations(64, np.random.default_rng(0))
    names = ("hybrid", "flips of b", "flips of a and b", "flips of a and b + 8 random", "64 random")
    errors: dict[str, list[float]] = {name: [] for name in names}
    seconds = dict.fromkeys(names, 0.0)
    for i, truth in enumerate(rotations):
        (a, b), _ = maker.pair(meshes[i % len(meshes)], truth, rng)
        try:
            na, nb = unpolished._prepare(a, b)
        except ValueError:  # refused as degenerate
            continue
        start = time.process_time()
        rotation, translation = (x[0] for x in unpolished._cascade([(na, nb)]))
        seconds["hybrid"] += time.process_time() - start
        flips_b = [flip @ rotation for flip in principal_flips(nb)]
        flips_a = [rotation @ flip for flip in principal_flips(na)]
        candidates = {
            "hybrid": None,
            "flips of b": flips_b,
            "flips of a and b": flips_b + flips_a,
            "flips of a and b + 8 random": flips_b + flips_a + list(random_8),
            "64 random": list(random_64),
        }
        for name, extra in candidates.items():
            r, t = rotation, translation
            if extra is not None:
                start = time.process_time()
                pose = (rotation, translation)
                r, t = best_by_free_space(unpolished, na, nb, *pose, np.array(extra))
                seconds[name] += time.process_time() - start
            final = polished._polish([(na, nb)], r[None], t[None])[0]
            errors[name].append(float(np.rad2deg(angular_distance(final, truth[None]))[0]))
    for name in names:
        e = np.array(errors[name])
        print(
            f"seed {seed} | {name} | within 5 deg {np.mean(e < 5):.1%} | "
            f"within 10 deg {np.mean(e < 10):.1%} | median {np.median(e):.1f} deg | "
            f"{1e3 * seconds[name] / len(e):.1f} ms CPU per pair"
        )


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
