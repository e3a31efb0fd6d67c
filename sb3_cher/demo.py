"""The main demo (``make demo``, ``sb3-cher demo --output DIR``): capturing a spinning failed satellite.

The paper's practical scenario (Section 8), with the shipped models only and offline: a failed
satellite spins near the dual-arm space robot about an axis the controller is not told; every
control step the servicer's LiDAR (on its base, ray cast: a partial, self-occluded view with range
noise, ``scan="lidar"`` of the tracking env) scans it, and a
:class:`~sb3_cher.tracking.TargetTracker` registers the scan against its keyframes with the shipped
learned estimator (``PoseEstimator.pretrained(method="hybrid")``: until the spin is accepted, ICP and
the PointNet's estimate where ICP cannot fit; then symmetric ICP from the predicted rotation against
the two nearest keyframes; the PointNet's global estimate again after dropped scans), estimates the
spin axis, rate and centre, and predicts the two grasp points; the shipped CHER policy (``cher-p``)
drives both arms to the predicted points, with faster joints than it was trained with (action scale
``TRACKING_ACTION_SCALE``, 0.45 against 0.3) so that the tips outrun the target.

It prints a short report (estimated against true spin axis and speed, ``e1`` and ``e2`` over time,
how many estimates came from ICP and from the network, how many were rejected and how many scans
dropped out, success) and writes to the output folder:

- ``errors.png``: ``e1``, ``e2`` and ``e1 + e2`` over time, with the 0.05 m goal and the Theorem 1 bound;
- ``snapshots.png``: a strip of rendered frames (the paper's Fig. 6) and ``tracking.gif``, the episode;
- ``report.md`` and ``report.json``: the printed report and its numbers.

The default pose estimate is ``"estimator"``, the learned chain above; the predictor's gate and the
consensus of the first estimates reject the occasional 180-degree flip of the nearly symmetric
satellite. ``--rotation-source icp`` uses symmetric ICP alone (no learned model), ``true`` the
simulator's rotation; ``--scan full_surface`` the paper's idealised whole-surface samples.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.tracking.runner import TRACKING_ACTION_SCALE, TRACKING_HORIZON
from sb3_cher.tracking.tracker import DEFAULT_VOXEL_SIZE

#: Sources of the rotation estimate offered by the demo (see ``SpaceRobotDualArmTracking-v0``).
DEMO_ROTATION_SOURCES = ("icp", "estimator", "true")
#: Scans offered by the demo: the LiDAR's partial views (default) or the paper's whole-surface samples.
DEMO_SCANS = ("lidar", "full_surface")
#: Prediction horizon (steps) chosen by ``sb3-cher experiment tracking`` for the CHER policy (with the
#: action scale :data:`~sb3_cher.tracking.runner.TRACKING_ACTION_SCALE`, which the demo's env uses).
DEFAULT_HORIZON = TRACKING_HORIZON
#: A view from above the arms' side, where the grasp points on the plates are not hidden.
#: The GIF's and snapshots' camera: aimed between the robot's base (at the origin) and the satellite
#: (about 0.9 m along x), so both fit in the frame (aimed at the satellite, the base was cut at the
#: top and the lower part of the frame was empty).
DEMO_CAMERA = {"target": (0.45, 0.0, 0.05), "distance": 2.6, "yaw": 60.0, "pitch": -70.0}


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="sb3-cher demo",
        description="Both arms track grasp points on a spinning failed satellite (shipped models, offline).",
    )
    parser.add_argument("--output", default="demo_output", help="folder for the report, plots and GIF")
    parser.add_argument(
        "--spin-rate",
        type=float,
        default=None,
        help="spin speed (rad/s, 0.5-2.5 in the paper); default drawn in [0.5, 2.5] from --seed",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the spin axis, speed, phase and scans")
    parser.add_argument(
        "--steps", type=_positive_int, default=None, help="control steps (default 200 = 10 s)"
    )
    parser.add_argument("--horizon", type=_positive_int, default=DEFAULT_HORIZON, help="prediction horizon")
    parser.add_argument(
        "--rotation-source",
        default="estimator",
        help=f"pose estimate, one of {DEMO_ROTATION_SOURCES} (default estimator: PointNet + ICP)",
    )
    parser.add_argument(
        "--scan",
        default="lidar",
        help=f"one of {DEMO_SCANS} (default lidar: partial views from the servicer's LiDAR)",
    )
    parser.add_argument(
        "--frame-drop", type=float, default=0.0, help="probability that a scan fails (the filter coasts)"
    )
    parser.add_argument("--snapshots", type=_positive_int, default=6, help="frames in snapshots.png")
    parser.add_argument("--gif-every", type=int, default=4, help="steps between GIF frames (0: no GIF)")
    parser.add_argument("--quick", action="store_true", help="40 steps, small images: a check (~20 s)")
    args = parser.parse_args(list(argv))
    if args.rotation_source not in DEMO_ROTATION_SOURCES:
        raise ValueError(
            f"unknown --rotation-source {args.rotation_source!r}; valid choices: {DEMO_ROTATION_SOURCES}"
        )
    if args.scan not in DEMO_SCANS:
        raise ValueError(f"unknown --scan {args.scan!r}; valid choices: {DEMO_SCANS}")
    if args.spin_rate is not None and not (np.isfinite(args.spin_rate) and 0 < args.spin_rate <= 3.75):
        raise ValueError(f"--spin-rate must be in (0, 3.75] rad/s, got {args.spin_rate}")
    if not 0 <= args.frame_drop < 1:
        raise ValueError(f"--frame-drop must be in [0, 1), got {args.frame_drop}")
    if args.gif_every < 0:
        raise ValueError(f"--gif-every must be >= 0, got {args.gif_every}")
    if args.steps is None:
        args.steps = 40 if args.quick else 200
    if args.steps > 200:
        raise ValueError(f"--steps must be at most 200 (the env's episode length), got {args.steps}")
    if args.steps < 4 * args.horizon:
        raise ValueError(f"--steps must be at least 4 x --horizon ({4 * args.horizon}), got {args.steps}")
    return args


def _chain_text(args: argparse.Namespace) -> str:
    """What the demo's perception runs, in words (the report says exactly that)."""
    scan = (
        "LiDAR scans (partial, self-occluded views from the servicer's base; 100 x 70 deg, 2000 rays)"
        if args.scan == "lidar"
        else "whole-surface samples (the paper's idealised scans)"
    )
    estimator = {
        "estimator": "the learned estimator (PointNet + symmetric ICP, `PoseEstimator.pretrained('hybrid')`)",
        "icp": "symmetric ICP alone (no learned model)",
        "true": "the simulator's true rotation (no perception)",
    }[args.rotation_source]
    thinning = f"thinned on a {DEFAULT_VOXEL_SIZE * 100:g} cm voxel grid and"
    return f"{scan} {thinning} registered by {estimator} against the tracker's keyframes"


