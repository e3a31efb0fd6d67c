"""Prediction accuracy of the target predictors: on synthetic rotation estimates, then inside the env.

**Synthetic part.** A box spins at each of the paper's speeds (0.5-2.5 rad/s) about a random axis; two
target points sit 0.15 m from the axis (the paper's radius) and 0.15 m along it. Each control step
(0.05 s) the predictor receives a rotation estimate made from the *true* rotation times a rotation of
``noise`` degrees about a random axis (a pose estimator's error), and predicts the targets ``h``
steps ahead. The error is the distance to the true future target, averaged over both targets and
over steps 40-200 (after the filters' transient) and over seeds. What the predictor is fed is the
observation mode:

- ``dead_reckoning``: two-frame estimates, chained: each estimate is the true rotation from the
  previous frame to this one times the noise, and the targets, known at t = 0 only, are followed by
  composing them (the paper's two-frame pose estimation; the errors accumulate as a random walk);
- ``registered``: each estimate is the true rotation from the *first* frame to this one times the
  noise (registering every cloud against a reference), so estimation errors do not accumulate;
- ``noisy_positions``: two-frame estimates as in ``dead_reckoning``, plus the true target positions
  with 5 mm Gaussian noise observed each step (the paper's Section 7.2 set-up).

Methods: ``ekf`` (the paper's Eqs. 18-20), ``spin`` (rotation-model Kalman filter) and the baseline
``hold`` (the latest observed position, no prediction), measured in the same runs.

**Env part** (``--env-seeds N``, 0 to skip): the same error in ``SpaceRobotDualArmTracking-v0`` as the
chain runs there now (robot at rest): the satellite's targets 0.7 m from its spin centre, scanned by
the servicer's LiDAR (``scan="lidar"``, partial self-occluded views, with the tracking experiment's
configuration ``sb3_cher.tracking.runner.TRACKING_LIDAR``); each scan goes to the env's
``TargetTracker``, which registers it against its keyframes (ICP started from the predicted
rotation) with the rotation source's estimator, estimates the spin centre from the registrations'
rigid transforms (``center_source="estimated"``, the default) and gates the estimates. Rotation
sources, each through that tracker:

- ``true``: the simulator's rotation between the keyframe's scan and this one, exact;
- ``true + 1 deg noise``: the same times a random rotation of 1 deg;
- ``estimator``: ``rotation_source="estimator"``, the shipped hybrid
  ``PoseEstimator.pretrained(method="hybrid")`` until the spin is accepted, a network-first twin for
  re-acquisition, and symmetric ICP from the prediction once the spin is accepted (the env's set-up);
- ``icp``: ``rotation_source="icp"``, symmetric point-to-plane ICP alone.

Run::

    python benchmarks/prediction_accuracy.py --seeds 4 --env-seeds 2 --env-methods spin \
        --output benchmarks/results/prediction_accuracy.md
"""

from __future__ import annotations

import argparse
import datetime
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from sb3_cher.common.so3 import exp_map
from sb3_cher.tracking import PAPER_SPIN_SPEEDS, SpinningObject, TargetPredictor

DT = 0.05
STEPS = 200
WARMUP = 40
HORIZONS = (1, 4, 10)
NOISE_DEG = (0.5, 1.0, 2.0)
POSITION_NOISE = 0.005
MODES = ("dead_reckoning", "registered", "noisy_positions")
METHODS = ("ekf", "spin")


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def run_episode(
    method: str, spin_rate: float, noise_deg: float, mode: str, seed: int
) -> dict[str, np.ndarray | float]:
    """One 200-step episode; returns per-horizon mean errors of ``method`` and of ``hold``."""
    rng = np.random.default_rng(seed)
    obj = SpinningObject.with_two_targets(
        center=(0.9, 0.0, 0.1),
        axis=_unit(rng),
        spin_rate=spin_rate,
        half_extents=(0.2, 0.15, 0.2),
        initial_angle=rng.uniform(0, 2 * np.pi),
    )
    predictor = TargetPredictor(DT, method=method, rotation_noise=max(np.deg2rad(noise_deg), 1e-3))
    predictor.reset(obj.target_positions(0.0), obj.center)
    errors = {h: [] for h in HORIZONS}
    hold = {h: [] for h in HORIZONS}
    current = []
    for k in range(1, STEPS + 1):
        error = exp_map(_unit(rng) * np.deg2rad(noise_deg))
        observed = None
        if mode == "registered":  # every frame registered against the first one
            predictor.update(obj.relative_rotation(0.0, k * DT) @ error, relative_to="reset")
        else:
            if mode == "noisy_positions":
                observed = obj.target_positions(k * DT) + rng.normal(scale=POSITION_NOISE, size=(2, 3))
            predictor.update(obj.relative_rotation((k - 1) * DT, k * DT) @ error, observed_points=observed)
        if k <= WARMUP:
            continue
        seen = predictor.observed_points
        current.append(np.linalg.norm(predictor.predict(0) - obj.target_positions(k * DT), axis=1).mean())
        for h in HORIZONS:
            future = obj.target_positions((k + h) * DT)
            errors[h].append(np.linalg.norm(predictor.predict(h) - future, axis=1).mean())
            hold[h].append(np.linalg.norm(seen - future, axis=1).mean())
    axis_err = np.degrees(np.arccos(np.clip(abs(predictor.axis @ obj.axis), -1.0, 1.0)))
    return {
        "errors": np.array([np.mean(errors[h]) for h in HORIZONS]),
        "hold": np.array([np.mean(hold[h]) for h in HORIZONS]),
        "current": float(np.mean(current)),
        "axis_err_deg": float(axis_err),
        "rate_err": float(abs(predictor.spin_rate - spin_rate) / spin_rate),
    }


