"""Time to solve SpaceRobotDualArm-v0: CHER-P against SB3 configurations, several seeds, like for like.

Configurations (each trained with ``sb3-cher train`` from its committed config):

- ``CHER-P``: ``zoo_configs/cher.yml`` (the shipped CHER-P's settings: 40 gradient steps every 2 episodes);
- ``TD3+HER, CHER schedule``: ``zoo_configs/td3_her_cher_schedule.yml``, SB3's TD3 + ``HerReplayBuffer`` with
  CHER-P's update schedule, batch, network and gammas, VecNormalize and Gaussian noise;
- ``TQC+HER, CHER schedule``: ``zoo_configs/tqc_her_cher_schedule.yml``, sb3-contrib's TQC the same way;
- ``TQC+HER, rl-zoo``: ``zoo_configs/tqc_her_rlzoo.yml``, rl-zoo's own TQC settings for its reach task (one
  gradient step per env step).

Every run is evaluated every ``--eval-freq`` env steps on ``--eval-episodes`` episodes at the paper's 0.05 m
success test; it stops once ``--consecutive`` evaluations in a row reach ``--target`` (the time to the target
is that of the last of them) or after ``--budget-minutes``. ``--parallel`` runs share the machine at a time
(one torch thread each), in the order seed by seed, configuration by configuration, so every configuration
meets the same load. Each finished run writes ``result.json`` into its folder under ``--log-root``; a run
with one is not run again, so an interrupted benchmark resumes where it stopped.

The report (``time_to_solve.md``, ``time_to_solve.csv``, ``time_to_solve.png`` under ``--output``) gives per
configuration the median and range of env steps and wall-clock minutes to the target over its seeds (a
run that did not reach it counts as more than its budget), and the ratio of CHER-P's median wall-clock to
the best other configuration's.

The ablation (``ABLATIONS``, run with ``--runs`` and their names) trains CHER-P's own config with one
ingredient removed through a ``--hyperparams`` override: observation normalisation, random exploration,
the action L2 penalty, the cost critic (``cost_method='none'``) or the threshold curriculum. Its table (and
``time_to_solve_ablation.png``) comes after the baselines'; the report covers every finished run under
``--log-root``, so an ablation run with CHER-P in the same log root is compared on the same load.

Usage::

    python benchmarks/time_to_solve.py --seeds 0 1 2 3 4 --budget-minutes 15 --output benchmarks/results
    python benchmarks/time_to_solve.py --seeds 0 1 2 --budget-minutes 12 --runs CHER-P \
        "CHER-P without observation normalisation" "CHER-P without random exploration" \
        "CHER-P without action L2" "CHER-P without the cost critic" "CHER-P without the curriculum" \
        --log-root logs/time_to_solve_ablation --output benchmarks/results/time_to_solve_ablation
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.runs import RunCurves, read_run

REPO = Path(__file__).resolve().parents[1]
#: configuration name -> (rl-zoo algorithm, config file, folder name)
BASELINES = {
    "CHER-P": ("cher", "zoo_configs/cher.yml", "cher_p"),
    "TD3+HER, CHER schedule": ("td3", "zoo_configs/td3_her_cher_schedule.yml", "td3_her_cher_schedule"),
    "TQC+HER, CHER schedule": ("tqc", "zoo_configs/tqc_her_cher_schedule.yml", "tqc_her_cher_schedule"),
    "TQC+HER, rl-zoo": ("tqc", "zoo_configs/tqc_her_rlzoo.yml", "tqc_her_rlzoo"),
}
#: the ablation: CHER-P's config with one ingredient removed, name -> (``--hyperparams`` item, folder name)
ABLATIONS = {
    "CHER-P without observation normalisation": (
        "policy_kwargs:dict(net_arch=[256, 256, 256], share_cost_trunk=False, normalize_observations=False)",
        "ablation_no_normalisation",
    ),
    "CHER-P without random exploration": ("random_exploration:0.0", "ablation_no_random_exploration"),
    "CHER-P without action L2": ("action_l2:0.0", "ablation_no_action_l2"),
    "CHER-P without the cost critic": ("cost_method:'none'", "ablation_no_cost_critic"),
    "CHER-P without the curriculum": ("callback:None", "ablation_no_curriculum"),
}
#: every configuration: name -> (rl-zoo algorithm, config file, folder name, ``--hyperparams`` items)
RUNS = {name: (*spec, ()) for name, spec in BASELINES.items()} | {
    name: ("cher", "zoo_configs/cher.yml", folder, (override,))
    for name, (override, folder) in ABLATIONS.items()
}


@dataclass(frozen=True)
class Run:
    """One configuration at one seed."""

    name: str
    seed: int
    folder: Path

    @property
    def algo(self) -> str:
        return RUNS[self.name][0]

    @property
    def result_file(self) -> Path:
        return self.folder / "result.json"

    def curves(self, env_id: str) -> RunCurves:
        return read_run(self.folder / self.algo / f"{env_id}_1")


def launch(run: Run, args: argparse.Namespace) -> subprocess.Popen:
    if run.folder.exists():  # an interrupted run (no result.json): start it again from nothing
        shutil.rmtree(run.folder)
    run.folder.mkdir(parents=True)
    cmd = [
        sys.executable, "-m", "sb3_cher.cli", "train", "--algo", run.algo, "--env", args.env,
        "--conf-file", str(REPO / RUNS[run.name][1]), "--seed", str(run.seed), "-f", str(run.folder),
        "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
        "--eval-env-kwargs", "distance_threshold:0.05", "--num-threads", "1", "-n", str(args.max_steps),
    ]  # fmt: skip
    if RUNS[run.name][3]:
        cmd += ["--hyperparams", *RUNS[run.name][3]]
    print(f"[{run.name} seed {run.seed}] {' '.join(cmd)}", flush=True)
    log = open(run.folder / "train.log", "w")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)


def finish(run: Run, args: argparse.Namespace, started: float, reached: tuple[float, float] | None) -> dict:
    """Write and return the run's ``result.json``."""
    try:
        curves = run.curves(args.env)
        success = [float(x) for x in curves.eval_success]
        steps = [float(x) for x in curves.eval_steps]
    except (FileNotFoundError, KeyError, ValueError):
        success, steps = [], []
    result = {
        "name": run.name,
        "seed": run.seed,
        "reached": reached is not None,
        "env_steps": None if reached is None else reached[0],
        "wall_s": None if reached is None else reached[1],
        "budget_minutes": args.budget_minutes,
        "run_wall_s": time.time() - started,
        "eval_steps": steps,
        "eval_success": success,
        "target": args.target,
        "consecutive": args.consecutive,
        "eval_episodes": args.eval_episodes,
        "finished_utc": f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M}",
    }
    run.result_file.write_text(json.dumps(result, indent=1))
    return result


