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

With ``--global-starts N`` (for the large rotations, ``--bin 45 180``) two more columns ask what any global
search that picks its answer by the fit could reach: the refinement from ``N`` fixed starting rotations
(uniform over SO(3), seed 0), the one with the highest fitness (then the lowest inlier RMSE) kept
(``best fit of N starts``), and the share of pairs where the refinement from the truth fits at least as well
as that best start (``truth fits best``, no error: a share of the pairs). Where the truth does not fit best,
a search by fit picks a wrong pose however many starts it tries. ``best by fit and free space of N starts``
picks among the same refinements by the hybrid's global-search score (fitness minus
:data:`~sb3_cher.perception.free_space.FREE_SPACE_WEIGHT` times the free-space violations,
:mod:`sb3_cher.perception.free_space`), and ``any of N starts`` is the nearest of the refinements to the
truth: what any choice among them could reach.

Run::

    OMP_NUM_THREADS=1 python benchmarks/pose_refinement_ceiling.py --seeds 4242 4243 777 778 --pairs 200
    OMP_NUM_THREADS=1 python benchmarks/pose_refinement_ceiling.py --bin 45 180 --global-starts 256

(under a minute per seed on a 2-core CPU). ``--points`` and ``--grid`` change the views (the benchmark's:
128 points from a 28 x 28 ray grid). Prints a Markdown table; ``--output FILE`` also writes it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_estimation import POINTS_PER_FRAME, PairMaker  # noqa: E402  (the benchmark's own pairs)

from sb3_cher.common.so3 import random_rotations  # noqa: E402
from sb3_cher.perception import PoseEstimator, angular_distance  # noqa: E402
from sb3_cher.perception.benchmark_pairs import rotations_in_bin  # noqa: E402
from sb3_cher.perception.estimator import FAST_REFINEMENT, POLISH_REFINEMENT  # noqa: E402
from sb3_cher.perception.free_space import fit_and_free_space  # noqa: E402
from sb3_cher.perception.icp import batched_symmetric_icp  # noqa: E402
from sb3_cher.perception.objects import default_object_split  # noqa: E402
from sb3_cher.perception.views import ViewConfig  # noqa: E402

COLUMNS = ("hybrid, no polish", "hybrid", "from truth: refinement", "from truth: refinement + polish")
GLOBAL_COLUMNS = (
    "best fit of N starts",
    "truth fits best",
    "best by fit and free space of N starts",
    "any of N starts",
)


def columns_for(global_starts: int) -> tuple[str, ...]:
    """The columns of a run: :data:`COLUMNS`, and :data:`GLOBAL_COLUMNS` with ``global_starts``."""
    return COLUMNS + (GLOBAL_COLUMNS if global_starts else ())


def best_of_starts(
    na: np.ndarray, nb: np.ndarray, starts: np.ndarray
) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """The refinement (:data:`FAST_REFINEMENT`, the centroids aligned) of one normalised pair from every
    rotation of ``starts`` ``(N, 3, 3)``: the best-fitting rotation (highest fitness, then lowest inlier
    RMSE), its fitness and RMSE, the best rotation by fit and free space (``fitness -``
    :data:`~sb3_cher.perception.free_space.FREE_SPACE_WEIGHT` ``* violations``, the hybrid's global search),
    and every refined rotation ``(N, 3, 3)``."""
    count = len(starts)
    rotations, translations, fitness, rmse = batched_symmetric_icp(
        np.repeat(na[None], count, 0), np.repeat(nb[None], count, 0), starts, FAST_REFINEMENT
    )
    best = np.lexsort((rmse, -fitness))[0]
    try:
        score = fit_and_free_space(na, nb, rotations, translations, fitness)
    except ValueError:
        score = fitness  # not two views from one sensor by the normals: the pick of the fit alone
    by_free_space = int(np.argmax(score))
    return rotations[best], float(fitness[best]), float(rmse[best]), rotations[by_free_space], rotations