#: Rotation sources of the env part (label, env arguments); every one scans with the LiDAR.
ENV_SOURCES = (
    ("true", {"rotation_source": "true"}),
    ("true + 1 deg noise", {"rotation_source": "true", "rotation_noise_deg": 1.0}),
    ("estimator (hybrid)", {"rotation_source": "estimator"}),
    ("icp (symmetric ICP)", {"rotation_source": "icp"}),
)
#: The env part's speeds: the paper's and the issue's 3.0 rad/s.
ENV_SPEEDS = (*PAPER_SPIN_SPEEDS, 3.0)
#: The tracker's counters reported per episode (``info`` keys at the episode's end).
ENV_COUNTERS = ("network_calls", "network_estimates", "icp_estimates", "rejected_estimates", "dropouts")


def run_env_episodes(seeds: int, methods: tuple[str, ...] = METHODS) -> list[dict]:
    """Mean one-step prediction error (m, over both targets) in the tracking env, per source, method
    and speed, with the tracker's counters per episode and the mean orientation error."""
    from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv
    from sb3_cher.tracking.runner import TRACKING_LIDAR

    rows = []
    for label, source_kwargs in ENV_SOURCES:
        for method in methods:
            for speed in ENV_SPEEDS:
                env = SpaceRobotDualArmTrackingEnv(
                    spin_rate=speed,
                    prediction_method=method,
                    scan="lidar",
                    lidar_config=dict(TRACKING_LIDAR),
                    **source_kwargs,
                )
                errors, orientation_errors, started = [], [], time.time()
                counts = {key: 0 for key in ENV_COUNTERS}
                for seed in range(seeds):
                    obs, _ = env.reset(seed=seed)
                    previous = None
                    for k in range(STEPS):
                        obs, _, _, _, info = env.step(np.zeros(12))
                        if previous is not None and k >= WARMUP:
                            true = info["true_targets"].reshape(2, 3)
                            errors.append(np.linalg.norm(previous - true, axis=1).mean())
                            orientation_errors.append(info["orientation_error_deg"])
                        previous = obs["desired_goal"].reshape(2, 3).astype(np.float64)
                    for key in ENV_COUNTERS:
                        counts[key] += info[key]
                env.close()
                ms = 1000 * (time.time() - started) / (seeds * STEPS)
                rows.append(
                    {
                        "source": label,
                        "method": method,
                        "speed": speed,
                        "error": float(np.mean(errors)),
                        "orientation_deg": float(np.mean(orientation_errors)),
                        "ms": ms,
                        **{key: counts[key] / seeds for key in ENV_COUNTERS},
                    }
                )
                r = rows[-1]
                print(
                    f"env {label:20s} {method:4s} {speed:.1f} rad/s: {1000 * r['error']:.1f} mm, "
                    f"orientation {r['orientation_deg']:.2f} deg, per episode "
                    + ", ".join(f"{key} {r[key]:.1f}" for key in ENV_COUNTERS)
                    + f" ({ms:.1f} ms/step)",
                    flush=True,
                )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--env-seeds", type=int, default=3, help="episodes per cell in the env (0: skip)")
    parser.add_argument(
        "--env-methods",
        nargs="+",
        choices=METHODS,
        default=list(METHODS),
        help="prediction methods of the env part (the env's default is spin)",
    )
    parser.add_argument("--output", type=Path, default=None, help="write the Markdown report here")
    args = parser.parse_args()

    start = time.time()
    rows = []
    for mode in MODES:
        for noise in NOISE_DEG:
            for speed in PAPER_SPIN_SPEEDS:
                res = {
                    m: [run_episode(m, speed, noise, mode, seed) for seed in range(args.seeds)]
                    for m in METHODS
                }
                ekf_err = np.mean([r["errors"] for r in res["ekf"]], axis=0)
                spin_err = np.mean([r["errors"] for r in res["spin"]], axis=0)
                hold_err = np.mean([r["hold"] for r in res["ekf"]], axis=0)
                rows.append(
                    {
                        "mode": mode,
                        "noise": noise,
                        "speed": speed,
                        "ekf": ekf_err,
                        "spin": spin_err,
                        "hold": hold_err,
                        "ekf_current": np.mean([r["current"] for r in res["ekf"]]),
                        "spin_current": np.mean([r["current"] for r in res["spin"]]),
                        "axis_err": np.mean([r["axis_err_deg"] for r in res["spin"]]),
                        "rate_err": np.mean([r["rate_err"] for r in res["spin"]]),
                    }
                )
                r = rows[-1]
                print(
                    f"{mode:16s} noise {noise:.1f} deg  {speed:.1f} rad/s  "
                    + "  ".join(
                        f"h={h}: ekf {1000 * r['ekf'][i]:6.1f} spin {1000 * r['spin'][i]:6.1f} "
                        f"hold {1000 * r['hold'][i]:6.1f} mm"
                        for i, h in enumerate(HORIZONS)
                    )
                    + f"  | current ekf {1000 * r['ekf_current']:.1f} spin {1000 * r['spin_current']:.1f} mm"
                    + f"  axis {r['axis_err']:.2f} deg rate {100 * r['rate_err']:.2f} %",
                    flush=True,
                )
    env_methods = tuple(args.env_methods)
    env_rows = run_env_episodes(args.env_seeds, env_methods) if args.env_seeds > 0 else []
    elapsed = time.time() - start
    print(f"total {elapsed:.0f} s")
    if args.output is not None:
        write_report(args.output, rows, env_rows, args.seeds, args.env_seeds, env_methods, elapsed)


