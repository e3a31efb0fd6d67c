"""Tests of ``sb3-cher experiment penalty_sweep``: the front page written from small synthetic
``table1.json`` files, its comparisons, and the inputs it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_cher.experiments import experiment_main
from sb3_cher.experiments.penalty_sweep import front_claims, load_table1, merge

BUDGET = "Budget: 40000 env steps per run; seeds 0..2  "
TEST_EPISODES = "Test episodes: 100 (seeds 10000..10099), the same for every algorithm and seed  "


def _seed(seed: int, error: float, cost: float, success: float) -> dict[str, float]:
    return {
        "seed": seed,
        "episodes": 100,
        "e1_mean": error,
        "e1_std": 0.01,
        "e2_mean": error - 0.001,
        "e2_std": 0.01,
        "cost_mean": cost,
        "cost_std": 1.0,
        "success_rate": success,
    }


def _record(rows: dict[str, tuple[float, float, float]], date: str, budget: str = BUDGET) -> dict:
    """A table1.json with three seeds per row around (error, cost, success), seed spread 1 %."""
    per_seed = {
        key: [_seed(s, e * (1 + d), c * (1 + d), p) for s, d in enumerate((-0.01, 0.0, 0.01))]
        for key, (e, c, p) in rows.items()
    }
    return {
        "env": "SpaceRobotDualArm-v0",
        "provenance": [
            "Command: `sb3-cher experiment table1 ...`  ",
            f"Date: {date}  ",
            budget,
            TEST_EPISODES,
        ],
        "rows": {key: {"label": key, "kind": "learned, HER", "seeds": 3.0} for key in rows},
        "per_seed": per_seed,
    }


#: Table 1's three lambda_p, then the sweep's: the cost falls at every step, accuracy and success
#: stay until lambda_p = 2 and suffer from there on.
TABLE1_ROWS = {
    "cher_p0": (0.020, 18.0, 0.95),
    "cher_p05": (0.020, 16.0, 0.95),
    "cher_p1": (0.020, 15.0, 0.95),
}
SWEEP_ROWS = {
    "cher_p025": (0.020, 17.0, 0.95),
    "cher_p2": (0.030, 13.0, 0.80),
    "cher_p4": (0.080, 11.0, 0.30),  # 8 cm: its cost is not valid
}


def _write(tmp_path: Path, name: str, record: dict) -> str:
    path = tmp_path / name / "table1.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    return str(path)


def test_the_front_page_merges_both_runs_in_lambda_order(tmp_path):
    first = _write(tmp_path, "table1", _record(TABLE1_ROWS, "2026-12-13 06:43 UTC"))
    second = _write(tmp_path, "sweep", _record(SWEEP_ROWS, "2026-12-15 14:40 UTC"))
    out = tmp_path / "out"
    status = experiment_main(
        ["penalty_sweep", "--from", first, second, "--output", str(out), "--note", "runs of commit abc123"]
    )
    assert status == 0
    page = (out / "penalty_sweep.md").read_text()
    table = [line for line in page.splitlines() if line.startswith("| ") and "cher_p" in line]
    assert [line.split(" | ")[1] for line in table] == [
        "cher_p0",
        "cher_p025",
        "cher_p05",
        "cher_p1",
        "cher_p2",
        "cher_p4",
    ]
    assert [line.split(" | ")[2] for line in table] == ["1", "2", "1", "1", "2", "2"]  # the file of each row
    assert (
        "2026-12-13 06:43 UTC" in page and "2026-12-15 14:40 UTC" in page and "runs of commit abc123" in page
    )
    command = next(line for line in page.splitlines() if line.startswith("Command:"))
    assert command.endswith("--note ...`  ") and "abc123" not in command  # the note is in the body only
    assert "The mean cost falls monotonically with λp; resolved falls: 5 of the 5 steps." in page
    for base in ("0", "0.5"):  # against the smallest lambda_p and against Table 1's reference
        assert (
            f"- Accuracy (the larger arm's error) is resolved worse than at λp={base} first at λp=2 " in page
        )
        assert f"- Success is resolved worse than at λp={base} first at λp=2 (worse at λp=2, 4)." in page
    assert "Each λp against λp=0.5 (Table 1's reference CHER-P)" in page
    assert "| (11.000 ± 0.090) |" in table[-1] and "| 13.000 ± 0.106 |" in table[-2]  # 8 cm: not valid
    assert "The cost at λp=4 is not valid: both mean errors are above 0.05 m" in page
    record = json.loads((out / "penalty_sweep.json").read_text())
    assert record["rows"]["cher_p4"]["penalty_coef"] == 4.0 and len(record["per_seed"]["cher_p2"]) == 3
    assert (out / "penalty_sweep.png").stat().st_size > 0


def test_a_cost_that_rises_between_neighbours_is_reported(tmp_path):
    rows = dict(TABLE1_ROWS, cher_p1=(0.020, 16.8, 0.95))  # above lambda_p = 0.5's 16.0, by 5 %
    sweep = merge([_record(rows, "a"), _record(SWEEP_ROWS, "b")], ["a", "b"])
    lines = front_claims(sweep)
    assert "- λp 0.5 → 1: +0.800 ± 0.134, **rises**" in lines
    assert any(
        line.startswith("The mean cost does not fall monotonically with λp; resolved falls: 4 of the 5")
        for line in lines
    )
    # Equal accuracy everywhere: never resolved worse.
    flat = merge([_record({k: (0.02, c, 0.9) for k, (_, c, _) in TABLE1_ROWS.items()}, "a")], ["a"])
    assert "- Success is not resolved worse than at λp=0 at any larger λp of the sweep." in front_claims(flat)


def test_runs_of_another_budget_or_twice_the_same_lambda_are_refused():
    other = _record(SWEEP_ROWS, "b", budget="Budget: 30000 env steps per run; seeds 0..2  ")
    with pytest.raises(ValueError, match="differ in 'Budget:'"):
        merge([_record(TABLE1_ROWS, "a"), other], ["a.json", "b.json"])
    fewer_seeds = _record(SWEEP_ROWS, "b", budget="Budget: 40000 env steps per run; seeds 0..1  ")
    assert len(merge([_record(TABLE1_ROWS, "a"), fewer_seeds], ["a.json", "b.json"])) == 6
    with pytest.raises(ValueError, match=r"cher_p0 \(λp=0\) is in both a.json and b.json"):
        merge([_record(TABLE1_ROWS, "a"), _record(TABLE1_ROWS, "b")], ["a.json", "b.json"])
    with pytest.raises(ValueError, match="at least two"):
        merge([_record({"cher_p0": (0.02, 18.0, 0.9)}, "a")], ["a.json"])


def test_missing_or_foreign_files_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_table1(tmp_path / "nope.json")
    foreign = tmp_path / "fig4.json"
    foreign.write_text(json.dumps({"env": "SpaceRobotDualArm-v0", "rows": {}}))
    with pytest.raises(ValueError, match=r"not a table1.json \(missing \['provenance', 'per_seed'\]\)"):
        load_table1(foreign)


def test_table1_points_to_the_sweep_until_it_holds_every_lambda_p():
    from sb3_cher.experiments.table1 import aggregate, check_claims

    rows = {key: aggregate([_seed(0, e, c, p)]) for key, (e, c, p) in {**TABLE1_ROWS, **SWEEP_ROWS}.items()}
    partial = {k: v for k, v in rows.items() if k in TABLE1_ROWS}
    assert "`sb3-cher experiment penalty_sweep`" in check_claims(partial)[-1]
    full = check_claims(rows)[-1]
    assert "λp=4: cost 11.000" in full and "penalty_sweep" not in full