def errors_for_seed(
    seed: int,
    count: int,
    low: float,
    high: float,
    noise: float,
    points: int,
    grid: int,
    global_starts: int = 0,
) -> tuple[dict, np.ndarray, int]:
    """Per-pair errors (deg) of every column for one seed (``points`` per view from a ``grid`` x ``grid`` ray
    grid), which pairs show the mug, and how many pairs the estimator refused as degenerate (a view of one
    flat, round face; left out of every column). With ``global_starts``, also :data:`GLOBAL_COLUMNS`
    (``truth fits best`` as 1.0 / 0.0 per pair)."""
    rng = np.random.default_rng(seed)
    polished = PoseEstimator.pretrained()
    plain = PoseEstimator(method="hybrid", model=polished.model, polish_config=None)
    meshes = default_object_split()[1].meshes
    maker = PairMaker("partial", noise, ViewConfig(grid=grid), points_per_frame=points)
    rotations = rotations_in_bin(low, high, count, rng)
    columns = columns_for(global_starts)
    errors: dict[str, list[float]] = {c: [] for c in columns}
    starts = random_rotations(global_starts, np.random.default_rng(0)) if global_starts else None
    mug, refused = [], 0
    for i, truth in enumerate(rotations):
        (a, b), _ = maker.pair(meshes[i % len(meshes)], truth, rng)
        view = maker.last_truth
        try:
            na, nb, centroid_a, centroid_b, scale = polished._prepare_scaled(a, b)
        except ValueError as error:
            if "degenerate" not in str(error):
                raise
            refused += 1
            continue
        mug.append(meshes[i % len(meshes)].name == "mug")
        # The pair's true translation (in the units of the clouds handed over) in the estimator's own
        # normalised frame: b' = R a' + (R c_a + t - c_b) / scale.
        shift = ((truth @ centroid_a + view.translation - centroid_b) / scale)[None]
        pair = [(na, nb)]
        refined, translation, truth_fitness, truth_rmse = polished._symmetric_icp(
            pair, truth[None], FAST_REFINEMENT, shift
        )
        final, _, _, _ = polished._symmetric_icp(pair, refined, POLISH_REFINEMENT, translation)
        answers = [plain.relative_rotation(a, b), polished.relative_rotation(a, b), refined[0], final[0]]
        if starts is not None:
            best, fitness, rmse, by_free_space, refined_starts = best_of_starts(na, nb, starts)
            answers += [best, None, by_free_space]
        for column, answer in zip(columns, answers):
            if answer is not None:
                errors[column].append(float(np.rad2deg(angular_distance(answer[None], truth[None]))[0]))
        if starts is not None:
            truth_wins = (truth_fitness[0], -truth_rmse[0]) >= (fitness, -rmse)
            errors["truth fits best"].append(float(truth_wins))
            nearest = np.rad2deg(angular_distance(refined_starts, np.repeat(truth[None], len(starts), 0)))
            errors["any of N starts"].append(float(nearest.min()))
    return {c: np.array(e) for c, e in errors.items()}, np.array(mug), refused


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[4242, 4243, 777, 778])
    parser.add_argument("--pairs", type=int, default=200, help="pairs per seed")
    parser.add_argument("--bin", type=float, nargs=2, default=[10.0, 45.0], metavar=("LOW", "HIGH"))
    parser.add_argument("--noise", type=float, default=0.01, help="range noise, RMS radii")
    parser.add_argument("--points", type=int, default=POINTS_PER_FRAME, help="points per view (128)")
    parser.add_argument("--grid", type=int, default=ViewConfig().grid, help="rays per side of the grid (28)")
    parser.add_argument(
        "--global-starts", type=int, default=0, help="starts of the search by fit (0: no such columns)"
    )
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.pairs < 1 or not 0 <= args.bin[0] < args.bin[1] <= 180:
        raise ValueError(f"need --pairs >= 1 and 0 <= LOW < HIGH <= 180, got {args.pairs} and {args.bin}")
    if args.points < 16 or args.grid < 4 or args.global_starts < 0:
        raise ValueError(
            f"need --points >= 16, --grid >= 4 and --global-starts >= 0, got {args.points}, {args.grid} "
            f"and {args.global_starts}"
        )
    columns = columns_for(args.global_starts)
    torch.set_num_threads(1)
    low, high = args.bin
    lines = [
        f"Pairs of {low:.0f}-{high:.0f} deg, {args.pairs} per seed, partial views ({args.points} points per "
        f"view, a {args.grid} x {args.grid} ray grid), noise {args.noise}: share within 5 deg / median "
        "(deg); in brackets, the mug's pairs within 5 deg.",
        "",
        "| seed | refused as degenerate | "
        + " | ".join(c.replace("N", str(args.global_starts)) for c in columns)
        + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for seed in args.seeds:
        views = (args.noise, args.points, args.grid)
        errors, mug, refused = errors_for_seed(seed, args.pairs, low, high, *views, args.global_starts)
        cells = [f"{refused}"] + [
            f"{e.mean():.1%}"
            if column == "truth fits best"
            else f"{(e <= 5).mean():.1%} / {np.median(e):.2f} ({(e[mug] <= 5).sum()} of {mug.sum()})"
            for column, e in errors.items()
        ]
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.output is not None:
        args.output.write_text(text)


if __name__ == "__main__":
    main()
