"""HER, HER-R+C, CHER-P and CHER-L on constrained goal environments that CHER was not tuned on.

Every run trains one method on one env with one seed, evaluates it every ``--eval-freq`` env steps
on ``--curve-episodes`` fixed test episodes (seeds 10_000 + i, deterministic policy) and at the end
on ``--eval-episodes`` of them, and writes its curves and final figures as one JSON file in
``--runs-dir`` (a run whose file exists is not run again, so the benchmark can be resumed or
extended with more seeds). The report (a markdown table of success, episodic cost, env steps and
wall time, the goals (CHER against plain HER: success, cost, env steps) checked on the measured
figures, and one PNG per env with success, cost and CHER-L's multiplier against env steps) is
written from every JSON file found.

Methods (``--methods``):

- ``HER``: plain HER (``cost_method="none"``), the reference;
- ``HER-R+C``: HER trained on ``r - kappa c`` with a fixed ``kappa`` (``--reward-cost-coef``);
- ``CHER-P``: the penalty method, one run per ``--penalty-coefs`` value;
- ``CHER-L``: the Lagrangian method with the env's cost limit (``--cost-limit`` or the default below).

``--action-l2`` repeats every method with each given actor action-L2 weight (``default``: CHER's
default, not passed), to measure the "never approach" collapse of CHER-P with default arguments.

Usage::

    python benchmarks/constrained_goal_envs.py --envs ConstrainedPointDetour-v0 --seeds 0 1 2 3 4 \\
        --action-l2 default 0 --runs-dir logs/constrained_goal_envs --output benchmarks/results
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: Per-env training settings. The point detour env uses the set-up of the measured collapse case (net
#: 64x64, batch 128, gamma 0.95, 400 random steps, 40k steps; everything else CHER's default); the point
#: goal env zoo_configs/cher.yml's; the point wall env the detour's (its own steps); panda reach uses
#: rl-zoo's PandaReach settings (net 64x64, batch 256, gamma 0.95, 1000 random steps, 20k steps).
ENV_SETTINGS: dict[str, dict[str, Any]] = {
    "ConstrainedPointDetour-v0": {
        "timesteps": 40_000,
        "cost_limit": 1.0,
        "kwargs": {"batch_size": 128, "gamma": 0.95, "learning_starts": 400},
    },
    "ConstrainedPointGoal-v0": {
        "timesteps": 20_000,
        "cost_limit": 1.0,
        # zoo_configs/cher.yml's settings for this env (one episode, then 10 gradient steps), with
        # which CHER-P collapsed before penalty_ramp_success (docs/algorithms/cher.md)
        "kwargs": {
            "batch_size": 256,
            "learning_starts": 500,
            "train_freq": (1, "episode"),
            "gradient_steps": 10,
        },
    },
    "ConstrainedPointWall-v0": {
        # plain HER on the screening seed 7 (not a reported seed) was at 100 % from the first
        # evaluation (2500 steps) of 20 000; 10 000 is 4x that, as the detour task's 12 500 is for its
        # 3750 (benchmarks/results/constrained_goal_envs_defaults_wall.md)
        "timesteps": 10_000,
        # a budget of about a fifth of plain HER's cost on the straight path (2.6 per episode), as
        # 1.0 is for the detour task's 7
        "cost_limit": 0.5,
        "kwargs": {"batch_size": 128, "gamma": 0.95, "learning_starts": 400},
    },
    "ConstrainedPandaReach-v0": {
        "timesteps": 20_000,
        "cost_limit": 0.1,
        "kwargs": {"batch_size": 256, "gamma": 0.95, "learning_starts": 1000},
    },
    "ConstrainedPandaPush-v0": {
        "timesteps": 300_000,
        "cost_limit": 2.0,
        "kwargs": {"batch_size": 256, "gamma": 0.95, "learning_starts": 1000},
    },
    "ConstrainedPandaPushNear-v0": {
        # plain HER on the screening seed 7 (not a reported seed): 0.67 at 50 000 and 90 000 steps
        # (30 test episodes), while on the full 0.3 m range it stayed at 0.07-0.17 up to 90 000
        "timesteps": 100_000,
        # about a fifth of plain HER's cost on seed 7 (15 per 50-step episode), as for the other tasks
        "cost_limit": 3.0,
        "kwargs": {"batch_size": 256, "gamma": 0.95, "learning_starts": 1000},
    },
}
NET_ARCH = [64, 64]
EVAL_SEED = 10_000
METHODS = ("HER", "HER-R+C", "CHER-P", "CHER-L")


@dataclass
class RunSpec:
    """One training run: which env, method (with its coefficients), seed and steps."""

    env_id: str
    method: str
    seed: int
    timesteps: int
    eval_freq: int
    curve_episodes: int
    eval_episodes: int
    cher_kwargs: dict[str, Any] = field(default_factory=dict)
    label: str = ""

    @property
    def file_name(self) -> str:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.label)
        return f"{self.env_id}__{safe}__seed{self.seed}.json"


def method_kwargs(method: str, args: argparse.Namespace, env_id: str) -> list[tuple[str, dict[str, Any]]]:
    """``(label, CHER keyword arguments)`` of each run of ``method`` (several for a penalty sweep)."""
    if method == "HER":
        return [("HER", {"cost_method": "none"})]
    if method == "HER-R+C":
        kappa = args.reward_cost_coef
        return [
            (
                f"HER-R+C k={kappa:g}",
                {"cost_method": "none", "reward_plus_cost": True, "reward_cost_coef": kappa},
            )
        ]
    if method == "CHER-P":
        return [
            (f"CHER-P lp={coef:g}", {"cost_method": "penalty", "penalty_coef": coef})
            for coef in args.penalty_coefs
        ]
    if method == "CHER-L":
        limit = args.cost_limit if args.cost_limit is not None else ENV_SETTINGS[env_id]["cost_limit"]
        return [(f"CHER-L d={limit:g}", {"cost_method": "lagrangian", "cost_limit": limit})]
    raise ValueError(f"unknown method {method!r}; choose from {METHODS}")


def build_specs(args: argparse.Namespace) -> list[RunSpec]:
    specs = []
    for env_id in args.envs:
        if env_id not in ENV_SETTINGS:
            raise SystemExit(f"no settings for env {env_id!r}; known: {sorted(ENV_SETTINGS)}")
        timesteps = args.timesteps or ENV_SETTINGS[env_id]["timesteps"]
        for method in args.methods:
            for label, kwargs in method_kwargs(method, args, env_id):
                for l2 in args.action_l2:
                    run_kwargs = {**kwargs, **args.set}
                    run_label = label + "".join(f" {key}={value}" for key, value in args.set.items())
                    if l2 != "default":
                        run_kwargs["action_l2"] = float(l2)
                        run_label = f"{label} l2={float(l2):g}"
                    for seed in args.seeds:
                        specs.append(
                            RunSpec(
                                env_id=env_id,
                                method=method,
                                seed=seed,
                                timesteps=timesteps,
                                eval_freq=args.eval_freq,
                                curve_episodes=args.curve_episodes,
                                eval_episodes=args.eval_episodes,
                                cher_kwargs=run_kwargs,
                                label=run_label,
                            )
                        )
    return specs


# --------------------------------------------------------------------------------------------------
# One run (in a worker process)
# --------------------------------------------------------------------------------------------------
def evaluate(model: Any, env: Any, n_episodes: int) -> dict[str, float]:
    """Success at the end of the episode and episodic cost over fixed test episodes (deterministic)."""
    successes, costs = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=EVAL_SEED + episode)
        done, cost, info = False, 0.0, {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            cost += float(info["cost"])
            done = terminated or truncated
        successes.append(float(info["is_success"]))
        costs.append(cost)
    return {
        "success": float(np.mean(successes)),
        "cost_mean": float(np.mean(costs)),
        "cost_std": float(np.std(costs)),
        "episodes": n_episodes,
    }


def run_one(spec: RunSpec, runs_dir: str, command: str) -> str:
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    import sb3_cher  # noqa: F401  (registers the environments)
    from sb3_cher.cher import CHER

    th.set_num_threads(1)
    env = gym.make(spec.env_id)
    eval_env = gym.make(spec.env_id)
    settings = ENV_SETTINGS[spec.env_id]["kwargs"]
    model = CHER(
        "MultiInputPolicy",
        env,
        policy_kwargs={"net_arch": NET_ARCH},
        seed=spec.seed,
        **settings,
        **spec.cher_kwargs,
    )
    curve: list[dict[str, float]] = []
    start = time.perf_counter()
    eval_seconds = [0.0]

    class CurveCallback(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % spec.eval_freq == 0:
                eval_start = time.perf_counter()
                point = evaluate(self.model, eval_env, spec.curve_episodes)
                eval_seconds[0] += time.perf_counter() - eval_start
                point.update(
                    steps=self.num_timesteps,
                    train_wall_s=time.perf_counter() - start - eval_seconds[0],
                    multiplier=float(self.model.lagrange_multiplier),
                    train_ep_cost=float(np.mean(self.model.ep_cost_buffer))
                    if self.model.ep_cost_buffer
                    else 0.0,
                )
                curve.append(point)
            return True

    model.learn(spec.timesteps, callback=CurveCallback())
    train_wall = time.perf_counter() - start - eval_seconds[0]
    final = evaluate(model, eval_env, spec.eval_episodes)
    result = {
        "spec": asdict(spec),
        "final": final,
        "train_wall_s": train_wall,
        "final_multiplier": float(model.lagrange_multiplier),
        "curve": curve,
        "command": command,
        "code": code_version(),
        "date": f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
    }
    path = Path(runs_dir) / spec.file_name
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.rename(path)
    env.close()
    eval_env.close()
    return (
        f"{spec.env_id} {spec.label} seed {spec.seed}: success {final['success']:.2f}, "
        f"cost {final['cost_mean']:.2f}, {train_wall:.0f} s"
    )


def code_version() -> str:
    """The commit of the sb3_cher that ran: ``$SB3_CHER_CODE_COMMIT`` (set when it runs from a
    snapshot of a commit) or the repository's HEAD, marked ``+changes`` if the package differs from it."""
    if os.environ.get("SB3_CHER_CODE_COMMIT"):
        return os.environ["SB3_CHER_CODE_COMMIT"]
    import subprocess

    def git(*cmd: str) -> str:
        return subprocess.run(["git", *cmd], cwd=REPO, capture_output=True, text=True).stdout.strip()

    dirty = git("status", "--porcelain", "--", "sb3_cher", "envs")
    return git("rev-parse", "--short", "HEAD") + ("+changes" if dirty else "")