def _estimates_line(counters: dict[str, int], steps: int) -> str:
    """The demo's count of where the estimates came from."""
    if not counters:
        return "Estimates: not counted (the env reported no tracker counters)."
    return (
        f"Estimates over {steps} scans: {counters.get('icp_estimates', 0)} from ICP (started from the "
        f"prediction), {counters.get('network_estimates', 0)} from the network's global estimate "
        f"({counters.get('network_calls', 0)} network calls); {counters.get('rejected_estimates', 0)} "
        f"rejected (gate, consensus or poor fit); {counters.get('dropouts', 0)} scans dropped out; "
        f"{counters.get('keyframes', 0)} keyframes, {counters.get('loop_closures', 0)} loop closure(s) of "
        f"the keyframe chain; the anchor (first keyframe) moved {counters.get('reanchors', 0)} time(s); "
        f"{counters.get('keyframes_refused', 0)} keyframe(s) refused off the spin model."
    )


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _plot_errors(path: Path, trace: Any, metrics: dict[str, float], title: str) -> None:
    from sb3_cher.tracking.runner import TRACKING_GOAL

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(trace.time, trace.e1, lw=1, label="$e_1$ (left arm)")
    ax.plot(trace.time, trace.e2, lw=1, label="$e_2$ (right arm)")
    ax.plot(trace.time, trace.error_sum, color="k", lw=1.4, label="$e_1 + e_2$")
    ax.axhline(metrics["bound"], color="k", ls=":", lw=1, label=f"Theorem 1 bound ({metrics['bound']:.3f} m)")
    ax.axhline(TRACKING_GOAL, color="C3", ls="-.", lw=0.8, label=f"goal {TRACKING_GOAL} m")
    if np.isfinite(metrics["T_B"]):
        ax.axvline(metrics["T_B"], color="C2", ls="--", lw=1, label=f"$T_B$ = {metrics['T_B']:.2f} s")
    failed = np.flatnonzero(trace.estimate_failed)
    if failed.size:
        ax.plot(trace.time[failed], np.zeros(failed.size), "x", color="C3", ms=4, label="failed scan (coast)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to the true target (m)")
    ax.set_ylim(0, max(0.2, float(np.quantile(trace.error_sum, 0.98)) * 1.1))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path, dpi=120)