def run_queue(queue: list[Run], args: argparse.Namespace) -> None:
    """Run ``queue`` with at most ``--parallel`` runs at a time."""
    active: dict[int, tuple[Run, subprocess.Popen, float]] = {}
    while queue or active:
        while queue and len(active) < args.parallel:
            run = queue.pop(0)
            active[id(run)] = (run, launch(run, args), time.time())
        time.sleep(10)
        for key, (run, proc, started) in list(active.items()):
            try:
                reached = run.curves(args.env).first_sustained(args.target, args.consecutive)
            except (FileNotFoundError, KeyError, ValueError):
                reached = None
            over = time.time() - started > args.budget_minutes * 60
            if reached is None and not over and proc.poll() is None:
                continue
            if proc.poll() is None:
                proc.terminate()
            proc.wait()
            result = finish(run, args, started, reached)
            outcome = (
                f"reached at {result['env_steps']:.0f} steps, {result['wall_s'] / 60:.1f} min"
                if reached
                else "not reached"
            )
            print(f"[{run.name} seed {run.seed}] {outcome}", flush=True)
            del active[key]


def _ranked(values: list[float | None], scale: float) -> list[float]:
    """``values / scale`` sorted, a run that did not reach the target (None) counted as infinite."""
    return sorted(v / scale for v in values if v is not None) + [np.inf] * sum(v is None for v in values)


def _median_text(values: list[float | None], scale: float, fmt) -> str:
    """Median and range of ``values``; ``fmt`` writes one value (infinite: not reached)."""
    ranked = _ranked(values, scale)
    return f"{fmt(float(np.median(ranked)))} ({fmt(ranked[0])} - {fmt(ranked[-1])})"


