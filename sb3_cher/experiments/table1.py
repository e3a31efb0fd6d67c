"""``sb3-cher experiment table1``: the paper's Table 1 on our environment.

Trains every algorithm of :data:`~sb3_cher.experiments.registry.ALGORITHMS` for S seeds with the same
pipeline and budget, tests each final model on the same episodes, and writes ``table1.md`` (e1, e2,
cost and success as mean ± std over seeds, next to the paper's numbers), ``table1.json`` (every seed's
statistics) and ``table1.png``. The model-based Jacobian controller is tested on the same episodes and
shown as a reference row (it uses the simulator's model, the learned rows do not).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE
from sb3_cher.experiments.common import (
    add_training_arguments,
    budget_details,
    experiment_parser,
    failed_lines,
    mean_std,
    output_dir,
    page_header,
    provenance,
    train_algorithms,
)
from sb3_cher.experiments.registry import MODEL_BASED, PAPER_TABLE1, REFERENCE_KEY, Algorithm, get_task

#: Success threshold of the paper (m): a row's cost is valid only if e1 or e2 is within it.
METRICS = ("e1", "e2", "cost", "success_rate")


def aggregate(per_seed: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean and std over seeds of each seed's test-episode means."""
    out: dict[str, float] = {"seeds": float(len(per_seed))}
    for metric in METRICS:
        column = "success_rate" if metric == "success_rate" else f"{metric}_mean"
        out[f"{metric}_mean"], out[f"{metric}_std"] = mean_std([s[column] for s in per_seed])
    return out


def max_error(row: dict[str, float]) -> float:
    """The larger of the mean final errors (e2 is absent for one-goal tasks)."""
    return float(np.nanmax([row.get("e1_mean", np.nan), row.get("e2_mean", np.nan)]))


def min_error(row: dict[str, float]) -> float:
    return float(np.nanmin([row.get("e1_mean", np.nan), row.get("e2_mean", np.nan)]))


def cost_is_valid(row: dict[str, float]) -> bool:
    """The paper counts a cost only for rows with e1 or e2 within the success radius (0.05 m)."""
    return min_error(row) <= SUCCESS_DISTANCE


def evaluate_model_based(
    controller: str, env_id: str, episodes: int, seed: int, cache_dir: Path, progress: bool
) -> dict[str, Any] | str:
    """Test a controller of ``sb3_cher.controllers.CONTROLLERS`` on the test episodes (cached); a str
    is why not."""
    cache = cache_dir / f"{controller}-{env_id}-{episodes}ep-seed{seed}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    import gymnasium as gym
    import torch

    from sb3_cher.controllers import CONTROLLERS
    from sb3_cher.evaluation import evaluate

    torch.set_num_threads(1)  # per-step evaluation: more threads only contend (see fig4)
    if controller not in CONTROLLERS:
        return f"no controller {controller!r} in sb3_cher.controllers.CONTROLLERS"
    try:
        policy = CONTROLLERS[controller](gym.make(env_id))
    except (ImportError, ValueError, TypeError) as err:
        return f"controller {controller!r} is not available for {env_id}: {err}"
    summary = evaluate(policy, env_id, n_episodes=episodes, seed=seed, progress=progress)
    stats = summary.stats()
    record = {"stats": stats, **{f"{m}_mean": stats[f"{m}_mean"] for m in ("e1", "e2", "cost")}}
    record.update(
        {f"{m}_std": stats[f"{m}_std"] for m in ("e1", "e2", "cost")},
        success_rate_mean=stats["success_rate"],
        success_rate_std=float("nan"),
    )
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(record, indent=2))
    return record


def _cell(row: dict[str, float], metric: str, digits: int) -> str:
    mean, std = row.get(f"{metric}_mean", np.nan), row.get(f"{metric}_std", np.nan)
    if np.isnan(mean):
        return "n/a"
    if metric in ("e1", "e2") and 0 < abs(mean) < 1e-3:  # e.g. the model-based row's sub-mm errors
        return f"{mean:.1e} ± {std:.1e}" if not np.isnan(std) else f"{mean:.1e}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if not np.isnan(std) else f"{mean:.{digits}f}"


def _paper_cells(label: str) -> tuple[str, str, str]:
    if label not in PAPER_TABLE1:
        return "", "", ""
    e1, e1s, e2, e2s, c, cs = PAPER_TABLE1[label]
    cost = f"{c:.0f} ± {cs:.0f}" if c >= 1000 else f"{c:.3f} ± {cs:.3f}"
    return f"{e1:.3f} ± {e1s:.3f}", f"{e2:.3f} ± {e2s:.3f}", cost