def _snapshot_strip(path: Path, frames: list[np.ndarray], times: list[float]) -> None:
    plt = pyplot()

    cols = min(3, len(frames))
    rows = -(-len(frames) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, frame, t in zip(axes.flat, frames, times):
        ax.imshow(frame)
        ax.set_title(f"t = {t:.2f} s", fontsize=8)
    fig.suptitle("red / green: true grasp points (left / right arm); yellow: predicted", fontsize=8)
    save_figure(fig, path, dpi=120)


def demo_main(argv: Sequence[str]) -> int:
    """Run the capture demo; see the module docstring. The report says whether both arms tracked."""
    import time

    import torch

    from sb3_cher.tracking.runner import (
        TRACKING_GOAL,
        TRACKING_LIDAR,
        episode_metrics,
        make_controller,
        make_tracking_env,
        run_tracking_episode,
    )

    args = _parse(argv)
    torch.set_num_threads(1)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    size = (240, 180) if args.quick else (400, 300)
    env = make_tracking_env(
        args.horizon,
        args.rotation_source,
        render=True,
        render_width=size[0],
        render_height=size[1],
        frame_drop_probability=args.frame_drop,
        scan=args.scan,
        lidar_config=dict(TRACKING_LIDAR) if args.scan == "lidar" else None,
    )
    try:
        rng = np.random.default_rng(args.seed)
        spin_rate = args.spin_rate if args.spin_rate is not None else float(rng.uniform(0.5, 2.5))
        spin_rate *= float(rng.choice([-1.0, 1.0]))
        policy = make_controller("cher", env)
        gif_every = args.gif_every or max(1, args.steps // args.snapshots)
        print(
            f"Capture demo: a failed satellite spins at {abs(spin_rate):.2f} rad/s about an axis the "
            f"controller is not told; {_chain_text(args)}, prediction {args.horizon} step(s) "
            f"ahead, CHER policy 'cher-p'; {args.steps} steps of {env.unwrapped.dt:.2f} s ...",
            flush=True,
        )
        trace = run_tracking_episode(
            env, policy, spin_rate, args.seed, args.steps, render_every=gif_every, camera=DEMO_CAMERA
        )
    finally:
        env.close()
    metrics = episode_metrics(trace)
    elapsed = time.time() - start

    axis_error = _angle_deg(trace.spin_axis_estimate, trace.spin_axis_true)
    rate_true = abs(trace.spin_rate)
    converged = np.isfinite(metrics["T_B"]) and metrics["T_B"] <= 0.5 * args.steps * trace.dt
    success = bool(converged and metrics["mean_after"] <= TRACKING_GOAL)
    lines = [
        "# Capture demo: tracking grasp points on a spinning failed satellite",
        "",
        f"Command: `sb3-cher demo {' '.join(argv)}`  ",
        f"Perception: {_chain_text(args)}.  ",
        f"Pose estimate: `{args.rotation_source}`; prediction horizon: {args.horizon} step(s); "
        f"policy: shipped `cher-p` at action scale {TRACKING_ACTION_SCALE:g}; seed {args.seed}; "
        f"run time {elapsed:.0f} s.",
        "",
        "| | true | estimated |",
        "|---|---|---|",
        f"| spin axis | {np.array2string(trace.spin_axis_true, precision=3)} | "
        f"{np.array2string(trace.spin_axis_estimate, precision=3)} (error {axis_error:.2f} deg) |",
        f"| spin speed (rad/s) | {rate_true:.3f} | {trace.spin_rate_estimate:.3f} "
        f"(error {100 * abs(trace.spin_rate_estimate - rate_true) / rate_true:.2f} %) |",
        "",
        "| time (s) | e1 (m) | e2 (m) | e1 + e2 (m) |",
        "|---|---|---|---|",
    ]
    n_rows = min(10, len(trace.e1))
    for i in np.linspace(len(trace.e1) // n_rows - 1, len(trace.e1) - 1, n_rows).astype(int):
        lines.append(
            f"| {trace.time[i]:.2f} | {trace.e1[i]:.4f} | {trace.e2[i]:.4f} | {trace.error_sum[i]:.4f} |"
        )
    t_b = f"{metrics['T_B']:.2f} s" if np.isfinite(metrics["T_B"]) else "never"
    lines += [
        "",
        f"Converged after T_B = {t_b} (e1 + e2 under the Theorem 1 bound {metrics['bound']:.3f} m "
        f"from then on); mean e1 + e2 after that: {metrics['mean_after']:.4f} m (goal <= {TRACKING_GOAL} m); "
        f"prediction error {metrics['prediction']:.4f} m, policy lag {metrics['policy_lag']:.4f} m, "
        f"orientation error {metrics['orientation_deg']:.2f} deg (second half); failed scans (coasted): "
        f"{int(metrics['failed_estimates'])}.",
        "",
        _estimates_line(trace.counters, args.steps),
        "",
        f"**Success: {'yes' if success else 'no'}**",
    ]
    title = f"{rate_true:.2f} rad/s, pose '{args.rotation_source}', horizon {args.horizon}"
    _plot_errors(out / "errors.png", trace, metrics, title)
    picks = np.unique(
        np.linspace(0, len(trace.frames) - 1, min(args.snapshots, len(trace.frames))).astype(int)
    )
    _snapshot_strip(
        out / "snapshots.png",
        [trace.frames[i] for i in picks],
        [trace.frame_steps[i] * trace.dt for i in picks],
    )
    written = ["report.md", "report.json", "errors.png", "snapshots.png"]
    if args.gif_every:
        import imageio.v2 as imageio

        # imageio (>= 2.28, pillow plugin) takes the frame duration in milliseconds
        frame_ms = 1000.0 * args.gif_every * trace.dt
        imageio.mimsave(out / "tracking.gif", trace.frames, duration=frame_ms, loop=0)
        written.append("tracking.gif")
    (out / "report.md").write_text("\n".join(lines) + "\n")
    record = {
        "spin_rate_true": rate_true,
        "spin_rate_estimate": trace.spin_rate_estimate,
        "spin_axis_true": trace.spin_axis_true.tolist(),
        "spin_axis_estimate": trace.spin_axis_estimate.tolist(),
        "axis_error_deg": axis_error,
        "time": trace.time.tolist(),
        "e1": trace.e1.tolist(),
        "e2": trace.e2.tolist(),
        "success": success,
        "estimates": trace.counters,
        "metrics": metrics,
        "args": vars(args),
        "wall_time_s": elapsed,
    }
    (out / "report.json").write_text(json.dumps(record, indent=1, allow_nan=True) + "\n")
    print("\n".join(lines))
    print(f"\nwrote {', '.join(written)} to {out.resolve()}")
    return 0


__all__ = ["demo_main"]
