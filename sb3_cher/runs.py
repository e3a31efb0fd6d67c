"""Reading the learning curves of an rl-zoo training run.

A run folder made by ``sb3-cher train`` (rl_zoo3) holds ``0.monitor.csv`` (one row per training
episode: return, length, wall time since start, and the ``info_keywords`` of the config, e.g.
``is_success``, ``cost``, ``e1``, ``e2``) and, with ``--eval-freq``, ``evaluations.npz``
(``timesteps``, ``results``, ``successes`` of each evaluation).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_cher.common.figures import pyplot, save_figure


@dataclass
class RunCurves:
    """Learning curves of one run.

    :ivar episode_steps: cumulative env steps at the end of each training episode.
    :ivar episode_wall_s: wall time (s since the start) at the end of each training episode.
    :ivar episode_values: per-episode monitor columns (``r``, ``is_success``, ``e1``, ...).
    :ivar eval_steps: env steps of each evaluation.
    :ivar eval_success: success rate of each evaluation.
    """

    episode_steps: np.ndarray
    episode_wall_s: np.ndarray
    episode_values: dict[str, np.ndarray]
    eval_steps: np.ndarray
    eval_success: np.ndarray

    def wall_time_at(self, steps: np.ndarray | float) -> np.ndarray:
        """Wall time (s) at which training had done ``steps`` env steps (interpolated on episodes)."""
        if len(self.episode_steps) == 0:
            return np.full(np.shape(steps), np.nan)
        return np.interp(steps, np.r_[0, self.episode_steps], np.r_[0, self.episode_wall_s])

    def first_reaching(self, success_rate: float) -> tuple[float, float] | None:
        """``(env steps, wall s)`` of the first evaluation with success >= ``success_rate``, else None."""
        return self.first_sustained(success_rate, evaluations=1)

    def first_sustained(self, success_rate: float, evaluations: int = 2) -> tuple[float, float] | None:
        """``(env steps, wall s)`` of the first evaluation that ends a run of ``evaluations`` consecutive
        evaluations with success >= ``success_rate`` (a target that one lucky evaluation does not meet),
        else None."""
        if evaluations < 1:
            raise ValueError(f"evaluations must be >= 1, got {evaluations}")
        run = 0
        for index, success in enumerate(self.eval_success):
            run = run + 1 if success >= success_rate else 0
            if run >= evaluations:
                steps = float(self.eval_steps[index])
                return steps, float(self.wall_time_at(steps))
        return None


def read_monitor(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read an SB3 ``monitor.csv``: cumulative steps, wall times and all numeric columns.

    :raises ValueError: naming the file when it is not an SB3 monitor file (no JSON header line, or
        no ``r``, ``l``, ``t`` columns).
    """
    with open(path) as f:
        first = f.readline()  # {"t_start": ..., "env_id": ...} after a '#'
        try:
            header = json.loads(first.lstrip("#"))
        except json.JSONDecodeError:
            header = None
        if not first.startswith("#") or not isinstance(header, dict):
            raise ValueError(f"{path} is not an SB3 monitor file: its first line is not '#' + JSON")
        reader = csv.DictReader(f)
        missing = sorted({"r", "l", "t"} - set(reader.fieldnames or []))
        if missing:
            raise ValueError(f"{path} is not an SB3 monitor file: it has no column(s) {missing}")
        rows = list(reader)
    columns: dict[str, np.ndarray] = {}
    for key in rows[0] if rows else []:
        try:
            columns[key] = np.array([float(row[key]) for row in rows])
        except ValueError:
            continue  # non-numeric column
    if not rows:
        return np.zeros(0), np.zeros(0), {}
    return np.cumsum(columns["l"]), columns["t"], columns


def read_run(run_dir: str | Path) -> RunCurves:
    """Read the curves of a run folder (see the module docstring)."""
    run_dir = Path(run_dir)
    monitors = sorted(run_dir.glob("*monitor.csv"))
    if not monitors:
        raise FileNotFoundError(f"no monitor.csv in {run_dir}")
    steps, wall, values = read_monitor(monitors[0])
    if len(monitors) > 1:  # several training envs: their episodes interleave in time
        parts = [read_monitor(m) for m in monitors]
        wall = np.concatenate([p[1] for p in parts])
        order = np.argsort(wall)
        lengths = np.concatenate([p[2]["l"] for p in parts])[order]
        steps, wall = np.cumsum(lengths), wall[order]
        values = {k: np.concatenate([p[2][k] for p in parts])[order] for k in parts[0][2]}
    eval_steps, eval_success = np.zeros(0), np.zeros(0)
    eval_file = run_dir / "evaluations.npz"
    if eval_file.is_file():
        data = np.load(eval_file)
        eval_steps = data["timesteps"].astype(float)
        if "successes" in data:
            eval_success = data["successes"].astype(float).mean(axis=1)
    return RunCurves(steps, wall, values, eval_steps, eval_success)


def rolling(values: np.ndarray, window: int = 20) -> np.ndarray:
    """Moving average over ``window`` values (shorter at the start is dropped)."""
    if len(values) == 0:
        return values
    kernel = np.ones(min(window, len(values))) / min(window, len(values))
    return np.convolve(values, kernel, mode="valid")


def plot_learning_curves(curves: dict[str, RunCurves], path: str | Path, title: str = "") -> None:
    """Plot evaluation success and training e1/e2 against env steps and wall-clock (PNG)."""
    from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE  # lazily: it imports pybullet

    plt = pyplot()

    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for name, c in curves.items():
        wall = c.wall_time_at(c.eval_steps) / 60
        axes[0, 0].plot(c.eval_steps, c.eval_success, marker="o", label=name)
        axes[0, 1].plot(wall, c.eval_success, marker="o", label=name)
        for key, style in (("e1", "-"), ("e2", "--")):
            if key in c.episode_values:
                smooth = rolling(c.episode_values[key])
                steps = c.episode_steps[len(c.episode_steps) - len(smooth) :]
                axes[1, 0].plot(steps, smooth, style, label=f"{name} {key}")
                axes[1, 1].plot(c.wall_time_at(steps) / 60, smooth, style, label=f"{name} {key}")
    for ax in axes[0]:
        ax.axhline(0.9, color="gray", lw=0.8, ls=":")
        ax.set_ylabel(f"eval success rate ({SUCCESS_DISTANCE} m)")
    for ax in axes[1]:
        ax.axhline(SUCCESS_DISTANCE, color="gray", lw=0.8, ls=":")
        ax.set_ylabel("final e1 / e2 (m), training episodes")
        ax.set_yscale("log")
    for ax in axes[:, 0]:
        ax.set_xlabel("env steps")
    for ax in axes[:, 1]:
        ax.set_xlabel("wall-clock (min)")
    axes[0, 0].legend()
    axes[1, 0].legend(fontsize=7)
    save_figure(fig, path, title)
