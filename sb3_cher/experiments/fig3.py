"""``sb3-cher experiment fig3``: learning curves of the paper's Fig. 3.

The same runs as ``table1`` (a finished run is reused, not redone): during training each run measures
e1, e2 and the episodic cost on the same test episodes every ``--curve-freq`` env steps
(:class:`~sb3_cher.experiments.callbacks.TestCurveCallback`). ``fig3.png`` plots them against training
episodes, mean and ± std over seeds: row A the dense-reward baselines with CHER-P (λp=0.5)
(Fig. 3-A), row B the HER-based constrained variants (Fig. 3-B). ``fig3.md`` gives the last point
of each curve, ``fig3.csv`` every point of every seed.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE
from sb3_cher.experiments.callbacks import read_curve
from sb3_cher.experiments.common import (
    add_training_arguments,
    budget_details,
    experiment_parser,
    failed_lines,
    output_dir,
    page_header,
    train_algorithms,
)
from sb3_cher.experiments.registry import REFERENCE_KEY, Algorithm, get_task
from sb3_cher.experiments.runner import RunOutcome

METRICS = (("e1_mean", "e1 (m)"), ("e2_mean", "e2 (m)"), ("cost_mean", "episodic cost"))


def seed_curves(outcomes: list[RunOutcome], key: str) -> list[dict[str, np.ndarray]]:
    """The test curves of an algorithm's finished runs (one per seed)."""
    curves = []
    for o in outcomes:
        path = o.run_dir / "test_curve.csv"
        if o.spec.key == key and o.ok and path.is_file():
            curves.append(read_curve(str(path)))
    return curves


def stack(curves: list[dict[str, np.ndarray]], column: str) -> np.ndarray:
    """(seeds, points) array of ``column``, cut to the shortest curve."""
    length = min(len(c[column]) for c in curves)
    return np.stack([c[column][:length] for c in curves])


def plot(algorithms: list[Algorithm], outcomes: list[RunOutcome], path: Path, title: str) -> None:
    plt = pyplot()

    groups = {
        "A: baselines and CHER-P (λp=0.5)": [
            a for a in algorithms if a.group == "baseline" or a.key == REFERENCE_KEY
        ],
        "B: constrained variants": [a for a in algorithms if a.group == "constrained"],
    }
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), squeeze=False)
    for row, (group, members) in enumerate(groups.items()):
        for col, (column, ylabel) in enumerate(METRICS):
            ax = axes[row, col]
            positive = False  # a log axis needs positive data
            for algorithm in members:
                curves = seed_curves(outcomes, algorithm.key)
                if not curves:
                    continue
                values = stack(curves, column)
                if np.all(np.isnan(values)):
                    continue
                episodes = stack(curves, "train_episodes").mean(axis=0)
                mean, std = values.mean(axis=0), values.std(axis=0)
                positive = positive or bool(np.any(mean > 0))
                (line,) = ax.plot(episodes, mean, label=f"{algorithm.label} ({len(curves)} seeds)")
                ax.fill_between(episodes, mean - std, mean + std, color=line.get_color(), alpha=0.2)
            if column != "cost_mean":
                ax.axhline(SUCCESS_DISTANCE, color="gray", ls=":", lw=1)
            if column == "cost_mean":
                ax.set_yscale("symlog", linthresh=1.0)  # costs can be exactly 0
            elif positive:
                ax.set_yscale("log")
            ax.set_xlabel("training episodes")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{group}: {ylabel}", fontsize=9)
        axes[row, 0].legend(fontsize=7)
    save_figure(fig, path, title)


def build_parser() -> argparse.ArgumentParser:
    parser = experiment_parser("fig3", __doc__)
    add_training_arguments(parser)
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    algorithms, budget, outcomes = train_algorithms(args)
    task = get_task(args.env)
    out = output_dir(args)
    details = budget_details(budget, outcomes, args.test_seed, args.quick)
    with open(out / "fig3.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["algorithm", "seed", "timesteps", "train_episodes", "e1", "e2", "cost", "success_rate"]
        )
        for o in outcomes:
            path = o.run_dir / "test_curve.csv"
            if not (o.ok and path.is_file()):
                continue
            c = read_curve(str(path))
            for i in range(len(c["timesteps"])):
                writer.writerow(
                    [
                        o.spec.label,
                        o.spec.seed,
                        int(c["timesteps"][i]),
                        int(c["train_episodes"][i]),
                        f"{c['e1_mean'][i]:.5f}",
                        f"{c['e2_mean'][i]:.5f}",
                        f"{c['cost_mean'][i]:.4f}",
                        f"{c['success_rate'][i]:.3f}",
                    ]
                )
    title = f"Fig. 3 on {task.eval_env}: learning curves"
    lines = page_header(title, "fig3.png", "Fig. 3", "fig3", argv, details)
    lines += [
        "",
        "Last point of each curve (the final model on the curve's test episodes), mean ± std over seeds:",
        "",
        "| algorithm | seeds | training episodes | e1 (m) | e2 (m) | cost | success |",
        "|---|---|---|---|---|---|---|",
    ]
    for algorithm in algorithms:
        curves = seed_curves(outcomes, algorithm.key)
        if not curves:
            lines.append(f"| {algorithm.label} | 0 | — | — | — | — | — |")
            continue
        last = {
            col: stack(curves, col)[:, -1]
            for col in ("train_episodes", "e1_mean", "e2_mean", "cost_mean", "success_rate")
        }
        cells = [
            "n/a" if np.all(np.isnan(v)) else f"{np.nanmean(v):.4f} ± {np.nanstd(v):.4f}"
            for v in (last["e1_mean"], last["e2_mean"])
        ]
        lines.append(
            f"| {algorithm.label} | {len(curves)} | {last['train_episodes'].mean():.0f} | "
            f"{cells[0]} | {cells[1]} | "
            f"{last['cost_mean'].mean():.3f} ± {last['cost_mean'].std():.3f} | "
            f"{100 * last['success_rate'].mean():.1f} % |"
        )
    lines += failed_lines(outcomes)
    lines += ["", "Curves: `fig3.png` (shaded: ± std over seeds); every point of every seed: `fig3.csv`."]
    (out / "fig3.md").write_text("\n".join(lines) + "\n")
    plot(algorithms, outcomes, out / "fig3.png", f"Fig. 3 on {task.eval_env} ({details['Budget']})")
    print("\n".join(lines))
    return 0 if all(o.ok for o in outcomes) else 1
