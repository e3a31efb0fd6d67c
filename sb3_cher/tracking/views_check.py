"""The tracker alone on LiDAR views of the spinning satellite: ``python -m sb3_cher.tracking.views_check``.

No robot and no policy: the satellite of the tracking env (its centre and nominal axis, rounded) spins
in front of a LiDAR at the origin (the robot's base), and a :class:`~sb3_cher.tracking.TargetTracker`
follows it from the scans. Printed per run: the mean and worst orientation error and the mean error of
the two filtered targets (``e1 + e2`` of a perfect controller) over the second half, the centre's
error off the spin axis, the time per step and the tracker's counters. This is the check the
tracker's settings (keyframe spacing, LiDAR grid, reference) were chosen on; its seeds are none of
the tracking experiment's.

Example::

    python -m sb3_cher.tracking.views_check --rates 3.0 --seeds 0 1 --lidar '{"ray_budget": 2000}'
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_cher.common.so3 import log_map
from sb3_cher.tracking.spinning_object import SpinningObject
from sb3_cher.tracking.tracker import TargetTracker

DT = 0.05
#: About the tracking env's satellite: its centre (m) and nominal spin axis.
CENTER = np.array([0.93, 0.0, 0.46])
AXIS = np.array([0.19, 1.0, 0.0]) / np.linalg.norm([0.19, 1.0, 0.0])
#: Distance of each grasp plate's outer face from the centre along the axis (m).
AXIAL_OFFSET = 0.675


def run(
    rate: float,
    seed: int,
    estimator: Any,
    lidar_config: dict[str, Any] | None,
    steps: int = 200,
    tracker_kwargs: dict[str, Any] | None = None,
    global_estimator: Any = None,
) -> dict[str, Any]:
    """Track one episode; the figures listed in the module docstring."""
    from sb3_cher.envs.sensors.lidar import LidarSensor, ScanDropout

    rng = np.random.default_rng(seed)
    obj = SpinningObject.satellite(
        CENTER, AXIS, rate, target_axial_offset=AXIAL_OFFSET, initial_angle=rng.uniform(0, 2 * np.pi)
    )
    sensor = LidarSensor(lidar_config, obj.boxes, CENTER)
    base = (np.zeros(3), np.eye(3))
    viewpoint = sensor.world_pose(*base)[0]

    def scan(t: float) -> np.ndarray | None:
        try:
            return sensor.scan(*base, obj.center, obj.orientation(t), rng)
        except ScanDropout:
            return None

    try:
        tracker = TargetTracker(
            estimator, DT, global_estimator=global_estimator, **dict(tracker_kwargs or {})
        )
        first = scan(0.0)
        tracker.reset(first, obj.target_positions(0.0), 0.0)
        rotation_errors, target_errors = [], []
        start = time.perf_counter()
        for k in range(1, steps + 1):
            t = k * DT
            tracker.update(scan(t), t, viewpoint=viewpoint)
            if tracker.ready:
                truth = obj.relative_rotation(0.0, t)
                rotation_errors.append(np.degrees(np.linalg.norm(log_map(tracker.orientation @ truth.T))))
                targets = tracker.predictor.predict(0)
                target_errors.append(np.linalg.norm(targets - obj.target_positions(t), axis=1).sum())
        elapsed = time.perf_counter() - start
    finally:
        sensor.close()
    half = len(rotation_errors) // 2
    offset = tracker.center - obj.center
    return {
        "rate": rate,
        "seed": seed,
        "points_first_scan": len(first),
        "orientation_mean_deg": float(np.mean(rotation_errors[half:])),
        "orientation_max_deg": float(np.max(rotation_errors)),
        "targets_mean_m": float(np.mean(target_errors[half:])),
        "center_off_axis_m": float(np.linalg.norm(offset - (offset @ obj.axis) * obj.axis)),
        "ms_per_step": 1000 * elapsed / steps,
        **tracker.counters(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the check; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_cher.tracking.views_check", description=__doc__)
    parser.add_argument("--rates", type=float, nargs="+", default=[3.0], help="spin rates (rad/s)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of the phase and noise")
    parser.add_argument("--steps", type=int, default=200, help="control steps of 0.05 s")
    parser.add_argument("--lidar", type=json.loads, default=None, help="LidarConfig fields as JSON")
    parser.add_argument("--tracker", type=json.loads, default=None, help="TargetTracker arguments as JSON")
    parser.add_argument(
        "--estimator", default="hybrid", choices=("hybrid", "symmetric_icp"), help="PoseEstimator method"
    )
    args = parser.parse_args(None if argv is None else list(argv))
    if args.steps < 10:
        raise ValueError(f"--steps must be at least 10, got {args.steps}")
    import torch

    from sb3_cher.perception.estimator import PoseEstimator

    torch.set_num_threads(1)
    if args.estimator == "hybrid":
        estimator = PoseEstimator.pretrained(method="hybrid")
        network_first = PoseEstimator(method="hybrid", model=estimator.model, cascade_fitness=None)
    else:
        estimator, network_first = PoseEstimator(method="symmetric_icp"), None
    print(f"lidar={json.dumps(args.lidar)} tracker={json.dumps(args.tracker)} estimator={args.estimator}")
    for rate in args.rates:
        for seed in args.seeds:
            row = run(rate, seed, estimator, args.lidar, args.steps, args.tracker, network_first)
            print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
