"""One episode of the tracking experiment, alone.

The experiment's own episode code (``_run_cells``) and LiDAR, action scale 0.45, horizon 1, 200 steps; prints
the episode's mean e1 + e2 after convergence, the tracker's counters and, per step of a window, e1 + e2 and
the orientation error of the estimate.

Usage: ``python one_episode.py SEED SPIN_RATE [ROTATION_SOURCE [TRACKER_KWARGS_JSON]] [--window FIRST LAST]``
(from the repository root with ``PYTHONPATH=.``, or with the package installed).
"""

from __future__ import annotations

import argparse
import json

import torch
from tqdm import tqdm

from sb3_cher.experiments.tracking import EXPERIMENT_LIDAR, _run_cells
from sb3_cher.tracking.runner import episode_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seed", type=int)
    parser.add_argument("spin_rate", type=float)
    parser.add_argument("rotation_source", nargs="?", default="estimator")
    parser.add_argument("tracker_kwargs", nargs="?", type=json.loads, default=None)
    parser.add_argument("--window", type=int, nargs=2, default=[22, 36], metavar=("FIRST", "LAST"))
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the experiment
    env_kwargs = {"scan": "lidar", "lidar_config": dict(EXPERIMENT_LIDAR)}
    if args.tracker_kwargs:
        env_kwargs["tracker_kwargs"] = args.tracker_kwargs
    traces = _run_cells(
        "cher",
        (0.45, 1),
        args.rotation_source,
        [args.spin_rate],
        [args.seed],
        200,
        tqdm(disable=True),
        env_kwargs,
    )
    trace = traces[args.spin_rate][0]
    metrics = episode_metrics(trace)
    print(
        f"mean e1 + e2 after convergence {metrics['mean_after']:.4f} m, T_B {metrics['T_B']:.2f} s, "
        f"{trace.counters}"
    )
    for step in range(*args.window):
        print(
            f"step {step}: e1 + e2 {trace.error_sum[step]:.3f} m, "
            f"orientation error {trace.orientation_error_deg[step]:.2f} deg"
        )


if __name__ == "__main__":
    main()