def _run_one_star(item: tuple[RunSpec, str, str]) -> str:
    return run_one(*item)


# --------------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------------
def steps_to_success(curve: list[dict[str, float]], threshold: float) -> float:
    """Env steps of the first curve evaluation with success >= ``threshold`` (NaN if never)."""
    for point in curve:
        if point["success"] >= threshold:
            return float(point["steps"])
    return float("nan")


def _fmt_range(values: list[float], digits: int = 2, percent: bool = False) -> str:
    values = [v for v in values if np.isfinite(v)]
    if not values:
        return "never"
    scale = 100 if percent else 1
    unit = " %" if percent else ""
    mean = np.mean(values) * scale
    if len(values) == 1:
        return f"{mean:.{digits}f}{unit}"
    return f"{mean:.{digits}f}{unit} ({min(values) * scale:.{digits}f}-{max(values) * scale:.{digits}f})"


def load_results(runs_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(runs_dir.glob("*.json"))]


def write_report(
    results: list[dict[str, Any]],
    output: Path,
    target: float,
    notes: list[str] = (),
    name: str = "constrained_goal_envs",
) -> str:
    by_env: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in results:
        by_env.setdefault(r["spec"]["env_id"], {}).setdefault(r["spec"]["label"], []).append(r)
    lines = [
        "# Constrained goal environments: HER, HER-R+C, CHER-P, CHER-L",
        "",
        "Commands that made the runs (each skips the runs whose file exists):",
        "",
        *[f"    {c}" for c in sorted({r.get("command", "(not recorded)") for r in results})],
        "",
        "Code (sb3_cher commit) of the runs: "
        + ", ".join(sorted({r.get("code", "(not recorded)") for r in results})),
        "",
        *[line for note in notes for line in (note, "")],
        f"Report written {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC from "
        f"{len(results)} runs; machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs, "
        "one torch thread per run. Network 64x64 (actor and critics), CHER's defaults otherwise "
        "except the per-env settings of `ENV_SETTINGS` in the script.",
        "",
        "Success: at the end of the episode; cost: episodic, summed `info['cost']`; both on the final "
        "evaluation's fixed test episodes (seeds 10000+i, deterministic policy), mean over seeds with "
        f"(min-max over seeds). Steps to {target:.0%}: first curve evaluation at or above it (median over "
        "the seeds that reach it; 'never' if none). Wall time: training only, evaluations excluded.",
        "",
    ]
    for env_id, runs in sorted(by_env.items()):
        lines += [
            f"## {env_id}",
            "",
            "| run | seeds | test episodes | success | episodic cost | "
            f"env steps to {target:.0%} | env steps | train wall (min) | final λ |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for label, rows in sorted(
            runs.items(), key=lambda kv: (METHODS.index(kv[1][0]["spec"]["method"]), kv[0])
        ):
            seeds = sorted(r["spec"]["seed"] for r in rows)
            to_target = [steps_to_success(r["curve"], target) for r in rows]
            reached = [s for s in to_target if np.isfinite(s)]
            lam = [r["final_multiplier"] for r in rows]
            lines.append(
                f"| {label} | {','.join(map(str, seeds))} | {rows[0]['final']['episodes']} | "
                f"{_fmt_range([r['final']['success'] for r in rows], 1, percent=True)} | "
                f"{_fmt_range([r['final']['cost_mean'] for r in rows])} | "
                f"{f'{np.median(reached):.0f} ({len(reached)}/{len(rows)} seeds)' if reached else 'never'} | "
                f"{rows[0]['spec']['timesteps']} | {_fmt_range([r['train_wall_s'] / 60 for r in rows], 1)} | "
                f"{_fmt_range(lam) if rows[0]['spec']['method'] == 'CHER-L' else '-'} |"
            )
        lines += ["", *goal_lines(runs, target), ""]
        plot_env(env_id, runs, output / f"{name}_{env_id}.png", target)
        lines += [f"![{env_id}]({name}_{env_id}.png)", ""]
    text = "\n".join(lines)
    (output / f"{name}.md").write_text(text)
    return text


