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
from dataclasses import dataclass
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
    page_top,
    provenance,
    train_algorithms,
)
from sb3_cher.experiments.registry import (
    MODEL_BASED,
    PAPER_TABLE1,
    PENALTY_SWEEP,
    REFERENCE_KEY,
    Algorithm,
    get_task,
)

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


#: How the provenance line of a page written again by ``--report-from`` starts.
REWRITTEN = "Page written again"


def _seed_values(
    key: str, rows: dict[str, dict[str, float]], per_seed: dict[str, list[dict]] | None, metric: str
) -> np.ndarray:
    """Each seed's value of ``metric`` for row ``key``: ``"error"`` (the larger arm's mean final
    error) or ``"cost"``; from the row's mean alone when the seeds are not given."""
    seeds = (per_seed or {}).get(key) or []
    if not seeds:
        row = rows[key]
        return np.array([max_error(row) if metric == "error" else row["cost_mean"]])
    if metric == "error":
        return np.array([max_error(s) for s in seeds])
    return np.array([s["cost_mean"] for s in seeds])


def compare(a: np.ndarray, b: np.ndarray) -> tuple[float, float, str]:
    """``a - b``, its standard error over the seeds (Welch), and ``"greater"``, ``"smaller"`` or
    ``"not resolved"`` (the difference within twice its standard error, or one seed each)."""
    difference = float(np.mean(a) - np.mean(b))
    if len(a) < 2 or len(b) < 2:
        return difference, float("nan"), "not resolved"
    se = float(np.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b)))
    if abs(difference) <= 2 * se:
        return difference, se, "not resolved"
    return difference, se, "greater" if difference > 0 else "smaller"


def _spread(values: np.ndarray, digits: int) -> str:
    std = float(np.std(values)) if len(values) > 1 else float("nan")
    return (
        f"{np.mean(values):.{digits}f} ± {std:.{digits}f}"
        if len(values) > 1
        else f"{np.mean(values):.{digits}f}"
    )


def _verdict(outcome: str, wanted: str) -> str:
    if outcome == "not resolved":
        return "not resolved at these seeds (the difference is within twice its standard error)"
    return "holds" if outcome == wanted else "does not hold"


