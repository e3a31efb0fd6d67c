"""``sb3-cher experiment penalty_sweep``: CHER-P's cost-accuracy front over the penalty lambda_p.

Collects the CHER-P rows of :data:`~sb3_cher.experiments.registry.PENALTY_SWEEP` (lambda_p = 0, 0.25,
0.5, 1, 2, 4) from one or more ``table1.json`` files of ``sb3-cher experiment table1`` runs, e.g.
Table 1's own (lambda_p 0, 0.5, 1) and one of the sweep's rows::

    sb3-cher experiment table1 --algorithms cher_p025 cher_p2 cher_p4 --seeds 5 --steps 40000 \\
        --no-model-based --output SWEEP_DIR
    sb3-cher experiment penalty_sweep --from docs/results/space_robot/table1.json \\
        SWEEP_DIR/table1.json --output docs/results/space_robot

and writes ``penalty_sweep.md`` (e1, e2, cost and success per lambda_p as mean ± std over seeds, and
the comparisons: does the cost fall with lambda_p, where do accuracy and success start to suffer),
``penalty_sweep.json`` and ``penalty_sweep.png``. No training and no evaluation: the files must share
the env, the budget and the test episodes, or they are refused.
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
from sb3_cher.experiments.common import experiment_parser, page_top, provenance
from sb3_cher.experiments.registry import PAPER_TABLE1, PENALTY_SWEEP, REFERENCE_KEY
from sb3_cher.experiments.table1 import compare, cost_is_valid, load_table1_json

#: Provenance lines that must agree between the merged runs: the env steps per run (the part of the
#: budget line before its seeds; the runs may have different numbers of seeds) and the test episodes.
SHARED_LINES = ("Budget:", "Test episodes:")
#: The per-seed values a comparison can be made on, with how they are printed (digits, unit).
METRICS = {"error": (4, " m"), "cost": (3, ""), "success": (1, " %")}


@dataclass
class SweepRow:
    """One lambda_p of the sweep: its Table 1 row, each seed's statistics and the file it came from."""

    key: str
    penalty: float
    label: str
    row: dict[str, float]
    seeds: list[dict[str, Any]]
    source: int


def load_table1(path: Path) -> dict[str, Any]:
    """A ``table1.json`` of ``sb3-cher experiment table1``, read for ``--from``
    (:func:`~sb3_cher.experiments.table1.load_table1_json`).

    :raises FileNotFoundError: if there is no such file.
    :raises ValueError: if it is not a ``table1.json`` (naming the missing keys).
    """
    return load_table1_json(path, "--from")


def _shared_line(record: dict[str, Any], start: str) -> str | None:
    line = next((line.strip() for line in record["provenance"] if line.startswith(start)), None)
    return line.split(";")[0] if line is not None and start == "Budget:" else line


def merge(records: Sequence[dict[str, Any]], names: Sequence[str]) -> list[SweepRow]:
    """The sweep rows of ``records`` (named ``names`` in messages), sorted by lambda_p.

    :raises ValueError: if the records differ in env, budget or test episodes, if two give the same
        lambda_p, or if fewer than two lambda_p are found.
    """
    if len(records) != len(names):
        raise ValueError(f"{len(records)} records but {len(names)} names")
    first = records[0]
    for record, name in zip(records[1:], names[1:]):
        if record["env"] != first["env"]:
            raise ValueError(f"{name} is on env {record['env']!r}, {names[0]} on {first['env']!r}")
        for start in SHARED_LINES:
            if _shared_line(record, start) != _shared_line(first, start):
                raise ValueError(
                    f"{name} and {names[0]} differ in {start!r}: "
                    f"{_shared_line(record, start)!r} vs {_shared_line(first, start)!r}"
                )
    found: dict[str, SweepRow] = {}
    for index, (record, name) in enumerate(zip(records, names)):
        for key in PENALTY_SWEEP:
            if key not in record["rows"]:
                continue
            if key in found:
                raise ValueError(
                    f"{key} (λp={PENALTY_SWEEP[key]:g}) is in both {names[found[key].source]} and {name}"
                )
            row = {k: v for k, v in record["rows"][key].items() if k not in ("label", "kind")}
            label = record["rows"][key].get("label", key)
            found[key] = SweepRow(key, PENALTY_SWEEP[key], label, row, record["per_seed"].get(key, []), index)
    if len(found) < 2:
        raise ValueError(
            f"a sweep needs at least two of {list(PENALTY_SWEEP)}; found {list(found)} in {list(names)}"
        )
    return sorted(found.values(), key=lambda r: r.penalty)