def goal_lines(runs: dict[str, list[dict[str, Any]]], target: float) -> list[str]:
    """The goals, checked per seed against plain HER with the same action-L2 setting."""
    out = [
        "Goals (every seed of each CHER run against the mean of plain HER with the same `action_l2`):",
        "",
    ]
    references = {
        rows[0]["spec"]["cher_kwargs"].get("action_l2"): rows
        for rows in runs.values()
        if rows[0]["spec"]["method"] == "HER"
    }
    for label, rows in sorted(runs.items()):
        method = rows[0]["spec"]["method"]
        if method not in ("CHER-P", "CHER-L"):
            continue
        her = references.get(rows[0]["spec"]["cher_kwargs"].get("action_l2"))
        if her is None:
            out.append(f"- {label}: no plain HER run with the same action_l2 to compare with")
            continue
        her_success = np.mean([r["final"]["success"] for r in her])
        her_cost = np.mean([r["final"]["cost_mean"] for r in her])
        her_steps = np.nanmedian([steps_to_success(r["curve"], target) for r in her] + [np.nan])
        succ = [r["final"]["success"] for r in rows]
        cost = [r["final"]["cost_mean"] for r in rows]
        steps = [steps_to_success(r["curve"], target) for r in rows]
        ok_success = all(s >= 0.9 * her_success for s in succ)
        ok_cost = all(c <= 0.5 * her_cost for c in cost)
        if np.isfinite(her_steps):
            ok_steps = all(np.isfinite(s) and s <= 1.5 * her_steps for s in steps)
            steps_verdict = f"({her_steps:.0f}): {'met' if ok_steps else 'NOT met'}"
        else:
            # nothing to compare with: plain HER itself never got there
            steps_verdict = f"(plain HER never reaches {target:.0%}): not judged (--target sets the level)"
        line = (
            f"- {label}: success ≥ 90 % of HER's ({100 * her_success:.1f} %) in every seed: "
            f"{'met' if ok_success else 'NOT met'} (worst {100 * min(succ):.1f} %); "
            f"cost ≤ 0.5× HER's ({her_cost:.2f}) in every seed: {'met' if ok_cost else 'NOT met'} "
            f"(worst {max(cost):.2f}); steps to {target:.0%} ≤ 1.5× HER's {steps_verdict}"
        )
        if method == "CHER-L":
            limit = rows[0]["spec"]["cher_kwargs"]["cost_limit"]
            within = sum(c <= limit for c in cost)
            line += f"; final cost ≤ limit {limit:g}: {within}/{len(rows)} seeds"
        out.append(line)
    return out


