"""The tracking experiment (the paper's Fig. 5b): both arms track target points on a spinning satellite.

``sb3-cher experiment tracking [--quick] [--seeds N] [--output docs/results]`` runs the shipped CHER
policy (and, with ``--controllers cher jacobian``, the model-based
:class:`~sb3_cher.controllers.JacobianController` as a labelled reference) in
``SpaceRobotDualArmTracking-v0`` at the spin speeds 0.5, 1.0, 1.5, 2.0, 2.5 (the paper's) and 3.0 rad/s,
on the LiDAR's partial views with the pose from the learned estimator (``--rotation-source
estimator``), and writes

- ``tracking.png``: ``e1 + e2`` over time per speed with the Theorem 1 bound (Eq. 22), and the true
  target, the predicted target and the tool tip of the left arm in the rotation plane;
- ``tracking.md``: per speed, the mean ``e1 + e2`` after convergence, the measured and the
  theoretical convergence time ``T_B``, and the error split by source (pose estimate, prediction,
  policy lag);
- ``tracking.json``: the same numbers, machine-readable.

First a short sweep with exact rotations (``rotation_source="true"``, which isolates the policy's lag
from perception) picks the setting that tracks best: the prediction horizon (``--horizons``) and the
env's ``action_scale`` (``--action-scales``: the fraction of the joint speed limits that action 1.0
commands; the policy was trained at 0.3, where the tips are barely faster than a target at 3 rad/s),
one setting for every speed (the one whose worst speed tracks best) unless ``--per-speed``;
``--horizon`` skips it (the action scale is then ``--action-scale``, default
:data:`~sb3_cher.tracking.runner.TRACKING_ACTION_SCALE`).

**Seeds.** Settings are chosen on seeds that are not evaluated: the sweep runs on
``--selection-seeds`` (default 2, seeds 100 and 101), the evaluation on ``--seeds`` episodes per speed
from ``--first-seed`` (default 1000). The goal (mean ``e1 + e2`` after convergence <= 0.05 m) must hold
for every evaluated seed, so the report gives each speed's worst seed.

**Error sources.** With ``h`` the prediction horizon, the goal the policy receives at step ``t`` is
the prediction ``g_t`` of the target at ``t + h``; by the triangle inequality the tracking error at
``t + h`` is at most ``|g_t - p_{t+h}|`` (*prediction*) plus ``|tip_{t+h} - g_t|`` (*policy lag*: how far
the tip is from where it was sent). The *pose estimate*'s share is the difference between the run with
the perception chain and the same run with exact rotations.

**Theorem 1.** ``U_e`` is the reaching policy's success radius (``distance_threshold``, 0.05 m per
arm) and ``eps_pg`` the 95 % quantile of the prediction error after the first second, so the bound on
``e1 + e2`` is ``U_e1 + U_e2 + eps_pg1 + eps_pg2``; the theoretical ``T_B`` is ``d_e / (v_e - v)`` with
``d_e`` the initial distance, ``v_e`` the top tip speed the controller reaches in the episode and
``v`` the target's speed, ``inf`` when ``v_e <= v`` (the slower arm sets it).
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.tracking.runner import (  # the runner and its metrics live with tracking
    CONTROLLERS,
    PAPER_SPIN_RATES,
    REACH_ACTION_SCALE,
    TRACKER_COUNTERS,
    TRACKING_ACTION_SCALE,
    TRACKING_GOAL,
    TRACKING_LIDAR,
    EpisodeTrace,
    episode_metrics,
    make_controller,
    make_tracking_env,
    run_tracking_episode,
)

#: The experiment's speeds: the paper's, and 3.0 rad/s beyond them (rad/s).
EXPERIMENT_SPIN_RATES = (*PAPER_SPIN_RATES, 3.0)
#: The horizon sweep's seeds start here; the evaluated ones (``--first-seed``) must not overlap them.
SELECTION_FIRST_SEED = 100
#: The LiDAR of the experiment (and the demo): see :data:`sb3_cher.tracking.runner.TRACKING_LIDAR`.
EXPERIMENT_LIDAR = TRACKING_LIDAR
#: Action scales of the sweep: the trained one and faster joints.
SWEPT_ACTION_SCALES = (REACH_ACTION_SCALE, 0.45, 0.6)
#: One setting of the sweep: ``(action_scale, horizon)``.
Setting = tuple[float, int]


def _key(setting: Setting) -> str:
    """A setting as a JSON key, e.g. ``"0.45/1"``."""
    return f"{setting[0]:g}/{setting[1]}"


# ------------------------------------------------------------------- the experiment
def _parse(argv: Sequence[str]) -> argparse.Namespace:
    from sb3_cher.experiments.common import experiment_parser

    parser = experiment_parser(
        "tracking", "Track target points on a spinning satellite at several spin speeds (Fig. 5b)."
    )
    parser.add_argument("--quick", action="store_true", help="2 speeds, 1 seed, 60 steps: a check (~1 min)")
    parser.add_argument("--seeds", type=int, default=None, help="episodes per speed (default 5; quick 1)")
    parser.add_argument("--first-seed", type=int, default=1000, help="first evaluated seed")
    parser.add_argument(
        "--selection-seeds", type=int, default=None, help="seeds of the horizon sweep, from 100 (default 2)"
    )
    parser.add_argument(
        "--scan", default="lidar", choices=("lidar", "full_surface"), help="the env's scans (default lidar)"
    )
    parser.add_argument(
        "--lidar-config",
        type=json.loads,
        default=dict(EXPERIMENT_LIDAR),
        help=f"LidarConfig fields as JSON (default {json.dumps(EXPERIMENT_LIDAR)})",
    )
    parser.add_argument(
        "--tracker",
        type=json.loads,
        default=None,
        help="TargetTracker arguments as JSON, e.g. '{\"axis_keyframes\": false}' (default: its defaults)",
    )
    parser.add_argument("--output", default="docs/results", help="folder of tracking.md/.png/.json")
    parser.add_argument("--speeds", type=float, nargs="+", default=None, help="spin speeds (rad/s)")
    parser.add_argument("--steps", type=int, default=None, help="steps per episode (default 200; quick 60)")
    parser.add_argument("--horizon", type=int, default=None, help="prediction horizon; skips its sweep")
    parser.add_argument(
        "--horizons", type=int, nargs="+", default=[1, 2, 3], help="horizons of the sweep (1: paper)"
    )
    parser.add_argument(
        "--action-scale",
        type=float,
        default=None,
        help=f"the env's action_scale with --horizon (default {TRACKING_ACTION_SCALE})",
    )
    parser.add_argument(
        "--action-scales",
        type=float,
        nargs="+",
        default=list(SWEPT_ACTION_SCALES),
        help=f"action scales of the sweep (default {' '.join(map(str, SWEPT_ACTION_SCALES))}; "
        f"{REACH_ACTION_SCALE}: the one the policy was trained with)",
    )
    parser.add_argument(
        "--per-speed",
        dest="setting_per_speed",
        action="store_true",
        help="each speed its own best setting of the sweep (default: one setting for every speed)",
    )
    parser.add_argument(
        "--rotation-source",
        default="estimator",
        choices=("icp", "estimator", "true"),
        help="pose estimate (default estimator: the learned one)",
    )
    parser.add_argument("--controllers", nargs="+", default=["cher"], help=f"from {CONTROLLERS}; cher first")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(list(argv))
    if args.seeds is None:
        args.seeds = 1 if args.quick else 5
    if args.selection_seeds is None:
        args.selection_seeds = 1 if args.quick else 2
    if args.selection_seeds < 1:
        raise ValueError(f"--selection-seeds must be at least 1, got {args.selection_seeds}")
    evaluated = set(range(args.first_seed, args.first_seed + args.seeds))
    if evaluated & set(range(SELECTION_FIRST_SEED, SELECTION_FIRST_SEED + args.selection_seeds)):
        raise ValueError("--first-seed: the evaluated seeds overlap the selection seeds (from 100)")
    if args.scan != "lidar":
        args.lidar_config = None
    if args.steps is None:
        args.steps = 60 if args.quick else 200
    if args.speeds is None:
        args.speeds = [0.5, 3.0] if args.quick else list(EXPERIMENT_SPIN_RATES)
    if args.quick and args.horizon is None:
        args.horizons = args.horizons[:2]
        args.action_scales = args.action_scales[:2]
    if args.seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {args.seeds}")
    if args.tracker is not None and not isinstance(args.tracker, dict):
        raise ValueError(f"--tracker must be a JSON object of TargetTracker arguments, got {args.tracker!r}")
    if not 10 <= args.steps <= 200:
        raise ValueError(f"--steps must be in [10, 200] (the env's episode length), got {args.steps}")
    for h in [args.horizon] if args.horizon is not None else args.horizons:
        if h < 1:
            raise ValueError(f"horizons must be at least 1 step, got {h}")
    for scale in [args.action_scale] if args.action_scale is not None else args.action_scales:
        if not (np.isfinite(scale) and 0 < scale <= 1):
            raise ValueError(f"action scales must be in (0, 1], got {scale}")
    for w in args.speeds:
        if not (np.isfinite(w) and 0 < w <= 2.5 * 1.5):
            raise ValueError(f"spin speeds must be in (0, 3.75] rad/s, got {w}")
    for name in args.controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"unknown controller {name!r}; valid choices: {CONTROLLERS}")
    return args


def _run_cells(
    controller: str,
    setting: Setting,
    rotation_source: str,
    speeds: Sequence[float],
    seeds: Sequence[int],
    steps: int,
    bar: tqdm,
    env_kwargs: dict | None = None,
) -> dict[float, list[EpisodeTrace]]:
    scale, horizon = setting
    env = make_tracking_env(horizon, rotation_source, action_scale=scale, **dict(env_kwargs or {}))
    try:
        policy = make_controller(controller, env)
        out: dict[float, list[EpisodeTrace]] = {}
        for w in speeds:
            out[w] = []
            for seed in seeds:
                bar.set_postfix_str(
                    f"{controller} {rotation_source} scale={scale} h={horizon} {w} rad/s seed {seed}"
                )
                out[w].append(run_tracking_episode(env, policy, w, seed, steps))
                bar.update(1)
        return out
    finally:
        env.close()


def _mean_metrics(traces: Sequence[EpisodeTrace], threshold: float) -> dict[str, float]:
    per = [episode_metrics(t, threshold) for t in traces]
    # T_B over seeds: the worst (inf if any seed never converges), as the bound must hold for all.
    merged: dict[str, Any] = {
        k: float(np.mean([m[k] for m in per])) for k in per[0] if k not in ("T_B", "T_B_theory")
    }
    merged["T_B"] = float(max(m["T_B"] for m in per))
    merged["T_B_theory"] = float(max(m["T_B_theory"] for m in per))
    # The goal must hold for every seed: the worst seed's mean after convergence, and which it was.
    worst = int(np.argmax([m["mean_after"] for m in per]))
    merged["worst_mean_after"] = float(per[worst]["mean_after"])
    merged["worst_seed_index"] = float(worst)
    merged["per_seed_mean_after"] = [float(m["mean_after"]) for m in per]
    for key in TRACKER_COUNTERS:
        merged[key] = float(np.sum([t.counters.get(key, 0) for t in traces]))
    # Converged: under the bound for (at least) the whole second half of every episode.
    merged["converged"] = float(all(m["T_B"] <= 0.5 * len(t.e1) * t.dt for m, t in zip(per, traces)))
    return merged


def _fmt(value: float, digits: int = 3) -> str:
    return "inf" if not np.isfinite(value) else f"{value:.{digits}f}"


def _plot(path: Path, cells: dict[str, dict[float, list[EpisodeTrace]]], metrics: dict, speeds) -> None:
    plt = pyplot()

    from sb3_cher.common.so3 import plane_basis

    fig, axes = plt.subplots(2, len(speeds), figsize=(3.4 * len(speeds), 6.4), squeeze=False)
    styles = {"cher": ("C0", "-"), "jacobian": ("C1", "--")}
    for j, w in enumerate(speeds):
        ax = axes[0, j]
        for name, by_speed in cells.items():
            if name.startswith("cher/"):
                continue  # the exact-rotation runs are in the table, not on the plot
            colour, style = styles[name]
            for k, trace in enumerate(by_speed[w]):
                ax.plot(
                    trace.time, trace.error_sum, color=colour, ls=style, lw=1, label=name if k == 0 else None
                )
        bound = metrics["cher"][w]["bound"]
        ax.axhline(bound, color="k", ls=":", lw=1, label=f"Thm 1 bound ({bound:.3f} m)")
        t_b = metrics["cher"][w]["T_B"]
        if np.isfinite(t_b):
            ax.axvline(t_b, color="C0", ls=":", lw=1, label=f"$T_B$ = {t_b:.2f} s")
        ax.axhline(TRACKING_GOAL, color="C3", ls="-.", lw=0.8, label="goal 0.05 m")
        ax.set_title(f"{w} rad/s")
        ax.set_xlabel("time (s)")
        ax.set_ylim(0, max(0.2, bound * 1.2))
        if j == 0:
            ax.set_ylabel("$e_1 + e_2$ (m)")
        ax.legend(fontsize=6)
        # Left arm's target, prediction and tip in the rotation plane of the first CHER episode.
        trace = cells["cher"][w][0]
        axis = trace.spin_axis_true / np.linalg.norm(trace.spin_axis_true)
        b1, b2 = plane_basis(axis)
        centre = trace.true_targets[:, :3].mean(axis=0)
        h = trace.horizon

        def project(points: np.ndarray, centre=centre, b1=b1, b2=b2) -> tuple[np.ndarray, np.ndarray]:
            rel = points - centre
            return rel @ b1, rel @ b2

        ax = axes[1, j]
        ax.plot(*project(trace.true_targets[:, :3]), color="k", lw=1, label="true target")
        ax.plot(
            *project(trace.predicted_targets[:-h, :3]), ".", color="C2", ms=2, label=f"predicted ({h} ahead)"
        )
        ax.plot(*project(trace.tips[:, :3]), color="C0", lw=0.8, label="left tip (CHER)")
        ax.set_aspect("equal")
        ax.set_xlabel("rotation plane $x$ (m)")
        if j == 0:
            ax.set_ylabel("rotation plane $y$ (m)")
        ax.legend(fontsize=6)
    save_figure(fig, path)


def main(argv: Sequence[str]) -> int:
    """Run ``sb3-cher experiment tracking``; see the module docstring."""
    import time

    import torch

    from sb3_cher.experiments.common import provenance

    argv = list(argv)
    args = _parse(argv)
    torch.set_num_threads(1)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    # The sweep: every (action scale, horizon) pair; --horizon skips it (with --action-scale, or the
    # tracking default).
    scales = [args.action_scale] if args.action_scale is not None else list(args.action_scales)
    sweep: list[Setting] = []
    if args.horizon is None:
        sweep = list(itertools.product(scales, args.horizons))
    selection = list(range(SELECTION_FIRST_SEED, SELECTION_FIRST_SEED + args.selection_seeds))
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    env_kwargs = {"scan": args.scan}
    if args.lidar_config is not None:
        env_kwargs["lidar_config"] = args.lidar_config
    if args.tracker:
        env_kwargs["tracker_kwargs"] = dict(args.tracker)
    total = len(sweep) * len(args.speeds) * len(selection)
    extra_true_run = "cher" in args.controllers and args.rotation_source != "true"
    total += len(args.speeds) * args.seeds * (len(args.controllers) + int(extra_true_run))
    bar = tqdm(total=total, desc="tracking", disable=args.no_progress)
    threshold = 0.05

    # 1. Sweep with exact rotations: the policy's lag and the prediction alone decide the setting.
    sweep_rows: dict[Setting, dict[float, dict[str, float]]] = {}
    for setting in sweep:
        traces = _run_cells("cher", setting, "true", args.speeds, selection, args.steps, bar, env_kwargs)
        sweep_rows[setting] = {w: _mean_metrics(traces[w], threshold) for w in args.speeds}
    if sweep:
        # The goal must hold at every speed: the setting whose worst speed tracks best.
        setting = min(sweep, key=lambda k: max(sweep_rows[k][w]["mean_second_half"] for w in args.speeds))
    else:
        scale = TRACKING_ACTION_SCALE if args.action_scale is None else args.action_scale
        setting = (scale, args.horizon)
    # With --per-speed each speed takes its own best setting of the sweep (a schedule of the spin
    # rate, which the tracker estimates).
    by_speed = {w: setting for w in args.speeds}
    if sweep and args.setting_per_speed:
        by_speed = {
            w: min(sweep, key=lambda k, w=w: sweep_rows[k][w]["mean_second_half"]) for w in args.speeds
        }

    # 2. The experiment at the chosen settings, plus CHER with exact rotations (the pose share).
    def run_all(controller: str, source: str) -> dict[float, list[EpisodeTrace]]:
        out: dict[float, list[EpisodeTrace]] = {}
        for chosen in sorted(set(by_speed.values())):
            speeds = [w for w in args.speeds if by_speed[w] == chosen]
            out.update(_run_cells(controller, chosen, source, speeds, seeds, args.steps, bar, env_kwargs))
        return {w: out[w] for w in args.speeds}

    cells: dict[str, dict[float, list[EpisodeTrace]]] = {}
    for name in args.controllers:
        cells[name] = run_all(name, args.rotation_source)
    if "cher" in args.controllers and args.rotation_source != "true":
        # The same evaluated seeds with exact rotations: the pose estimate's share of the error.
        cells["cher/true"] = run_all("cher", "true")
    bar.close()
    metrics = {
        name: {w: _mean_metrics(by_speed[w], threshold) for w in args.speeds}
        for name, by_speed in cells.items()
    }
    elapsed = time.time() - start

    if "cher" in cells:
        _plot(out / "tracking.png", cells, metrics, args.speeds)
    lines = _report(args, argv, setting, by_speed, sweep_rows, metrics, elapsed, provenance)
    (out / "tracking.md").write_text("\n".join(lines) + "\n")
    payload = {
        "horizon": setting[1],
        "action_scale": setting[0],
        "horizon_by_speed": {str(w): k[1] for w, k in by_speed.items()},
        "action_scale_by_speed": {str(w): k[0] for w, k in by_speed.items()},
        "rotation_source": args.rotation_source,
        "seeds": seeds,
        "selection_seeds": selection,
        "scan": args.scan,
        "lidar_config": args.lidar_config,
        "tracker_kwargs": args.tracker,
        "steps": args.steps,
        "speeds": args.speeds,
        "sweep": {_key(k): {str(w): m for w, m in rows.items()} for k, rows in sweep_rows.items()},
        "metrics": {n: {str(w): m for w, m in rows.items()} for n, rows in metrics.items()},
        "wall_time_s": elapsed,
    }
    (out / "tracking.json").write_text(json.dumps(payload, indent=1, allow_nan=True) + "\n")
    print("\n".join(lines))
    print(f"wrote {out / 'tracking.md'}, {out / 'tracking.png'} and {out / 'tracking.json'}")
    return 0


def _report(args, argv, setting, by_speed, sweep_rows, metrics, elapsed, provenance) -> list[str]:
    lines = ["# Tracking target points on a spinning satellite (Fig. 5b)", ""]
    lines += provenance(
        "tracking",
        argv,
        {
            "Episodes": f"{args.seeds} seed(s) per speed (seeds {args.first_seed}.."
            f"{args.first_seed + args.seeds - 1}, used to choose nothing), {args.steps} steps of 0.05 s, "
            f"random axis tilt (up to 10 deg) and phase per seed",
            "Scans": (
                f"`scan={args.scan!r}`"
                + (f", `lidar_config={json.dumps(args.lidar_config)}`" if args.lidar_config else "")
            ),
            "Pose estimate": (
                "`rotation_source='true'`: the simulator's rotation (`GroundTruthEstimator`) through the "
                "`TargetTracker`; predictor `spin`, centre from the registrations' transforms"
                if args.rotation_source == "true"
                else f"`rotation_source={args.rotation_source!r}` through the `TargetTracker` (until "
                "the spin is accepted: ICP against the last keyframe, the network where ICP cannot fit; "
                "then ICP from the prediction against the two nearest keyframes, the best fit within the "
                "gate; the network's global estimate after dropped scans); predictor `spin`, centre from "
                "the registrations' transforms"
                + (f"; tracker arguments `{json.dumps(args.tracker)}`" if args.tracker else "")
            ),
            "Setting": (
                f"action scale {setting[0]:g}, prediction horizon {setting[1]} step(s), every speed"
                if len(set(by_speed.values())) == 1
                else ", ".join(
                    f"action scale {by_speed[w][0]:g} and horizon {by_speed[w][1]} at {w} rad/s"
                    for w in args.speeds
                )
            )
            + (
                f" (chosen by the sweep below, on the selection seeds {SELECTION_FIRST_SEED}.."
                f"{SELECTION_FIRST_SEED + args.selection_seeds - 1})"
                if sweep_rows
                else " (given on the command line: chosen on the selection seeds "
                f"{SELECTION_FIRST_SEED}..{SELECTION_FIRST_SEED + 1}, `docs/modules/tracking.md`)"
            ),
            "Wall time": f"{elapsed:.0f} s",
        },
    )
    lines += ["", "![e1 + e2 over time](tracking.png)", ""]
    if sweep_rows:
        lines += [
            "## Setting: action scale and prediction horizon (CHER, exact rotations)",
            "",
            "Mean $e_1 + e_2$ (m) over the second half of the selection seeds' episodes; "
            "`rotation_source='true'`, so only the prediction and the policy's lag matter. "
            + (
                "Each speed uses its best setting (bold) below."
                if args.setting_per_speed
                else "The setting whose worst speed is lowest (**chosen**) is used below at every speed."
            ),
            "",
            "| action scale | horizon | " + " | ".join(f"{w} rad/s" for w in args.speeds) + " | worst |",
            "|---|---|" + "---|" * (len(args.speeds) + 1),
        ]
        for key, rows in sweep_rows.items():
            mark = " (trained)" if key[0] == REACH_ACTION_SCALE else ""
            chosen = " **chosen**" if key == setting and not args.setting_per_speed else ""

            def cell(w: float, key: Setting = key, rows: dict = rows) -> str:
                text = _fmt(rows[w]["mean_second_half"])
                return f"**{text}**" if args.setting_per_speed and by_speed[w] == key else text

            worst = max(rows[w]["mean_second_half"] for w in args.speeds)
            lines.append(
                f"| {key[0]:g}{mark} | {key[1]}{' (paper)' if key[1] == 1 else ''}{chosen} | "
                + " | ".join(cell(w) for w in args.speeds)
                + f" | {_fmt(worst)} |"
            )
        lines.append("")
    lines += [
        "## Tracking error and convergence",
        "",
        "$T_B$: time after which $e_1 + e_2$ stays under the Theorem 1 bound $U_{e_1} + U_{e_2} + "
        "\\epsilon_{p_{g_1}} + \\epsilon_{p_{g_2}}$ (worst seed; inf: not within the episode); "
        "$T_B$ (Eq. 22): $d_e / (\\dot p_e - v)$ with the initial distance, the top tip speed reached "
        "and the target speed, slower arm. 'mean after' is the mean $e_1 + e_2$ from $T_B$ "
        "on. Converged: $T_B$ within the first half of every episode.",
        "",
        "| controller | spin (rad/s) | mean after (m) | worst seed: mean after (m) | max, 2nd half (m) | "
        "bound (m) | $T_B$ (s) | $T_B$ Eq. 22 (s) | converged | goal <= 0.05 m, every seed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    labels = {
        "cher": f"CHER ({args.rotation_source})",
        "jacobian": f"Jacobian, model-based ({args.rotation_source})",
        "cher/true": "CHER (exact rotations)",
    }
    for name, rows in metrics.items():
        for w in args.speeds:
            m = rows[w]
            worst_seed = args.first_seed + int(m["worst_seed_index"])
            lines.append(
                f"| {labels[name]} | {w} | {_fmt(m['mean_after'])} | "
                f"{_fmt(m['worst_mean_after'])} (seed {worst_seed}) | {_fmt(m['max_second_half'])} | "
                f"{_fmt(m['bound'])} | {_fmt(m['T_B'], 2)} | {_fmt(m['T_B_theory'], 2)} | "
                f"{'yes' if m['converged'] else 'no'} | "
                f"{'yes' if m['worst_mean_after'] <= TRACKING_GOAL else 'no'} |"
            )
    if "cher" in metrics:
        lines += [
            "",
            "## Per seed (CHER): mean $e_1 + e_2$ after convergence (m)",
            "",
            "| spin (rad/s) | " + " | ".join(f"seed {args.first_seed + i}" for i in range(args.seeds)) + " |",
            "|---|" + "---|" * args.seeds,
        ]
        for w in args.speeds:
            row = metrics["cher"][w]["per_seed_mean_after"]
            lines.append(f"| {w} | " + " | ".join(_fmt(v) for v in row) + " |")
        lines += [
            "",
            "## Where the estimates came from (CHER, all seeds of a speed)",
            "",
            "Estimates by source (`PoseEstimate.source` through the tracker), the network's calls, the "
            "estimates rejected (gate, consensus or a poor fit), the scans that dropped out, keyframes.",
            "",
            "| spin (rad/s) | ICP | network | network calls | rejected | dropouts | keyframes |",
            "|---|---|---|---|---|---|---|",
        ]
        for w in args.speeds:
            m = metrics["cher"][w]
            lines.append(
                f"| {w} | {int(m.get('icp_estimates', 0))} | {int(m.get('network_estimates', 0))} | "
                f"{int(m.get('network_calls', 0))} | {int(m.get('rejected_estimates', 0))} | "
                f"{int(m.get('dropouts', 0))} | {int(m.get('keyframes', 0))} |"
            )
        lines += [
            "",
            "## Where the error comes from (CHER, second half of the episodes)",
            "",
            "Prediction: $|g_t - p_{t+h}|$, the goal sent at $t$ against the true target at $t + h$; "
            "policy lag: $|tip_{t+h} - g_t|$; their sum bounds $e_1 + e_2$. Pose share: mean $e_1 + e_2$ "
            "with the perception chain minus the same with exact rotations; orientation error of the "
            "estimate in degrees; spin axis and speed errors of the spin filter at the end.",
            "",
            "| spin (rad/s) | $e_1 + e_2$ (m) | prediction (m) | policy lag (m) | pose share (m) | "
            "orientation error (deg) | spin axis error (deg) | spin speed error (%) | failed estimates |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for w in args.speeds:
            m = metrics["cher"][w]
            pose = (
                _fmt(m["mean_second_half"] - metrics["cher/true"][w]["mean_second_half"])
                if "cher/true" in metrics
                else "n/a"
            )
            lines.append(
                f"| {w} | {_fmt(m['mean_second_half'])} | {_fmt(m['prediction'])} | "
                f"{_fmt(m['policy_lag'])} | "
                f"{pose} | {_fmt(m['orientation_deg'], 2)} | "
                f"{_fmt(m['axis_error_deg'], 2)} | {_fmt(m['rate_error_pct'], 2)} | "
                f"{int(m['failed_estimates'])} |"
            )
    return lines


__all__ = [
    "EXPERIMENT_LIDAR",
    "EXPERIMENT_SPIN_RATES",
    "PAPER_SPIN_RATES",
    "EpisodeTrace",
    "episode_metrics",
    "main",
    "make_controller",
    "make_tracking_env",
    "run_tracking_episode",
]


if __name__ == "__main__":  # python -m sb3_cher.experiments.tracking, as sb3-cher experiment tracking
    import sys

    raise SystemExit(main(sys.argv[1:]))
