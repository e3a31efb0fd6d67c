"""What the training experiments (``table1``, ``fig3``) share: options, runs, provenance, aggregation."""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cher.experiments.registry import TASKS, Algorithm, get_task, select_algorithms
from sb3_cher.experiments.runner import BACKENDS, RunOutcome, make_spec, run_all

#: ``--quick`` budgets: (env steps, seeds, test episodes, curve frequency, curve episodes) per task.
QUICK_BUDGETS = {
    "SpaceRobotDualArm-v0": (4_000, 1, 10, 1_000, 3),
    "ConstrainedPointGoal-v0": (1_500, 1, 10, 500, 5),
}
#: Full budgets (the paper: 5 seeds); the steps default to each config's ``n_timesteps``.
FULL_BUDGETS = {
    "SpaceRobotDualArm-v0": (None, 5, 100, 10_000, 10),
    "ConstrainedPointGoal-v0": (None, 5, 100, 2_000, 10),
}


def add_training_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the experiments that train the Table 1 algorithms."""
    parser.add_argument(
        "--env", default="SpaceRobotDualArm-v0", choices=sorted(TASKS), help="task (test env ID)"
    )
    parser.add_argument(
        "--algorithms", nargs="*", default=None, help="algorithm keys (default: all of Table 1)"
    )
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds 0..S-1 (paper: 5)")
    parser.add_argument("--steps", type=int, default=None, help="env steps per run (default: the configs')")
    parser.add_argument("--test-episodes", type=int, default=None, help="test episodes of each final model")
    parser.add_argument("--test-seed", type=int, default=10_000, help="seed of the first test episode")
    parser.add_argument(
        "--curve-freq", type=int, default=None, help="env steps between learning-curve points"
    )
    parser.add_argument("--curve-episodes", type=int, default=None, help="test episodes per curve point")
    parser.add_argument(
        "--quick", action="store_true", help="small budgets (minutes): a check of the machinery"
    )
    parser.add_argument("--workers", type=int, default=2, help="runs at a time on the local pool")
    parser.add_argument(
        "--backend", default="auto", choices=BACKENDS, help="auto: Ray if installed, else local"
    )
    parser.add_argument("--ray-address", default=None, help="address of an existing Ray cluster")
    parser.add_argument("--run-timeout", type=float, default=None, help="seconds after which a run is failed")
    parser.add_argument("--log-dir", default="logs/experiments", help="root of the run folders")
    parser.add_argument(
        "--config-dir", default=None, help="folder of the zoo configs (default: zoo_configs/)"
    )
    parser.add_argument("--output", default=None, help="output folder (default: docs/results)")
    parser.add_argument("--no-progress", action="store_true")


@dataclass
class Budget:
    steps: int | None
    seeds: int
    test_episodes: int
    curve_freq: int
    curve_episodes: int


def resolve_budget(args: argparse.Namespace) -> Budget:
    """The budget of the options: explicit values over ``--quick``'s over the full defaults."""
    defaults = (QUICK_BUDGETS if args.quick else FULL_BUDGETS)[args.env]
    steps, seeds, test_episodes, curve_freq, curve_episodes = (
        default if value is None else value
        for value, default in zip(
            (args.steps, args.seeds, args.test_episodes, args.curve_freq, args.curve_episodes), defaults
        )
    )
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    return Budget(steps, seeds, test_episodes, curve_freq, curve_episodes)


def train_algorithms(args: argparse.Namespace) -> tuple[list[Algorithm], Budget, list[RunOutcome]]:
    """Run (or find finished) every algorithm x seed of the options; return them with their outcomes."""
    task = get_task(args.env)
    algorithms = select_algorithms(args.algorithms)
    budget = resolve_budget(args)
    specs = [
        make_spec(
            algorithm,
            task,
            seed,
            budget.steps,
            budget.test_episodes,
            args.test_seed,
            budget.curve_freq,
            budget.curve_episodes,
            config_dir=args.config_dir,
        )
        for algorithm in algorithms
        for seed in range(budget.seeds)
    ]
    outcomes = run_all(
        specs,
        args.log_dir,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
        timeout=args.run_timeout,
        progress=not args.no_progress,
    )
    return algorithms, budget, outcomes


def output_dir(args: argparse.Namespace) -> Path:
    path = Path(args.output or "docs/results")
    path.mkdir(parents=True, exist_ok=True)
    return path


def experiment_parser(experiment: str, description: str | None) -> argparse.ArgumentParser:
    """The option parser of ``sb3-cher experiment EXPERIMENT``, its module docstring as help."""
    return argparse.ArgumentParser(
        prog=f"sb3-cher experiment {experiment}",
        description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def page_header(
    title: str, image: str, image_alt: str, experiment: str, argv: Sequence[str], details: dict[str, Any]
) -> list[str]:
    """Markdown lines opening a results page: title, its plot, then :func:`provenance`."""
    return page_top(title, image, image_alt, provenance(experiment, argv, details))


def page_top(title: str, image: str, image_alt: str, provenance_lines: Sequence[str]) -> list[str]:
    """Markdown lines opening a results page with given provenance lines (e.g. a page written again
    from an earlier run's record)."""
    return [f"# {title}", "", f"![{image_alt}]({image})", "", *provenance_lines]


def provenance(experiment: str, argv: Sequence[str], details: dict[str, Any]) -> list[str]:
    """Markdown lines saying which command, budget, seeds and machine made a result file."""
    from sb3_cher.version import __version__

    command = "sb3-cher experiment " + " ".join(shlex.quote(a) for a in [experiment, *argv])
    lines = [
        f"Command: `{command}`  ",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; sb3-cher {__version__}; "
        f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()}, "
        f"Python {platform.python_version()}.  ",
    ]
    lines += [f"{key}: {value}  " for key, value in details.items()]
    return lines


def budget_details(
    budget: Budget, outcomes: Sequence[RunOutcome], test_seed: int, quick: bool = False
) -> dict[str, Any]:
    steps = sorted({o.spec.n_timesteps for o in outcomes})
    details = {}
    if quick:
        details["Mode"] = (
            "**--quick**: budgets far below the paper's, to check the pipeline end to end; "
            "these numbers are not results about the algorithms"
        )
    return details | {
        "Budget": f"{', '.join(map(str, steps))} env steps per run; seeds 0..{budget.seeds - 1}",
        "Test episodes": f"{budget.test_episodes} "
        f"(seeds {test_seed}..{test_seed + budget.test_episodes - 1}), "
        f"the same for every algorithm and seed; learning curves: {budget.curve_episodes} of them every "
        f"{budget.curve_freq} env steps",
    }


def failed_lines(outcomes: Sequence[RunOutcome]) -> list[str]:
    """Markdown lines listing the failed runs with their logs (empty when none failed)."""
    failed = [o for o in outcomes if not o.ok]
    if not failed:
        return []
    lines = ["", f"**{len(failed)} run(s) failed** (left out of the statistics):", ""]
    for o in failed:
        last = next((line for line in reversed(o.record.get("log_tail", [])) if line.strip()), "")
        lines.append(
            f"- {o.spec.label}, seed {o.spec.seed}: exit {o.record.get('returncode')}, "
            f"log `{o.log_path}`: `{last}`"
        )
    return lines


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    array = np.asarray(values, dtype=float)
    if array.size == 0 or np.all(np.isnan(array)):
        return float("nan"), float("nan")
    return float(np.nanmean(array)), float(np.nanstd(array))