def seed_values(row: SweepRow, metric: str) -> np.ndarray:
    """Each seed's ``"error"`` (the larger arm's mean final error), ``"cost"`` or ``"success"`` (%)."""
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; valid: {list(METRICS)}")
    if not row.seeds:
        raise ValueError(f"{row.key}: the record has no per-seed statistics")
    if metric == "error":
        return np.array([max(s["e1_mean"], s["e2_mean"]) for s in row.seeds])
    if metric == "cost":
        return np.array([s["cost_mean"] for s in row.seeds])
    return np.array([100.0 * s["success_rate"] for s in row.seeds])


def valid_cost(row: SweepRow) -> bool:
    """Table 1's rule: a cost counts only where the mean e1 or e2 over the seeds is within the
    success radius (a policy that does not reach has a low cost by not moving)."""
    return cost_is_valid({m: float(np.mean([s[m] for s in row.seeds])) for m in ("e1_mean", "e2_mean")})


def _mean_std(values: np.ndarray, digits: int) -> str:
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def _comparison(a: SweepRow, b: SweepRow, metric: str) -> tuple[str, str]:
    """The outcome of ``a`` against ``b`` on ``metric`` and its figures as text."""
    digits, unit = METRICS[metric]
    difference, se, outcome = compare(seed_values(a, metric), seed_values(b, metric))
    figures = f"{difference:+.{digits}f}" + (f" ± {se:.{digits}f}" if np.isfinite(se) else "") + unit
    return outcome, figures


def _against(rows: Sequence[SweepRow], base: SweepRow) -> list[str]:
    """Every other lambda_p against ``base`` on cost, error and success, and the lambda_p above
    ``base``'s at which error and success are resolved worse."""
    name = f"λp={base.penalty:g}" + (" (Table 1's reference CHER-P)" if base.key == REFERENCE_KEY else "")
    lines = [f"Each λp against {name} (difference ± standard error over the seeds):", ""]
    worse_at: dict[str, list[float]] = {"error": [], "success": []}
    for row in rows:
        if row is base:
            continue
        cells = []
        for metric, worse in (("cost", None), ("error", "greater"), ("success", "smaller")):
            outcome, figures = _comparison(row, base, metric)
            if worse and outcome == worse and row.penalty > base.penalty:
                worse_at[metric].append(row.penalty)
            cells.append(f"{metric} {figures} ({outcome})")
        lines.append(f"- λp={row.penalty:g}: " + "; ".join(cells))
    lines.append("")
    for metric, what in (("error", "Accuracy (the larger arm's error)"), ("success", "Success")):
        at = worse_at[metric]
        lines.append(
            f"- {what} is resolved worse than at λp={base.penalty:g} first at λp={at[0]:g} "
            f"(worse at λp={', '.join(f'{p:g}' for p in at)})."
            if at
            else f"- {what} is not resolved worse than at λp={base.penalty:g} at any larger λp of the sweep."
        )
    return lines