def _format_steps(value: float) -> str:
    return f"{value:.0f}" if np.isfinite(value) else "not reached"


def _format_minutes(value: float, budget: float) -> str:
    return f"{value:.1f} min" if np.isfinite(value) else f"> {budget:g} min"


def plot_success(
    curves: dict[Run, RunCurves], args: argparse.Namespace, path: Path, title: str = "time to solve"
) -> None:
    """Evaluation success against env steps and against wall-clock, one colour per configuration and one
    line per seed."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colours = {name: f"C{i}" for i, name in enumerate(RUNS)}
    labelled: set[str] = set()
    for run, c in curves.items():
        label = None if run.name in labelled else run.name
        labelled.add(run.name)
        walls = c.wall_time_at(c.eval_steps) / 60.0
        axes[0].plot(
            c.eval_steps, c.eval_success, "o-", ms=3, color=colours[run.name], label=label, alpha=0.8
        )
        axes[1].plot(walls, c.eval_success, "o-", ms=3, color=colours[run.name], alpha=0.8)
    for ax, xlabel in zip(axes, ("env steps", "wall-clock (min)")):
        ax.axhline(args.target, color="grey", ls=":", lw=1)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"eval success ({args.eval_episodes} episodes, 0.05 m)")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{args.env}: {title} (one line per seed)")
    save_figure(fig, path)


def report(runs: list[Run], args: argparse.Namespace, output: Path) -> str:
    results = [json.loads(r.result_file.read_text()) for r in runs if r.result_file.is_file()]
    by_name: dict[str, list[dict]] = {}
    for result in results:
        by_name.setdefault(result["name"], []).append(result)
    with open(output / "time_to_solve.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["run", "seed", "eval_env_steps", "success_rate"])
        for result in results:
            for steps, success in zip(result["eval_steps"], result["eval_success"]):
                writer.writerow([result["name"], result["seed"], int(steps), f"{success:.3f}"])
    curves = {}
    for run in runs:
        if run.result_file.is_file():
            try:
                curves[run] = run.curves(args.env)
            except (FileNotFoundError, KeyError, ValueError):
                pass
    baseline_curves = {run: c for run, c in curves.items() if run.name in BASELINES}
    if baseline_curves:
        plot_success(baseline_curves, args, output / "time_to_solve.png")
    ablation_curves = {run: c for run, c in curves.items() if run.name in ABLATIONS or run.name == "CHER-P"}
    if any(run.name in ABLATIONS for run in ablation_curves):
        plot_success(ablation_curves, args, output / "time_to_solve_ablation.png", "CHER-P ablation")
    lines = [
        f"# Time to solve {args.env} (eval success >= {args.target:.0%} at 0.05 m in "
        f"{args.consecutive} consecutive evaluations)",
        "",
        f"Command: `python benchmarks/time_to_solve.py {shlex.join(sys.argv[1:])}`  ",
        f"Report written {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; machine: "
        f"{platform.machine()}, {os.cpu_count()} cores (shared), {args.parallel} runs at a time, one torch "
        f"thread each; evaluations every {args.eval_freq} env steps on {args.eval_episodes} episodes; a "
        f"budget of {args.budget_minutes:g} min per run.",
        "",
        *_table_header(),
    ]
    medians = {name: _table_row(by_name.get(name, []), args, lines) for name in BASELINES}
    medians = {name: median for name, median in medians.items() if median is not None}
    others = {n: m for n, m in medians.items() if n != "CHER-P"}
    if "CHER-P" in medians and others:
        best = min(others, key=others.get)
        if np.isfinite(medians["CHER-P"]) and np.isfinite(others[best]):
            ratio = f"**{medians['CHER-P'] / others[best]:.2f}**"
        elif np.isfinite(medians["CHER-P"]):
            bound = medians["CHER-P"] / (args.budget_minutes * 60)
            ratio = f"below {bound:.2f} (the best other median is over the budget)"
        else:
            ratio = "undefined (CHER-P's median is over the budget)"
        lines += ["", f"CHER-P's median wall-clock / the best other configuration's ({best}): {ratio}."]
    if any(name in by_name for name in ABLATIONS):
        lines += [
            "",
            "## Ablation: CHER-P with one ingredient removed",
            "",
            "Each row is CHER-P's config (`zoo_configs/cher.yml`) with one `--hyperparams` override; seeds "
            "as listed, the same budget and evaluations. Curves: `time_to_solve_ablation.png`.",
            "",
            *_table_header("override"),
        ]
        for name, (override, _) in ABLATIONS.items():
            _table_row(by_name.get(name, []), args, lines, f"`{override}`")
    lines += [
        "",
        "Per run: `result.json` in each run's folder; curves: `time_to_solve.png`; raw: `time_to_solve.csv`.",
    ]
    text = "\n".join(lines) + "\n"
    (output / "time_to_solve.md").write_text(text)
    return text


#: the columns of a configuration's row (:func:`_table_row`)
TABLE_COLUMNS = (
    "configuration", "seeds run", "reached", "env steps to target, median (range)",
    "wall-clock to target, median (range)", "best evaluation per run", "env steps trained per run",
)  # fmt: skip


def _table_header(*extra: str) -> list[str]:
    """The Markdown header of a table of configurations: :data:`TABLE_COLUMNS`, then ``extra``."""
    columns = (*TABLE_COLUMNS, *extra)
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _table_row(group: list[dict], args: argparse.Namespace, lines: list[str], *extra: str) -> float | None:
    """Append one configuration's row (its runs ``group``) to ``lines``; return its median wall-clock (s,
    infinite if over the budget), or ``None`` without runs."""
    group = sorted(group, key=lambda r: r["seed"])
    if not group:
        return None
    walls = [r["wall_s"] for r in group]
    steps = [r["env_steps"] for r in group]
    step_text = _median_text(steps, 1.0, _format_steps)
    wall_text = _median_text(walls, 60.0, lambda x: _format_minutes(x, args.budget_minutes))
    reached = sum(r["reached"] for r in group)
    seeds = ", ".join(str(r["seed"]) for r in group)
    best = " / ".join(f"{max(r['eval_success'], default=0.0):.2f}" for r in group)
    trained = " / ".join(f"{max(r['eval_steps'], default=0.0) / 1000:.0f}k" for r in group)
    cells = (
        group[0]["name"],
        seeds,
        f"{reached} of {len(group)}",
        step_text,
        wall_text,
        best,
        trained,
        *extra,
    )
    lines.append("| " + " | ".join(cells) + " |")
    return float(np.median(_ranked(walls, 1.0)))


def _finished_runs(log_root: Path) -> list[Run]:
    """Every run under ``log_root`` with a ``result.json``, whatever the command line asked for."""
    runs = []
    for name, spec in RUNS.items():
        for result in sorted((log_root / spec[2]).glob("seed*/result.json")):
            runs.append(Run(name, int(result.parent.name.removeprefix("seed")), result.parent))
    return runs


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="SpaceRobotDualArm-v0")
    parser.add_argument(
        "--runs", nargs="+", default=list(BASELINES), choices=list(RUNS), metavar="NAME",
        help="configurations to run (default: the baselines; the ablation's names are in ABLATIONS)",
    )  # fmt: skip
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--target", type=float, default=0.9)
    parser.add_argument("--consecutive", type=int, default=2)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--max-steps", type=int, default=300_000)
    parser.add_argument("--budget-minutes", type=float, default=15.0)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--log-root", default="logs/time_to_solve")
    parser.add_argument("--output", default="benchmarks/results")
    parser.add_argument("--report-only", action="store_true", help="write the report from finished runs")
    args = parser.parse_args()
    if args.parallel < 1 or args.consecutive < 1 or not 0 < args.target <= 1:
        parser.error("--parallel and --consecutive must be >= 1 and --target in (0, 1]")
    log_root = (REPO / args.log_root).resolve()
    output = (REPO / args.output).resolve()
    output.mkdir(parents=True, exist_ok=True)
    runs = [
        Run(name, seed, log_root / RUNS[name][2] / f"seed{seed}") for seed in args.seeds for name in args.runs
    ]
    if not args.report_only:
        queue = [r for r in runs if not r.result_file.is_file()]
        print(f"{len(runs) - len(queue)} of {len(runs)} runs already done; running {len(queue)}", flush=True)
        run_queue(queue, args)
    print(report(_finished_runs(log_root), args, output))
    return 0


if __name__ == "__main__":
    sys.exit(main())
