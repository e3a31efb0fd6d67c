"""Per-step diagnostics of one episode of the tracking experiment, against the simulator's truth.

For each step of a window: what the predictor did, its orientation error split along and across the true spin
axis, whether a keyframe was added, the centre estimate's error, and the registration the tracker used (its
reference keyframe and that keyframe's error, fitness, the registration's own error along / across the axis,
its rotation information about the axis and the information's eigenvalues). The truth is read here only; the
tracker never sees it.

Usage: ``python step_diagnostics.py SEED SPIN_RATE [TRACKER_KWARGS_JSON [FIRST LAST]]`` (from the repository
root with ``PYTHONPATH=.``), e.g. ``... 41004 3.0 '{}' 0 40``.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
from tqdm import tqdm

import sb3_cher.experiments.tracking as experiment
from sb3_cher.common.so3 import log_map
from sb3_cher.tracking import tracker as tracker_module
from sb3_cher.tracking.runner import episode_metrics

ENV: dict = {}
ROWS: list[str] = []
_update = tracker_module.TargetTracker.update
_register = tracker_module.TargetTracker._register
_make_env = experiment.make_tracking_env


def _split(error: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """An error rotation vector's part along ``axis`` and the size of the rest (deg)."""
    along = float(error @ axis)
    return float(np.degrees(along)), float(np.degrees(np.linalg.norm(error - along * axis)))


def register(self, estimator, reference, cloud, init, viewpoint):
    result = _register(self, estimator, reference, cloud, init, viewpoint)
    self._diagnosed = (reference, result)
    return result


def update(self, scan, t, viewpoint=None, observed_points=None):
    env = ENV["env"]
    keyframes = len(self._keyframes)
    self._diagnosed = None
    step = _update(self, scan, t, viewpoint, observed_points)
    truth = env.object.relative_rotation(0.0, t)
    axis = env.object.axis * np.sign(env.object.spin_rate or 1.0)
    along, across = _split(log_map(self.predictor.orientation @ truth.T), axis)
    centre = np.linalg.norm(self.center - env.object.center)
    line = (
        f"{round(t / self.dt):3d} {step.status:9s} err along {along:+6.2f} across {across:5.2f} "
        f"{'NEWKEY' if len(self._keyframes) > keyframes else '      '} centre off {centre:.3f} m"
    )
    if self._diagnosed is not None:
        reference, result = self._diagnosed
        index = next((i for i, k in enumerate(self._keyframes) if k is reference), -1)
        key_truth = env.object.relative_rotation(0.0, reference.time)
        key_error = np.degrees(np.linalg.norm(log_map(reference.orientation @ key_truth.T)))
        own_along, own_across = _split(
            log_map(np.asarray(result.rotation) @ reference.orientation @ truth.T), axis
        )
        information = getattr(result, "rotation_information", None)
        about_axis, values = float("nan"), [float("nan")] * 3
        if information is not None:
            about_axis, values = float(axis @ information @ axis), np.linalg.eigvalsh(information)
        fitness = getattr(result, "fitness", np.nan)
        line += (
            f" | key {index} (t={reference.time:.2f}, err {key_error:.2f}) fit {fitness:.2f}"
            f" est err along {own_along:+.2f} across {own_across:.2f} I_axis {about_axis:.0f}"
            f" eig {values[0]:.0f}/{values[1]:.0f}/{values[2]:.0f}"
        )
    ROWS.append((round(t / self.dt), line))
    return step


def make_env(*args, **kwargs):
    env = _make_env(*args, **kwargs)
    ENV["env"] = getattr(env, "unwrapped", env)
    return env


def main() -> None:
    seed, rate = int(sys.argv[1]), float(sys.argv[2])
    tracker_kwargs = json.loads(sys.argv[3]) if len(sys.argv) > 3 else None
    first, last = (int(sys.argv[4]), int(sys.argv[5])) if len(sys.argv) > 5 else (0, 60)
    torch.set_num_threads(1)  # as the experiment
    tracker_module.TargetTracker.update = update
    tracker_module.TargetTracker._register = register
    experiment.make_tracking_env = make_env
    env_kwargs = {"scan": "lidar", "lidar_config": dict(experiment.EXPERIMENT_LIDAR)}
    if tracker_kwargs:
        env_kwargs["tracker_kwargs"] = tracker_kwargs
    traces = experiment._run_cells(
        "cher", (0.45, 1), "estimator", [rate], [seed], 200, tqdm(disable=True), env_kwargs
    )
    trace = traces[rate][0]
    print(f"mean e1 + e2 after convergence {episode_metrics(trace)['mean_after']:.4f} m, {trace.counters}")
    for step, line in ROWS:
        if first <= step < last:
            print(line)


if __name__ == "__main__":
    main()
