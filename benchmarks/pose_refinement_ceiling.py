"""How close the hybrid comes to what its own refinement allows: the ceiling of its last stages.

For each seed, the benchmark's partial-view pairs of one magnitude bin (``benchmarks/pose_estimation.py``'s
``PairMaker`` and ``rotations_in_bin``, the unseen objects cycled, 1 % range noise) and, per pair, the share
within 5 deg and the median error of

- ``hybrid, no polish``: ``PoseEstimator.pretrained(polish_config=None)``;
- ``hybrid``: ``PoseEstimator.pretrained()`` (with the polish,
  :data:`~sb3_cher.perception.estimator.POLISH_REFINEMENT`);
- ``from truth: refinement``: the hybrid's refinement (:data:`~sb3_cher.perception.estimator.FAST_REFINEMENT`)
  started at the true rotation *and* the true translation;
- ``from truth: refinement + polish``: the same, then the polish, as the hybrid's last two stages run.

The last two are what no global stage can beat: if the refinement's optimum lies away from the truth, the
hybrid's answer does too. The mug's pairs (a turn about its own axis is pinned only by the handle) are
counted apart.

Run::

    OMP_NUM_THREADS=1 python benchmarks/pose_refinement_ceiling.py --seeds 4242 4243 777 778 --pairs 200

(2-3 min per seed on a 2-core CPU). Prints a Markdown table; ``--output FILE`` also writes it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_estimation import PairMaker  # noqa: E402  (the benchmark's own pairs)

from sb3_cher.perception import PoseEstimator, angular_distance  # noqa: E402
from sb3_cher.perception.benchmark_pairs import rotations_in_bin  # noqa: E402
from sb3_cher.perception.estimator import FAST_REFINEMENT, POLISH_REFINEMENT  # noqa: E402
from sb3_cher.perception.objects import default_object_split  # noqa: E402

COLUMNS = ("hybrid, no polish", "hybrid", "from truth: refinement", "from truth: refinement + polish")


def errors_for_seed(seed: int, count: int, low: float, high: float, noise: float) -> tuple[dict, np.ndarray]:
    """Per-pair errors (deg) of every column for one seed, and which pairs show the mug."""
    rng = np.random.default_rng(seed)
    polished = PoseEstimator.pretrained()
    plain = PoseEstimator(method="hybrid", model=polished.model, polish_config=None)
    meshes = default_object_split()[1].meshes
    maker = PairMaker("partial", noise)
    rotations = rotations_in_bin(low, high, count, rng)
    errors: dict[str, list[float]] = {c: [] for c in COLUMNS}
    mug = np.array([meshes[i % len(meshes)].name == "mug" for i in range(count)])
    for i, truth in enumerate(rotations):
        (a, b), _ = maker.pair(meshes[i % len(meshes)], truth, rng)
        view = maker.last_truth
        na, nb, centroid_a, centroid_b, scale = polished._prepare_scaled(a, b)
        # The pair's true translation (in the units of the clouds handed over) in the estimator's own
        # normalised frame: b' = R a' + (R c_a + t - c_b) / scale.
        shift = ((truth @ centroid_a + view.translation - centroid_b) / scale)[None]
        pair = [(na, nb)]
        refined, translation, _, _ = polished._symmetric_icp(pair, truth[None], FAST_REFINEMENT, shift)
        final, _, _, _ = polished._symmetric_icp(pair, refined, POLISH_REFINEMENT, translation)
        answers = (plain.relative_rotation(a, b), polished.relative_rotation(a, b), refined[0], final[0])
        for column, answer in zip(COLUMNS, answers):
            errors[column].append(float(np.rad2deg(angular_distance(answer[None], truth[None]))[0]))
    return {c: np.array(e) for c, e in errors.items()}, mug


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[4242, 4243, 777, 778])
    parser.add_argument("--pairs", type=int, default=200, help="pairs per seed")
    parser.add_argument("--bin", type=float, nargs=2, default=[10.0, 45.0], metavar=("LOW", "HIGH"))
    parser.add_argument("--noise", type=float, default=0.01, help="range noise, RMS radii")
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.pairs < 1 or not 0 <= args.bin[0] < args.bin[1] <= 180:
        raise ValueError(f"need --pairs >= 1 and 0 <= LOW < HIGH <= 180, got {args.pairs} and {args.bin}")
    torch.set_num_threads(1)
    low, high = args.bin
    lines = [
        f"Pairs of {low:.0f}-{high:.0f} deg, {args.pairs} per seed, partial views, noise {args.noise}: share "
        "within 5 deg / median (deg); in brackets, the mug's pairs within 5 deg.",
        "",
        "| seed | " + " | ".join(COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for seed in args.seeds:
        errors, mug = errors_for_seed(seed, args.pairs, low, high, args.noise)
        cells = [
            f"{(e <= 5).mean():.1%} / {np.median(e):.2f} ({(e[mug] <= 5).sum()} of {mug.sum()})"
            for e in errors.values()
        ]
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.output is not None:
        args.output.write_text(text)


if __name__ == "__main__":
    main()
