"""Reachability of the ``SpaceRobotDualArm-v0`` goals by the model-based JacobianController.

Checks that the env's goal workspace is reachable within the episode before anyone trains on it,
and measures what the momentum-aware (generalized) Jacobian buys over the fixed-base one.

1. **Reachability**: episodes with seeds ``0 .. episodes-1`` of ``SpaceRobotDualArm-v0`` (default
   options), run by :func:`sb3_cher.evaluation.run_episode` exactly as ``sb3-cher eval --model
   jacobian --seed 0`` runs them. Reported: share of episodes whose both arms end within 0.05 m of
   their goals (the env's ``is_success`` at the last step), final e1/e2, episodic cost (Eq. 8), and
   collisions; also the time to first reach both goals. Failed episodes are listed with their
   initial goal distances, joint-limit margins and collisions, so the env's goal sampling can be fixed.
2. **Jacobians**: on states visited by the controller, the relative Frobenius norm of
   :math:`J^* - J_m`, and how well each Jacobian predicts the tool-tip displacement of one control step
   from the commanded joint speeds (error relative to the actual displacement).
3. **Ablation**: the same controller on the fixed-base Jacobian (and both on a 40 kg base, where the
   base reaction is ten times larger), on the first seeds, compared with the generalized one on the
   same seeds.

Run: ``python benchmarks/reachability.py [--episodes 1000] [--ablation-episodes 200]
[--light-episodes 100] [--output benchmarks/results/reachability.md]`` (writes a .json next to it).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import sb3_cher  # noqa: F401  (registers the envs)
from sb3_cher.controllers import JACOBIAN_TYPES, JacobianController
from sb3_cher.envs.space_robot_env import OBSERVATION_LAYOUT
from sb3_cher.evaluation import EvaluationSummary, run_episode

ENV_ID = "SpaceRobotDualArm-v0"
THRESHOLD = 0.05
JACOBIAN_SAMPLE_EVERY = 5  # steps between Jacobian comparisons (they double the model calls)
MOVING = 1e-3  # m: tip displacement in one step above which a prediction error is computed


class RecordingController:
    """Wraps a :class:`JacobianController` and records every observation and action of an episode."""

    def __init__(self, controller: JacobianController) -> None:
        self.controller = controller
        self.observations: list[dict[str, np.ndarray]] = []
        self.actions: list[np.ndarray] = []

    def start_episode(self) -> None:
        self.observations, self.actions = [], []

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        action, _ = self.controller.predict(observation, deterministic=deterministic)
        self.observations.append(
            {key: np.asarray(value, dtype=np.float64) for key, value in observation.items()}
        )
        self.actions.append(action.astype(np.float64))
        return action, None


def arm_errors(observation: dict[str, np.ndarray]) -> np.ndarray:
    delta = (observation["achieved_goal"] - observation["desired_goal"]).reshape(2, 3)
    return np.linalg.norm(delta, axis=1)


def episode_details(recorder: RecordingController, env: gym.Env, compare_jacobians: bool) -> dict[str, Any]:
    """Time to reach, joint-limit margin and (optionally) Jacobian comparisons of one recorded episode."""
    unwrapped = env.unwrapped
    errors = np.array([arm_errors(o) for o in recorder.observations])  # before each action
    reached = np.flatnonzero(np.all(errors <= THRESHOLD, axis=1))
    angles = np.array([o["observation"][OBSERVATION_LAYOUT["joint_angles"]] for o in recorder.observations])
    margin = np.minimum(
        angles - unwrapped.robot.joint_lower_limits, unwrapped.robot.joint_upper_limits - angles
    )
    details: dict[str, Any] = {
        "initial_e1": float(errors[0, 0]),
        "initial_e2": float(errors[0, 1]),
        # observation k is seen after k steps, so the first index with both arms inside is the step count
        "steps_to_reach": int(reached[0]) if reached.size else None,
        "min_joint_limit_margin": float(margin.min()),
    }
    if compare_jacobians:
        controller = recorder.controller
        relative, prediction = [], {"generalized": [], "fixed_base": []}
        for k in range(0, len(recorder.observations) - 1, JACOBIAN_SAMPLE_EVERY):
            obs, following = recorder.observations[k], recorder.observations[k + 1]
            terms = controller.terms(obs["observation"])
            generalized, fixed = terms.generalized_jacobian(), terms.fixed_base_jacobian()
            relative.append(np.linalg.norm(generalized - fixed) / np.linalg.norm(fixed))
            speeds = recorder.actions[k] * controller.max_joint_speeds
            actual = following["achieved_goal"] - obs["achieved_goal"]
            if np.linalg.norm(actual) < MOVING:  # settled at the goal: a relative error is meaningless
                continue
            for name, jacobian in (("generalized", generalized), ("fixed_base", fixed)):
                predicted = jacobian @ speeds * controller.dt
                prediction[name].append((np.linalg.norm(predicted - actual), np.linalg.norm(actual)))
        details["jacobian_relative_difference"] = relative
        details["prediction_error"] = prediction
    return details


def run(
    episodes: int,
    env_kwargs: dict[str, Any],
    jacobian: str,
    clearance: float,
    compare_jacobians: bool,
    desc: str,
) -> tuple[EvaluationSummary, list[dict[str, Any]], float]:
    """Episodes with seeds 0..episodes-1; returns the summary, per-episode details and wall time."""
    env = gym.make(ENV_ID, **env_kwargs)
    controller = JacobianController(env, jacobian=jacobian, clearance=clearance)
    recorder = RecordingController(controller)
    summary = EvaluationSummary(env_id=ENV_ID)
    details = []
    start = time.perf_counter()
    try:
        for seed in tqdm(range(episodes), desc=desc, mininterval=5.0):
            recorder.start_episode()
            summary.episodes.append(run_episode(recorder, env, seed))
            details.append(episode_details(recorder, env, compare_jacobians))
    finally:
        controller.close()
        env.close()
    return summary, details, time.perf_counter() - start


def reach_stats(summary: EvaluationSummary, details: list[dict[str, Any]]) -> dict[str, Any]:
    stats = summary.stats()
    steps = np.array([d["steps_to_reach"] for d in details if d["steps_to_reach"] is not None], dtype=float)
    e1, e2 = summary._column("e1"), summary._column("e2")
    stats.update(
        reached_any_time=float(len(steps) / len(details)),
        e1_max=float(e1.max()),
        e2_max=float(e2.max()),
        collision_steps_total=int(summary._column("collisions").sum()),
        steps_to_reach_median=float(np.median(steps)) if steps.size else None,
        steps_to_reach_p95=float(np.percentile(steps, 95)) if steps.size else None,
        steps_to_reach_max=float(steps.max()) if steps.size else None,
        initial_distance_mean=float(np.mean([max(d["initial_e1"], d["initial_e2"]) for d in details])),
        initial_distance_max=float(np.max([max(d["initial_e1"], d["initial_e2"]) for d in details])),
    )
    return stats


def percentiles(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=float)
    return {
        "mean": float(array.mean()),
        "median": float(np.median(array)),
        "p95": float(np.percentile(array, 95)),
        "max": float(array.max()),
        "n": int(array.size),
    }


def fmt(value: float | None, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def prediction_stats(pairs: list[tuple[float, float]]) -> dict[str, float]:
    """Aggregate (sum of errors / sum of displacements) and per-step relative prediction errors."""
    errors, displacements = np.array(pairs, dtype=float).T
    relative = errors / displacements
    return {
        "aggregate": float(errors.sum() / displacements.sum()),
        "median": float(np.median(relative)),
        "p95": float(np.percentile(relative, 95)),
        "n": int(relative.size),
    }


def quartet(values: dict[str, float]) -> str:
    return " | ".join(f"{values[key]:.4f}" for key in ("mean", "median", "p95", "max"))


def comparison_row(label: str, stats: dict[str, Any]) -> str:
    return (
        f"| {label} | {int(stats['episodes'])} | {100 * stats['success_rate']:.1f} % | "
        f"{stats['e1_mean']:.2e} ± {stats['e1_std']:.1e} | {stats['e2_mean']:.2e} ± {stats['e2_std']:.1e} | "
        f"{stats['cost_mean']:.3f} ± {stats['cost_std']:.3f} | {fmt(stats['steps_to_reach_median'], 1)} / "
        f"{fmt(stats['steps_to_reach_p95'], 1)} / {fmt(stats['steps_to_reach_max'], 0)} | "
        f"{100 * stats['collision_episodes']:.1f} % |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000, help="reachability episodes (seeds 0..N-1)")
    parser.add_argument("--ablation-episodes", type=int, default=200, help="fixed-base ablation episodes")
    parser.add_argument("--light-episodes", type=int, default=100, help="episodes on a 40 kg base (0: skip)")
    parser.add_argument(
        "--clearance", type=float, default=0.05, help="controller clearance (m) of the main run"
    )
    parser.add_argument("--output", default="benchmarks/results/reachability.md")
    args = parser.parse_args()
    if args.episodes < 1 or args.ablation_episodes < 0 or args.light_episodes < 0:
        raise ValueError("--episodes must be >= 1 and the other counts >= 0")
    ablation = min(args.ablation_episodes, args.episodes)

    results: dict[str, Any] = {}
    main_label = f"generalized, clearance {args.clearance} m, 400 kg"
    summary, details, wall = run(args.episodes, {}, "generalized", args.clearance, True, main_label)
    main_stats = reach_stats(summary, details)
    results["reachability"] = {"stats": main_stats, "wall_s": wall}
    relative = [v for d in details for v in d["jacobian_relative_difference"]]
    prediction = {
        name: [v for d in details for v in d["prediction_error"][name]]
        for name in ("generalized", "fixed_base")
    }
    results["jacobians"] = {
        "relative_difference": percentiles(relative),
        "prediction_error": {name: prediction_stats(values) for name, values in prediction.items()},
    }
    failures = [
        {**{"seed": ep.seed, "e1": ep.e1, "e2": ep.e2, "collisions": ep.collisions}, **d}
        for ep, d in zip(summary.episodes, details)
        if not ep.success
    ]
    for failure in failures:
        failure.pop("jacobian_relative_difference"), failure.pop("prediction_error")
    results["failures"] = failures

    rows = {
        main_label: reach_stats(EvaluationSummary(ENV_ID, summary.episodes[:ablation]), details[:ablation])
    }
    variants = [(ablation, 400.0, "fixed_base", args.clearance)]
    if args.clearance > 0:
        variants.append((ablation, 400.0, "generalized", 0.0))
    variants += [(args.light_episodes, 40.0, jacobian, args.clearance) for jacobian in JACOBIAN_TYPES]
    walls = {}
    for episodes, mass, jacobian, clearance in variants:
        if episodes:
            label = f"{jacobian}, clearance {clearance} m, {mass:.0f} kg"
            s, d, walls[label] = run(episodes, {"base_mass": mass}, jacobian, clearance, False, label)
            rows[label] = reach_stats(s, d)
    results["ablation"] = rows
    results["ablation_wall_s"] = walls

    command = (
        f"python benchmarks/reachability.py --episodes {args.episodes} "
        f"--ablation-episodes {args.ablation_episodes} "
        f"--light-episodes {args.light_episodes} --clearance {args.clearance}"
    )
    machine = f"{platform.machine()}, {platform.processor() or 'cpu'}, 2-core CPU shared with other jobs"
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    results["meta"] = {"command": command, "date": date, "machine": machine, "threshold_m": THRESHOLD}

    s = main_stats
    jac = results["jacobians"]
    lines = [
        "# Reachability of the SpaceRobotDualArm-v0 goals (model-based JacobianController)",
        "",
        f"Command: `{command}`  ",
        f"Date: {date}; machine: {machine}; wall time {wall:.0f} s for the reachability run.",
        "",
        "The controller is **model-based**: damped least squares on the simulator's generalized Jacobian",
        "(`sb3_cher.controllers.JacobianController`, default gain 0.5/dt = 10 1/s, damping 0.05 m,",
        "joint speeds within the policy's bound `action_scale * joint_velocity_limits`).",
        "Episodes: seeds 0..N-1, default env options, 100 steps of 0.05 s (5 s), run by",
        "`sb3_cher.evaluation.run_episode` as `sb3-cher eval --model jacobian --seed 0` does.",
        "",
        "## 1. Reachability",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| episodes | {int(s['episodes'])} |",
        f"| **reached at the end (both arms within {THRESHOLD} m)** | **{100 * s['success_rate']:.1f} %** |",
        f"| reached at some step | {100 * s['reached_any_time']:.1f} % |",
        f"| final e1 (m), mean ± std / max | {s['e1_mean']:.2e} ± {s['e1_std']:.1e} / {s['e1_max']:.2e} |",
        f"| final e2 (m), mean ± std / max | {s['e2_mean']:.2e} ± {s['e2_std']:.1e} / {s['e2_max']:.2e} |",
        f"| episodic cost (Eq. 8), mean ± std | {s['cost_mean']:.3f} ± {s['cost_std']:.3f} |",
        f"| episodes with a collision | {100 * s['collision_episodes']:.1f} % "
        f"({s['collision_steps_total']} steps) |",
        f"| steps to reach both goals, median / p95 / max | {fmt(s['steps_to_reach_median'], 1)} / "
        f"{fmt(s['steps_to_reach_p95'], 1)} / {fmt(s['steps_to_reach_max'], 0)} (of 100) |",
        f"| initial goal distance (farther arm), mean / max (m) | {s['initial_distance_mean']:.3f} / "
        f"{s['initial_distance_max']:.3f} |",
        "",
    ]
    if failures:
        lines += [
            f"Failed episodes ({len(failures)}):",
            "",
            "| seed | e1 (m) | e2 (m) | initial e1 / e2 (m) | collision steps "
            "| min joint-limit margin (rad) | reached at step |",
            "|---|---|---|---|---|---|---|",
        ]
        for f in failures:
            lines.append(
                f"| {f['seed']} | {f['e1']:.4f} | {f['e2']:.4f} | "
                f"{f['initial_e1']:.3f} / {f['initial_e2']:.3f} | "
                f"{f['collisions']} | {f['min_joint_limit_margin']:.3f} | {f['steps_to_reach'] or '-'} |"
            )
        lines.append("")
    else:
        lines += ["No episode failed.", ""]
    rd, pg, pf = (
        jac["relative_difference"],
        jac["prediction_error"]["generalized"],
        jac["prediction_error"]["fixed_base"],
    )
    lines += [
        "## 2. Momentum-aware vs fixed-base Jacobian on this 400 kg base",
        "",
        f"Over {rd['n']} states visited by the controller (every {JACOBIAN_SAMPLE_EVERY}th step):",
        "",
        "| ‖J* − J_m‖_F / ‖J_m‖_F | mean | median | p95 | max |",
        "|---|---|---|---|---|",
        f"| visited states | {quartet(rd)} |",
        "",
        "| one-step tip displacement prediction error | aggregate | median | p95 |",
        "|---|---|---|---|",
        f"| J* (generalized) | {pg['aggregate']:.4f} | {pg['median']:.4f} | {pg['p95']:.4f} |",
        f"| J_m (fixed base) | {pf['aggregate']:.4f} | {pf['median']:.4f} | {pf['p95']:.4f} |",
        "",
        f"Prediction error of ‖J q̇_cmd dt − Δx‖ relative to ‖Δx‖ over the {pg['n']} sampled steps whose",
        f"tips moved more than {1000 * MOVING:.0f} mm, with q̇_cmd the commanded joint speeds and Δx the",
        "tool tips' actual displacement in one control step (aggregate: sum of errors over sum of",
        "displacements). Ratio fixed-base / generalized (aggregate): "
        f"{pf['aggregate'] / pg['aggregate']:.1f}.",
        "",
        "## 3. Ablation: fixed-base Jacobian, no clearance rows, and a 40 kg base",
        "",
        "Same seeds (0..N-1) for each row; feedback at 20 Hz corrects what the Jacobian mispredicts.",
        "",
        "| controller, base mass | episodes | reached | final e1 (m) | final e2 (m) | cost "
        "| steps to reach median / p95 / max | collision episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [comparison_row(label, row) for label, row in rows.items()]
    lines.append("")
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text("\n".join(lines))
    output.with_suffix(".json").write_text(json.dumps(results, indent=2))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