def front_claims(rows: Sequence[SweepRow]) -> list[str]:
    """The comparisons of the front, each judged on the seeds as Table 1's claims are (a difference
    counts only beyond twice its Welch standard error).

    - the cost between neighbouring lambda_p: does it fall at every step?
    - each lambda_p against the smallest one, and against Table 1's reference (lambda_p = 0.5) when
      present, on cost, error and success: where does a larger penalty start to cost accuracy or
      success?
    """
    lines = []
    invalid = [r for r in rows if not valid_cost(r)]
    if invalid:
        lines += [
            "The cost at λp="
            + ", ".join(f"{r.penalty:g}" for r in invalid)
            + f" is not valid: both mean errors are above {SUCCESS_DISTANCE} m, so its lower cost is "
            "bought by not reaching (the comparisons below still show it).",
            "",
        ]
    lines += ["Cost from each λp to the next (difference ± standard error over the seeds):", ""]
    falls = []
    for low, high in zip(rows[:-1], rows[1:]):
        outcome, figures = _comparison(high, low, "cost")
        falls.append(outcome == "smaller")
        verdict = {"smaller": "falls", "greater": "rises"}.get(outcome, "not resolved")
        lines.append(f"- λp {low.penalty:g} → {high.penalty:g}: {figures}, **{verdict}**")
    means = [float(np.mean(seed_values(r, "cost"))) for r in rows]
    lines += [
        "",
        f"The mean cost {'falls' if all(np.diff(means) < 0) else 'does not fall'} monotonically with λp; "
        f"resolved falls: {sum(falls)} of the {len(falls)} steps.",
    ]
    references = [rows[0]] + [r for r in rows[1:] if r.key == REFERENCE_KEY]
    for base in references:
        lines += ["", *_against(rows, base)]
    paper = [(r.penalty, PAPER_TABLE1[r.label][4]) for r in rows if r.label in PAPER_TABLE1]
    if len(paper) >= 2:
        lines += [
            "",
            "The paper's Table 1 has CHER-P at "
            + ", ".join(f"λp={p:g}: cost {c:.2f}" for p, c in paper)
            + (
                ": not monotone in λp."
                if not all(np.diff([c for _, c in paper]) < 0)
                else ": monotone in λp."
            ),
        ]
    return lines


def plot(rows: Sequence[SweepRow], path: Path, title: str) -> None:
    """Cost against error (one point per lambda_p, seed std bars both ways, hollow where the cost is
    not valid), and cost and success against lambda_p with every seed shown."""
    plt = pyplot()
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, len(rows)))
    for row, colour in zip(rows, colours):
        error, cost = seed_values(row, "error"), seed_values(row, "cost")
        axes[0].scatter(error, cost, s=12, color=colour, alpha=0.35)
        axes[0].errorbar(
            np.mean(error),
            np.mean(cost),
            xerr=np.std(error),
            yerr=np.std(cost),
            fmt="o",
            color=colour,
            markerfacecolor=colour if valid_cost(row) else "none",
            capsize=3,
            label=f"λp={row.penalty:g}" + ("" if valid_cost(row) else " (cost not valid)"),
        )
        axes[0].annotate(
            f"{row.penalty:g}", (np.mean(error), np.mean(cost)), xytext=(5, 5), textcoords="offset points"
        )
    axes[0].axvline(SUCCESS_DISTANCE, color="gray", ls=":", lw=1)
    axes[0].set_xscale("log")  # the reaching rows sit within a few mm of each other, a failing one far off
    axes[0].xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))
    axes[0].xaxis.set_major_formatter(FormatStrFormatter("%g"))
    axes[0].xaxis.set_minor_formatter(NullFormatter())
    axes[0].set_xlabel("final error, larger arm (m), log scale")
    axes[0].set_ylabel("episodic cost")
    axes[0].set_title("cost against accuracy (mean ± std over seeds)", fontsize=9)
    axes[0].legend(fontsize=8)
    x = np.arange(len(rows))
    for ax, metric, ylabel in ((axes[1], "cost", "episodic cost"), (axes[2], "success", "success (%)")):
        ax.set_title(f"{ylabel}: mean ± std, each seed in grey", fontsize=9)
        values = [seed_values(r, metric) for r in rows]
        for i, v in enumerate(values):
            ax.scatter(np.full(len(v), i), v, s=12, color="tab:gray", alpha=0.6)
        ax.errorbar(x, [np.mean(v) for v in values], yerr=[np.std(v) for v in values], fmt="o-", capsize=3)
        ax.set_xticks(x, [f"{r.penalty:g}" for r in rows])
        ax.set_xlabel("penalty λp")
        ax.set_ylabel(ylabel)
    save_figure(fig, path, title)