def check_claims(
    rows: dict[str, dict[str, float]], per_seed: dict[str, list[dict]] | None = None
) -> list[str]:
    """The paper's Table 1 claims, each checked on ``rows`` (keyed by algorithm key).

    Comparisons between two learned rows are judged on the seeds (``per_seed``, each seed's test
    statistics): a difference counts only beyond twice its standard error; without the seeds, on the
    rows' means (one value each: never resolved)."""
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

    def pair(key: str, other: str, metric: str, wanted: str, claim: str, digits: int) -> str:
        a, b = _seed_values(key, rows, per_seed, metric), _seed_values(other, rows, per_seed, metric)
        difference, se, outcome = compare(a, b)
        unit = " m" if metric == "error" else ""
        return (
            f"- {claim}: **{_verdict(outcome, wanted)}** ({metric}, mean ± std over {len(a)} and {len(b)} "
            f"seed(s): {_spread(a, digits)} vs {_spread(b, digits)}{unit}; "
            f"difference {difference:+.{digits}f}"
            + (f" ± {se:.{digits}f} (standard error)" if np.isfinite(se) else "")
            + ")"
        )

    if "her_rc" in rows and REFERENCE_KEY in rows:
        # Both axes, each on its own: "worse on cost or accuracy" passed on one axis while the other
        # went the opposite way.
        lines.append(
            pair(
                "her_rc",
                REFERENCE_KEY,
                "error",
                "greater",
                "HER-R+C is less accurate than CHER-P (λp=0.5) (paper: 0.371 vs 0.015 m)",
                4,
            )
        )
        lines.append(
            pair(
                "her_rc",
                REFERENCE_KEY,
                "cost",
                "greater",
                "HER-R+C has a higher cost than CHER-P (λp=0.5) "
                "(paper: 40.46 at 0.37 m error, not a valid cost, vs 131.84)",
                3,
            )
        )
    if "cher_p0" in rows and REFERENCE_KEY in rows:
        p0, ref = rows["cher_p0"], rows[REFERENCE_KEY]
        comparable = max(max_error(p0), max_error(ref)) <= SUCCESS_DISTANCE
        line = pair(
            REFERENCE_KEY,
            "cher_p0",
            "cost",
            "smaller",
            "CHER-P λp=0.5 has a lower cost than λp=0 (paper: 131.84 vs 135.44)",
            3,
        )
        if not comparable:
            line = line.replace("**holds**", "**does not hold** (an error above the success radius)")
        lines.append(line)
    sweep = [k for k in PENALTY_SWEEP if k in rows]
    if len(sweep) >= 2:
        front = sorted(sweep, key=lambda k: PENALTY_SWEEP[k])
        costs = [rows[k]["cost_mean"] for k in front]
        lines.append(
            "- Cost against accuracy over the penalty λp (mean over seeds): "
            + "; ".join(
                f"λp={PENALTY_SWEEP[k]:g}: cost {rows[k]['cost_mean']:.3f}, error {max_error(rows[k]):.4f} m"
                for k in front
            )
            + f". The cost {'falls' if all(np.diff(costs) < 0) else 'does not fall'} monotonically with λp"
            + " (the paper's λp=1 row has a higher cost than its λp=0.5 row: 134.87 vs 131.84)."
            + (
                " The sweep over λp = "
                + ", ".join(f"{p:g}" for p in PENALTY_SWEEP.values())
                + " with the seeds' spread and each step compared on the seeds: "
                "`sb3-cher experiment penalty_sweep` (on the space robot: "
                "`docs/results/space_robot/penalty_sweep.md`)."
                if len(sweep) < len(PENALTY_SWEEP)
                else ""
            )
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
    parser.add_argument(
        "--report-from",
        metavar="TABLE1_JSON",
        help="write the page again from an earlier run's table1.json (its rows and seeds, the claims "
        "checked by this version): no training, no evaluation",
    )
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.report_from:
        return report_from(Path(args.report_from), output_dir(args), argv)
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
    notes += failed_lines(outcomes)
    failed = [{"label": o.spec.label, "seed": o.spec.seed, **o.record} for o in outcomes if not o.ok]
    table = Table1(task.eval_env, rows, labels, kinds, per_seed, failed)
    header = provenance("table1", argv, details)
    write_page(
        table, header, notes, out, f"`{args.log_dir}` (each with its `spec.json`, `config.yml`, `train.log`)"
    )
    return 0 if all(o.ok for o in outcomes) else 1


@dataclass
class Table1:
    """One Table 1: rows keyed by algorithm key, each seed's statistics, the failed runs."""

    env: str
    rows: dict[str, dict[str, float]]
    labels: dict[str, str]
    kinds: dict[str, str]
    per_seed: dict[str, list[dict[str, Any]]]
    failed: list[dict[str, Any]]


def load_table1_json(path: Path, option: str = "--report-from") -> dict[str, Any]:
    """A ``table1.json`` of ``sb3-cher experiment table1``, read for the command-line ``option``.

    :raises FileNotFoundError: if there is no such file.
    :raises ValueError: if it is not a ``table1.json`` (naming the missing keys).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{option}: no such file {path}")
    record = json.loads(path.read_text())
    missing = [key for key in ("env", "provenance", "rows", "per_seed") if key not in record]
    if missing:
        raise ValueError(f"{option}: {path} is not a table1.json (missing {missing})")
    return record


def report_from(path: Path, out: Path, argv: Sequence[str]) -> int:
    """Write the page of an earlier run again from its ``table1.json``, with this version's checks."""
    record = load_table1_json(path, "--report-from")
    rows = {
        k: {m: v for m, v in row.items() if m not in ("label", "kind")} for k, row in record["rows"].items()
    }
    labels = {k: row["label"] for k, row in record["rows"].items()}
    kinds = {k: row["kind"] for k, row in record["rows"].items()}
    table = Table1(record["env"], rows, labels, kinds, record["per_seed"], record.get("failed", []))
    now = provenance("table1", argv, {})[:2]
    # The original run's lines only: a page written again from a page written again names one re-write.
    original = [line for line in record["provenance"] if not line.startswith(REWRITTEN)]
    header = [
        *original,
        f"{REWRITTEN} from that run's `table1.json` (no training, no evaluation; the claims "
        f"checked by this version) with {now[0][len('Command: ') :].strip()}; {now[1].split(';')[0]}.  ",
    ]
    notes = [""] + [
        f"- {f['label']}, seed {f['seed']}: failed (left out of the statistics)." for f in table.failed
    ]
    write_page(table, header, notes if table.failed else [], out, "as in the original run")
    return 0


def write_page(table: Table1, header: list[str], notes: list[str], out: Path, run_folders: str) -> None:
    """``table1.md``, ``table1.json`` and ``table1.png`` of ``table`` in ``out``."""
    rows, labels, kinds = table.rows, table.labels, table.kinds
    title = f"Table 1 on {table.env}"
    lines = page_top(title, "table1.png", "Table 1", header)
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
    lines += notes
    claims = check_claims(rows, table.per_seed)
    if claims:
        lines += ["", "## The paper's claims, measured here", "", *claims]
    lines += ["", f"Plot: `table1.png`; every seed's statistics: `table1.json`; run folders: {run_folders}."]
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    record = {
        "env": table.env,
        "provenance": header,
        "rows": {k: {"label": labels[k], "kind": kinds[k], **rows[k]} for k in rows},
        "per_seed": table.per_seed,
        "failed": table.failed,
        "paper": PAPER_TABLE1,
    }
    (out / "table1.json").write_text(json.dumps(record, indent=2))
    if rows:
        budget = next((line for line in header if line.startswith("Budget:")), "").removeprefix("Budget: ")
        plot(rows, labels, out / "table1.png", f"{title} ({budget.strip()})")
    print("\n".join(lines))


def _kind(algorithm: Algorithm) -> str:
    return "learned, dense reward" if algorithm.dense else "learned, HER"