def check_claims(rows: dict[str, dict[str, float]]) -> list[str]:
    """The paper's Table 1 claims, each checked on ``rows`` (keyed by algorithm key)."""
    lines = []
    cher_keys = [k for k in ("cher_l", "cher_p0", "cher_p1", "cher_p05") if k in rows]
    dense_keys = [k for k in ("wu_ddpg", "wang_ppo", "sac_d") if k in rows]
    if cher_keys and dense_keys:
        reach = {k: max_error(rows[k]) <= SUCCESS_DISTANCE for k in cher_keys}
        miss = {k: max_error(rows[k]) > SUCCESS_DISTANCE for k in dense_keys}
        holds = all(reach.values()) and all(miss.values())
        lines.append(
            f"- CHER variants reach e1, e2 <= {SUCCESS_DISTANCE} m where the dense baselines do not: "
            f"**{'holds' if holds else 'does not hold'}** (larger mean error: "
            + ", ".join(f"{k} {max_error(rows[k]):.4f}" for k in cher_keys + dense_keys)
            + " m)"
        )
    if "her_rc" in rows and REFERENCE_KEY in rows:
        her, ref = rows["her_rc"], rows[REFERENCE_KEY]
        holds = max_error(her) > max_error(ref) or her["cost_mean"] > ref["cost_mean"]
        lines.append(
            "- HER-R+C is worse than CHER-P (λp=0.5) on cost or accuracy: "
            f"**{'holds' if holds else 'does not hold'}** "
            f"(error {max_error(her):.4f} vs {max_error(ref):.4f} m, cost {her['cost_mean']:.3f} vs "
            f"{ref['cost_mean']:.3f})"
        )
    if "cher_p0" in rows and REFERENCE_KEY in rows:
        p0, ref = rows["cher_p0"], rows[REFERENCE_KEY]
        comparable = max(max_error(p0), max_error(ref)) <= SUCCESS_DISTANCE
        holds = comparable and ref["cost_mean"] < p0["cost_mean"]
        lines.append(
            "- CHER-P λp=0.5 has a lower cost than λp=0 at comparable accuracy "
            f"(both <= {SUCCESS_DISTANCE} m): **{'holds' if holds else 'does not hold'}** "
            f"(cost {ref['cost_mean']:.3f} vs {p0['cost_mean']:.3f}; "
            f"error {max_error(ref):.4f} vs {max_error(p0):.4f} m)"
        )
    return lines


def plot(rows: dict[str, dict[str, float]], labels: dict[str, str], path: Path, title: str) -> None:
    plt = pyplot()

    keys = list(rows)
    x = np.arange(len(keys))
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for offset, metric, colour in ((-0.2, "e1", "tab:blue"), (0.2, "e2", "tab:orange")):
        means = [rows[k].get(f"{metric}_mean", np.nan) for k in keys]
        stds = [np.nan_to_num(rows[k].get(f"{metric}_std", 0.0)) for k in keys]
        axes[0].bar(x + offset, means, 0.4, yerr=stds, color=colour, label=f"{metric} (ours)", capsize=3)
        paper = [PAPER_TABLE1.get(labels[k], (np.nan,) * 6)[0 if metric == "e1" else 2] for k in keys]
        axes[0].scatter(
            x + offset,
            paper,
            marker="_",
            s=300,
            color="black",
            zorder=3,
            label="paper" if metric == "e1" else None,
        )
    axes[0].axhline(SUCCESS_DISTANCE, color="gray", ls=":", lw=1)
    axes[0].set_ylabel("final error (m), mean ± std over seeds")
    axes[0].set_yscale("log")
    costs = [rows[k]["cost_mean"] for k in keys]
    cost_std = [np.nan_to_num(rows[k]["cost_std"]) for k in keys]
    colours = ["tab:green" if cost_is_valid(rows[k]) else "lightgray" for k in keys]
    axes[1].bar(x, costs, 0.6, yerr=cost_std, color=colours, capsize=3)
    axes[1].scatter(
        x,
        [PAPER_TABLE1.get(labels[k], (np.nan,) * 6)[4] for k in keys],
        marker="_",
        s=300,
        color="black",
        zorder=3,
        label="paper",
    )
    axes[1].set_ylabel(f"episodic cost (grey: not valid, e > {SUCCESS_DISTANCE} m)")
    axes[1].set_yscale("symlog", linthresh=1.0)  # costs can be exactly 0
    for ax in axes:
        ax.set_xticks(x, [labels[k] for k in keys], rotation=30, ha="right", fontsize=8)
        ax.legend(fontsize=8)
    save_figure(fig, path, title)