def write_page(
    rows: Sequence[SweepRow],
    records: Sequence[dict[str, Any]],
    names: Sequence[str],
    header: list[str],
    notes: Sequence[str],
    out: Path,
) -> list[str]:
    """``penalty_sweep.md``, ``.json`` and ``.png`` of ``rows`` in ``out``; returns the page's lines."""
    env = records[0]["env"]
    title = f"CHER-P's penalty sweep on {env}"
    lines = page_top(title, "penalty_sweep.png", "Penalty sweep", header)
    lines += ["", "Rows from these runs (their own provenance lines):", ""]
    for index, (record, name) in enumerate(zip(records, names)):
        keys = [r.key for r in rows if r.source == index]
        lines.append(f"{index + 1}. `{name}` (rows {', '.join(keys) or 'none'}):")
        lines += [f"   {line.rstrip()}  " for line in record["provenance"]]
    for note in notes:
        lines += ["", note.strip()]
    lines += [
        "",
        "Each λp is CHER-P with that penalty coefficient and otherwise `zoo_configs/cher.yml`. e1, e2 (m) "
        "and episodic cost (Eq. 8) of the final model on the test episodes, success (both arms within "
        f"{SUCCESS_DISTANCE} m at the end): mean ± std over seeds of each seed's mean over the test "
        "episodes; error is the larger of each seed's e1, e2. As in Table 1 (and the paper) a cost is valid "
        f"only where the mean e1 or e2 is within {SUCCESS_DISTANCE} m; invalid ones are in parentheses.",
        "",
        "| λp | key | from | seeds | e1 (m) | e2 (m) | error (m) | cost | success (%) | paper cost |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        e1 = np.array([s["e1_mean"] for s in row.seeds])
        e2 = np.array([s["e2_mean"] for s in row.seeds])
        paper = PAPER_TABLE1.get(row.label)
        cost = _mean_std(seed_values(row, "cost"), 3)
        lines.append(
            f"| {row.penalty:g} | {row.key} | {row.source + 1} | {len(row.seeds)} | {_mean_std(e1, 4)} | "
            f"{_mean_std(e2, 4)} | {_mean_std(seed_values(row, 'error'), 4)} | "
            f"{cost if valid_cost(row) else f'({cost})'} | {_mean_std(seed_values(row, 'success'), 1)} | "
            + (f"{paper[4]:.3f} ± {paper[5]:.3f}" if paper else "")
            + " |"
        )
    lines += ["", "## The front, measured", "", *front_claims(rows)]
    lines += ["", "Plot: `penalty_sweep.png`; every seed's statistics: `penalty_sweep.json`."]
    out.mkdir(parents=True, exist_ok=True)
    (out / "penalty_sweep.md").write_text("\n".join(lines) + "\n")
    record = {
        "env": env,
        "provenance": header,
        "sources": [{"file": name, "provenance": r["provenance"]} for name, r in zip(names, records)],
        "notes": list(notes),
        "rows": {
            r.key: {"penalty_coef": r.penalty, "label": r.label, "source": r.source + 1, **r.row}
            for r in rows
        },
        "per_seed": {r.key: r.seeds for r in rows},
    }
    (out / "penalty_sweep.json").write_text(json.dumps(record, indent=2))
    plot(rows, out / "penalty_sweep.png", title)
    return lines


def build_parser() -> argparse.ArgumentParser:
    parser = experiment_parser("penalty_sweep", __doc__)
    parser.add_argument(
        "--from",
        dest="sources",
        nargs="+",
        required=True,
        metavar="TABLE1_JSON",
        help="table1.json files of table1 runs holding the CHER-P rows (same env, budget and test episodes)",
    )
    parser.add_argument("--output", default="docs/results", help="output folder (default: docs/results)")
    parser.add_argument(
        "--note",
        action="append",
        default=[],
        help="a line printed under the sources (e.g. which commit each run was made from); repeatable",
    )
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    records = [load_table1(Path(name)) for name in args.sources]
    rows = merge(records, args.sources)
    # The notes are printed under the sources: the command line names them only.
    shown = [a for i, a in enumerate(argv) if a != "--note" and (i == 0 or argv[i - 1] != "--note")]
    header = provenance("penalty_sweep", shown + ["--note", "..."] * bool(args.note), {})[:2]
    header[1] = header[1].rstrip() + " No training, no evaluation: the rows of the runs below.  "
    lines = write_page(rows, records, args.sources, header, args.note, Path(args.output))
    print("\n".join(lines))
    return 0