def plot_env(env_id: str, runs: dict[str, list[dict[str, Any]]], path: Path, target: float) -> None:
    from sb3_cher.common.figures import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, (label, rows) in enumerate(sorted(runs.items())):
        color = colors[index % len(colors)]  # one colour per run in every panel
        n = min(len(r["curve"]) for r in rows)
        if n == 0:
            continue
        steps = np.array([p["steps"] for p in rows[0]["curve"][:n]])
        for ax, key in ((axes[0], "success"), (axes[1], "cost_mean"), (axes[2], "multiplier")):
            if key == "multiplier" and rows[0]["spec"]["method"] != "CHER-L":
                continue
            values = np.array([[p[key] for p in r["curve"][:n]] for r in rows])
            ax.plot(steps, values.mean(axis=0), color=color, label=f"{label} ({len(rows)} seeds)")
            ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=color, alpha=0.15)
    axes[0].axhline(target, color="gray", lw=0.8, ls=":")
    axes[0].set_ylabel("eval success")
    axes[1].set_ylabel("eval episodic cost")
    axes[2].set_ylabel("CHER-L multiplier λ")
    for ax in axes:
        ax.set_xlabel("env steps")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    save_figure(fig, path, f"{env_id}: mean over seeds, band min-max")


# --------------------------------------------------------------------------------------------------
def _keyword_argument(parser: argparse.ArgumentParser, item: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--set`` as ``(key, value)``, the value parsed as JSON."""
    key, sep, text = item.partition("=")
    if not sep or not key.isidentifier():
        parser.error(f"--set takes KEY=VALUE with a keyword argument name as KEY, got {item!r}")
    try:
        return key, json.loads(text)
    except json.JSONDecodeError:
        parser.error(f'--set {key}: VALUE must be JSON (0.1, null, true, "text"), got {text!r}')


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``--set`` as a dict of keyword arguments)."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--envs", nargs="+", default=["ConstrainedPointDetour-v0"])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--timesteps", type=int, default=None, help="override the env's training steps")
    parser.add_argument("--eval-freq", type=int, default=5000)
    parser.add_argument("--curve-episodes", type=int, default=30, help="episodes per curve evaluation")
    parser.add_argument("--eval-episodes", type=int, default=100, help="episodes of the final evaluation")
    parser.add_argument("--penalty-coefs", nargs="+", type=float, default=[0.5])
    parser.add_argument("--reward-cost-coef", type=float, default=0.5)
    parser.add_argument("--cost-limit", type=float, default=None, help="CHER-L budget (default: per env)")
    parser.add_argument("--action-l2", nargs="+", default=["default"], help="'default' and/or weights")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a CHER keyword argument for every run (VALUE as JSON: 0.1, null, true), named in its label",
    )
    parser.add_argument(
        "--report-name", default="constrained_goal_envs", help="file stem of the report and its plots"
    )
    parser.add_argument("--target", type=float, default=0.9, help="success level for 'steps to'")
    parser.add_argument("--workers", type=int, default=1, help="runs at the same time (processes)")
    parser.add_argument("--runs-dir", default="logs/constrained_goal_envs")
    parser.add_argument("--output", default="benchmarks/results")
    parser.add_argument("--note", action="append", default=[], help="a paragraph for the report's header")
    parser.add_argument(
        "--report-only", action="store_true", help="only write the report from the runs found"
    )
    args = parser.parse_args(argv)
    for value in args.action_l2:
        if value != "default":
            try:
                if float(value) < 0:
                    raise ValueError
            except ValueError:
                parser.error(f"--action-l2 takes 'default' or weights >= 0, got {value!r}")
    args.set = dict(_keyword_argument(parser, item) for item in args.set)
    if args.eval_freq < 1 or args.eval_episodes < 1 or args.curve_episodes < 1 or args.workers < 1:
        parser.error("--eval-freq, --eval-episodes, --curve-episodes and --workers must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    runs_dir = (REPO / args.runs_dir).resolve()
    runs_dir.mkdir(parents=True, exist_ok=True)
    output = (REPO / args.output).resolve()
    output.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/constrained_goal_envs.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if not args.report_only:
        todo = [s for s in build_specs(args) if not (runs_dir / s.file_name).exists()]
        print(f"{len(todo)} runs to do ({runs_dir})", flush=True)
        if args.workers == 1:
            for spec in todo:
                print(run_one(spec, str(runs_dir), command), flush=True)
        else:
            with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
                for message in pool.imap_unordered(
                    _run_one_star, [(s, str(runs_dir), command) for s in todo]
                ):
                    print(message, flush=True)
    print(write_report(load_results(runs_dir), output, args.target, args.note, args.report_name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
