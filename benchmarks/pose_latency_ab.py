"""Latency and answers of this checkout's PoseEstimator against an earlier commit's, in one process.

The baseline commit's ``sb3_cher`` package is extracted with ``git archive`` into a temporary folder and
imported under another name (``sb3_cher_baseline``: its absolute imports are rewritten), so both code
versions run side by side on the same weights (this checkout's shipped file) and the same pairs: the
tracking regime (a freshly drawn satellite per pair, 0.5-3.0 rad/s, one frame interval apart) and
uniform random rotations of the unseen test objects, partial views, as ``benchmarks/pose_estimation.py``
draws its latency pairs. Every round times ``method="hybrid"`` and ``method="network"`` of both versions
on one pair, batch 1, one torch thread, so drifts of a shared machine's speed hit both alike. Reports the
median CPU time per call (this thread's CPU time; wall time includes waiting for other jobs), the ratio
baseline / this checkout, and the largest angle between the two versions' answers on each pair.

    OMP_NUM_THREADS=1 python benchmarks/pose_latency_ab.py --baseline 3f898a3 [--output OUT.md]
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from pose_estimation import SPIN_SPEEDS, latency_regimes  # benchmarks/ is the script's folder, on sys.path

from sb3_cher.perception import PoseEstimator
from sb3_cher.perception.estimator import pretrained_weights_path
from sb3_cher.perception.objects import default_object_split

REPOSITORY = Path(__file__).resolve().parent.parent
BASELINE_PACKAGE = "sb3_cher_baseline"


def import_baseline(commit: str, folder: Path):
    """The ``sb3_cher`` package of ``commit``, importable as :data:`BASELINE_PACKAGE` (its
    ``PoseEstimator`` class is returned)."""
    archive = subprocess.run(
        ["git", "-C", str(REPOSITORY), "archive", "--format=tar", commit, "sb3_cher"],
        check=True,
        capture_output=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    package = folder / BASELINE_PACKAGE
    (folder / "sb3_cher").rename(package)
    # Only perception (and common) are timed: the top-level __init__ would register the environments,
    # which live outside the sb3_cher folder in the repository.
    (package / "__init__.py").write_text(
        '"""sb3_cher of the baseline commit: perception and common only."""\n'
    )
    # Rewrite the imports only (strings such as the weights format "sb3_cher.pose_estimator/1" stay).
    pattern = re.compile(r"^(\s*)(from|import) sb3_cher\b", re.MULTILINE)
    for path in package.rglob("*.py"):
        text = pattern.sub(rf"\1\2 {BASELINE_PACKAGE}", path.read_text())
        path.write_text(
            text.replace('files("sb3_cher.pretrained")', f'files("{BASELINE_PACKAGE}.pretrained")')
        )
    sys.path.insert(0, str(folder))
    estimator = importlib.import_module(f"{BASELINE_PACKAGE}.perception.estimator")
    return estimator.PoseEstimator


def git(*args: str) -> str:
    """``git -C REPOSITORY *args``'s output, stripped."""
    return subprocess.run(
        ["git", "-C", str(REPOSITORY), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


def checkout_versions(baseline: str) -> tuple[str, str, bool]:
    """The baseline's and this checkout's short commits, and whether sb3_cher/perception has uncommitted
    changes."""
    return (
        git("rev-parse", "--short", baseline),
        git("rev-parse", "--short", "HEAD"),
        bool(git("status", "--porcelain", "sb3_cher/perception")),
    )


def provenance_lines(script: str, baseline_commit: str, head: str, dirty: bool, rest: str) -> list[str]:
    """A result page's command line and date line (the date line ends with ``rest``)."""
    return [
        f"Command: `OMP_NUM_THREADS=1 python benchmarks/{script} {' '.join(sys.argv[1:])}`  ",
        f"Date (UTC): {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M')}; baseline {baseline_commit}, "
        f"this checkout {head}{' with uncommitted changes in sb3_cher/perception' if dirty else ''}; {rest}",
    ]


def angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    """Angle between two rotations in degrees, accurate for tiny angles (from the skew part)."""
    relative = np.asarray(r1, dtype=np.float64) @ np.asarray(r2, dtype=np.float64).T
    skew = np.array(
        [relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]]
    )
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(skew), 0.5 * (np.trace(relative) - 1.0))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the commit to compare with (any git revision)")
    parser.add_argument("--rounds", type=int, default=2, help="passes over the 64 pairs of each regime")
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--noise", type=float, default=0.01)
    parser.add_argument("--output", type=Path, default=None, help="also write the tables to this .md file")
    args = parser.parse_args()
    if args.rounds < 1:
        raise ValueError(f"--rounds must be positive, got {args.rounds}")
    torch.set_num_threads(1)
    baseline_commit, head, dirty = checkout_versions(args.baseline)
    with tempfile.TemporaryDirectory() as folder:
        BaselineEstimator = import_baseline(args.baseline, Path(folder))
        rng = np.random.default_rng(args.seed)
        _, test_objects = default_object_split()
        regimes = latency_regimes(test_objects.meshes, args.noise, rng, views="partial", speeds=SPIN_SPEEDS)
        current = PoseEstimator.pretrained(method="network")
        # The same weights file for both versions (this checkout's), so only the code differs.
        baseline = BaselineEstimator.pretrained(method="network", path=pretrained_weights_path())
        estimators = {
            ("baseline", "hybrid"): BaselineEstimator(method="hybrid", model=baseline.model),
            ("baseline", "network"): baseline,
            ("this checkout", "hybrid"): PoseEstimator(method="hybrid", model=current.model),
            ("this checkout", "network"): current,
        }
        lines = [
            "| regime | method | baseline CPU ms | this checkout CPU ms | baseline / this | "
            "baseline wall ms | this checkout wall ms | largest angle between the answers (deg) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        load_before = os.getloadavg()[0]
        for regime, pairs in regimes.items():
            for estimator in estimators.values():  # warm-up: numba compiles or loads its cache
                estimator.relative_rotation(*pairs[0])
            cpu = {key: [] for key in estimators}
            wall = {key: [] for key in estimators}
            answers: dict[tuple[str, str], list[np.ndarray]] = {key: [] for key in estimators}
            for round_ in range(args.rounds):
                for pair in pairs:
                    for key, estimator in estimators.items():
                        start_wall, start_cpu = time.perf_counter(), time.thread_time()
                        rotation = estimator.relative_rotation(*pair)
                        cpu[key].append(1e3 * (time.thread_time() - start_cpu))
                        wall[key].append(1e3 * (time.perf_counter() - start_wall))
                        if round_ == 0:
                            answers[key].append(rotation)
            for method in ("hybrid", "network"):
                old, new = ("baseline", method), ("this checkout", method)
                old_cpu, new_cpu = float(np.median(cpu[old])), float(np.median(cpu[new]))
                largest = max(angle_deg(r1, r2) for r1, r2 in zip(answers[old], answers[new]))
                lines.append(
                    f"| {regime} | {method} | {old_cpu:.2f} | {new_cpu:.2f} | {old_cpu / new_cpu:.2f} | "
                    f"{float(np.median(wall[old])):.2f} | {float(np.median(wall[new])):.2f} | {largest:.2g} |"
                )
                print(lines[-1], flush=True)
        load_after = os.getloadavg()[0]
    pairs_per_regime = len(next(iter(regimes.values())))
    header = [
        "# Pose-estimator latency: a baseline commit against this checkout, one process",
        "",
        "Both code versions on the same weights and pairs, timed round-robin (see the script's docstring). "
        "CPU = this thread's CPU time, wall = elapsed time; the last column is the largest angle between the "
        "two versions' rotations over the regime's pairs.",
        "",
        *provenance_lines(
            "pose_latency_ab.py",
            baseline_commit,
            head,
            dirty,
            f"torch {torch.__version__}, 1 torch thread; 1-min load average {load_before:.1f} before, "
            f"{load_after:.1f} after, on {os.cpu_count()} cores.  ",
        ),
        f"Batch 1, medians over {args.rounds} x {pairs_per_regime} calls per regime and version, "
        "round-robin.",
        "",
    ]
    print("\n".join(header))
    if args.output is not None:
        args.output.write_text("\n".join(header + lines) + "\n")


if __name__ == "__main__":
    main()