def _code_version() -> str:
    """The git commit the benchmark ran from, marked when the tracked files differ from it."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"commit {commit}" + (" with uncommitted changes" if dirty else "")


#: What each synthetic observation mode feeds the predictor (the report's section headers say it).
MODE_TEXT = {
    "dead_reckoning": "two-frame estimates chained: each step the true rotation from the previous frame "
    "times the noise, the targets known at t = 0 only",
    "registered": "each step the true rotation from the first frame times the noise (every cloud "
    "registered against a reference): the errors do not accumulate",
    "noisy_positions": "two-frame estimates as in `dead_reckoning`, plus the true target positions with "
    f"{1000 * POSITION_NOISE:.0f} mm Gaussian noise each step (the paper's Section 7.2)",
}
#: What each rotation source of the env part is (the report's table says it).
SOURCE_TEXT = {
    "true": "the simulator's rotation between the keyframe's scan and this one, exact",
    "true + 1 deg noise": "the same times a random rotation of 1 deg",
    "estimator (hybrid)": '`rotation_source="estimator"`: the shipped hybrid '
    '`PoseEstimator.pretrained(method="hybrid")` until the spin is accepted (and its network-first twin '
    "for re-acquisition), then symmetric ICP from the predicted rotation",
    "icp (symmetric ICP)": '`rotation_source="icp"`: symmetric point-to-plane ICP alone, from the '
    "predicted rotation",
}


def write_report(
    path: Path,
    rows: list[dict],
    env_rows: list[dict],
    seeds: int,
    env_seeds: int,
    env_methods: tuple[str, ...],
    elapsed: float,
) -> None:
    lines = [
        "# Target prediction accuracy",
        "",
        f"Command: `python benchmarks/prediction_accuracy.py --seeds {seeds} --env-seeds {env_seeds} "
        + ("" if env_methods == METHODS else f"--env-methods {' '.join(env_methods)} ")
        + f"--output {path}`  ",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
        "machine: 2-core CPU (shared), "
        f"{platform.python_implementation()} {platform.python_version()}; run time {elapsed:.0f} s; "
        f"code: {_code_version()}.",
        "",
        "## Synthetic rotation estimates",
        "",
        "Mean distance (mm) between predicted and true target, both targets, steps 40-200 of 200 "
        f"(dt = {DT} s), {seeds} seeds (random spin axis and phase). Every estimate is made from the "
        "*true* rotation times a rotation of `noise` degrees about a random axis; the observation mode "
        "says which true rotation (each section names it). `hold` is the baseline "
        "that uses the latest observed position as the goal (no prediction), in the same runs. "
        "`current` is the error of the filtered present position (horizon 0), the part of the error "
        "that no horizon can remove. Axis / rate errors are those of the shared spin filter at step 200.",
        "",
    ]
    for mode in MODES:
        lines += [f"### Observation: `{mode}`", "", f"Fed: {MODE_TEXT[mode]}.", ""]
        header = "| noise (deg) | spin (rad/s) | " + " | ".join(
            f"h={h}: ekf | h={h}: spin | h={h}: hold" for h in HORIZONS
        )
        header += " | current ekf | current spin | axis err (deg) | rate err (%) |"
        lines += [header, "|" + "---|" * (2 + 3 * len(HORIZONS) + 4)]
        for r in (r for r in rows if r["mode"] == mode):
            cells = [f"{r['noise']:.1f}", f"{r['speed']:.1f}"]
            for i in range(len(HORIZONS)):
                cells += [
                    f"{1000 * r['ekf'][i]:.1f}",
                    f"{1000 * r['spin'][i]:.1f}",
                    f"{1000 * r['hold'][i]:.1f}",
                ]
            cells += [
                f"{1000 * r['ekf_current']:.1f}",
                f"{1000 * r['spin_current']:.1f}",
                f"{r['axis_err']:.2f}",
                f"{100 * r['rate_err']:.2f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    # Ratios, the headline numbers.
    lines += [
        "### Summary (means over all speeds and noise levels, per observation mode)",
        "",
        "`registered` feeds the true rotation since the first frame plus noise; `dead_reckoning` chains "
        "two-frame estimates; `noisy_positions` adds observed positions (see the sections above).",
        "",
    ]
    for mode in MODES:
        sel = [r for r in rows if r["mode"] == mode]
        for i, h in enumerate(HORIZONS):
            ekf = np.mean([r["ekf"][i] for r in sel])
            spin = np.mean([r["spin"][i] for r in sel])
            hold = np.mean([r["hold"][i] for r in sel])
            lines.append(
                f"- `{mode}`, h = {h}: mean error ekf {1000 * ekf:.1f} mm, spin {1000 * spin:.1f} mm, "
                f"hold {1000 * hold:.1f} mm; spin / ekf = {spin / ekf:.2f}, ekf / hold = {ekf / hold:.2f}"
            )
    lines.append("")
    if env_rows:
        from sb3_cher.tracking.runner import TRACKING_LIDAR

        lines += [
            "## In `SpaceRobotDualArmTracking-v0`, per rotation source (LiDAR views, through the tracker)",
            "",
            f"Mean distance (mm) between the one-step prediction (`desired_goal`) and the true target at the "
            f"next step, steps {WARMUP}-{STEPS}, {env_seeds} episodes per cell (env seeds 0-{env_seeds - 1}: "
            "random axis tilt up to 10 deg, random phase), robot at rest. The satellite's targets are about "
            "0.70 m from its spin centre, so 1 deg of orientation error moves a target by about 12 mm. "
            'Scans: the servicer\'s LiDAR (`scan="lidar"`, self-occluded partial views, '
            f"`lidar_config={TRACKING_LIDAR}`, the tracking experiment's). Every source goes through the "
            "env's `TargetTracker`: each scan registered against its keyframes, the spin centre from the "
            "registrations' rigid transforms (`center_source=\"estimated\"`), the predictor's gate. "
            "Sources:",
            "",
            *(f"- `{label}`: {SOURCE_TEXT[label]}." for label, _ in ENV_SOURCES),
            "",
            "Orientation error: the tracker's rotation since the reset against the true one, mean over the "
            "same steps. Per episode: the network's evaluations (including those whose answer the hybrid "
            "did not keep), the tracker's estimates from the network and from ICP, rejected estimates and "
            "LiDAR dropouts (the `true` sources count neither network nor ICP estimates). "
            "These and ms/step are means over the speeds.",
            "",
            "| rotation source | method | "
            + " | ".join(f"{s:.1f} rad/s" for s in ENV_SPEEDS)
            + " | orientation err (deg) | network calls / ep | network est. / ep | ICP est. / ep"
            " | rejected / ep | dropouts / ep | ms/step |",
            "|---|---|" + "---|" * (len(ENV_SPEEDS) + 7),
        ]
        for label, _ in ENV_SOURCES:
            for method in env_methods:
                cells = [r for r in env_rows if r["source"] == label and r["method"] == method]
                lines.append(
                    f"| {label} | {method} | "
                    + " | ".join(f"{1000 * r['error']:.1f}" for r in cells)
                    + f" | {np.mean([r['orientation_deg'] for r in cells]):.2f}"
                    + "".join(f" | {np.mean([r[key] for r in cells]):.1f}" for key in ENV_COUNTERS)
                    + f" | {np.mean([r['ms'] for r in cells]):.1f} |"
                )
        lines.append("")
        hybrid = [r for r in env_rows if r["source"] == "estimator (hybrid)"]
        if hybrid and sum(r["network_calls"] for r in hybrid) == 0:
            lines += [
                "The hybrid called its network in none of these episodes: its cascade accepted ICP's answer "
                "each time it was asked (before the spin was accepted), and ICP from the prediction did the "
                "rest, so its rows are ICP's (up to timing).",
                "",
            ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