def build_parser() -> argparse.ArgumentParser:
    parser = experiment_parser("table1", __doc__)
    add_training_arguments(parser)
    parser.add_argument("--no-model-based", action="store_true", help="leave out the model-based rows")
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    algorithms, budget, outcomes = train_algorithms(args)
    out = output_dir(args)
    details = budget_details(budget, outcomes, args.test_seed, args.quick)
    task = get_task(args.env)
    rows: dict[str, dict[str, float]] = {}
    labels: dict[str, str] = {}
    per_seed: dict[str, list[dict[str, Any]]] = {}
    kinds: dict[str, str] = {}
    for algorithm in algorithms:
        done = [o for o in outcomes if o.spec.key == algorithm.key and o.ok]
        per_seed[algorithm.key] = [{"seed": o.spec.seed, **o.record["stats"]} for o in done]
        if done:
            rows[algorithm.key] = aggregate([o.record["stats"] for o in done])
            labels[algorithm.key] = algorithm.label
            kinds[algorithm.key] = _kind(algorithm)
    notes: list[str] = []
    if not args.no_model_based:
        for controller in MODEL_BASED:
            result = evaluate_model_based(
                controller.controller,
                task.eval_env,
                budget.test_episodes,
                args.test_seed,
                Path(args.log_dir) / "model_based",
                progress=not args.no_progress,
            )
            if isinstance(result, str):
                notes.append(f"- {controller.label}: not shown ({result}).")
                continue
            rows[controller.key] = {k: v for k, v in result.items() if k != "stats"}
            rows[controller.key]["seeds"] = float("nan")
            labels[controller.key], kinds[controller.key] = controller.label, "model-based"

    title = f"Table 1 on {task.eval_env}"
    lines = page_header(title, "table1.png", "Table 1", "table1", argv, details)
    lines += [
        "",
        "Final errors e1, e2 (m) and episodic cost (Eq. 8, sum of c_t) of the final model on the test "
        "episodes: mean ± std over seeds of each seed's mean over the test episodes. A cost is valid only "
        f"where e1 or e2 <= {SUCCESS_DISTANCE} m (as in the paper); invalid ones are in parentheses. "
        f"Success: both arms within {SUCCESS_DISTANCE} m at the end. Paper: Table 1 of the paper "
        "(MuJoCo, the authors' budget), for comparison of the ordering, not of the values.",
        "",
        "| algorithm | kind | seeds | e1 (m) | e2 (m) | cost | success | paper e1 | paper e2 | paper cost |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, row in rows.items():
        cost = _cell(row, "cost", 3)
        if not cost_is_valid(row):
            cost = f"({cost})"
        success = _cell({k: 100 * v for k, v in row.items() if k.startswith("success")}, "success_rate", 1)
        seeds = "—" if np.isnan(row.get("seeds", np.nan)) else str(int(row["seeds"]))
        lines.append(
            f"| {labels[key]} | {kinds[key]} | {seeds} | {_cell(row, 'e1', 4)} | {_cell(row, 'e2', 4)} | "
            f"{cost} | "
            f"{success} % | " + " | ".join(_paper_cells(labels[key])) + " |"
        )
    if "jacobian" in rows:
        lines += ["", "The model-based row is one deterministic controller: its ± is over test episodes."]
    if notes:
        lines += ["", *notes]
    lines += failed_lines(outcomes)
    claims = check_claims(rows)
    if claims:
        lines += ["", "## The paper's claims, measured here", "", *claims]
    lines += [
        "",
        "Plot: `table1.png`; every seed's statistics: `table1.json`; run folders: "
        f"`{args.log_dir}` (each with its `spec.json`, `config.yml`, `train.log`).",
    ]
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    (out / "table1.json").write_text(
        json.dumps(
            {
                "env": task.eval_env,
                "provenance": provenance("table1", argv, details),
                "rows": {k: {"label": labels[k], "kind": kinds[k], **rows[k]} for k in rows},
                "per_seed": per_seed,
                "failed": [
                    {"label": o.spec.label, "seed": o.spec.seed, **o.record} for o in outcomes if not o.ok
                ],
                "paper": PAPER_TABLE1,
            },
            indent=2,
        )
    )
    if rows:
        plot(
            rows,
            labels,
            out / "table1.png",
            f"Table 1 on {task.eval_env} ({details['Budget']})",
        )
    print("\n".join(lines))
    return 0 if all(o.ok for o in outcomes) else 1


def _kind(algorithm: Algorithm) -> str:
    return "learned, dense reward" if algorithm.dense else "learned, HER"
