"""Reading learning curves (sb3_cher/runs.py): the time-to-target rules of benchmarks/time_to_solve.py."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from sb3_cher.runs import RunCurves


def _curves(success: list[float]) -> RunCurves:
    # Episodes of 100 steps, 10 s each; an evaluation every 1000 steps.
    episodes = np.arange(1, 101) * 100.0
    return RunCurves(
        episode_steps=episodes,
        episode_wall_s=episodes / 10.0,
        episode_values={},
        eval_steps=np.arange(1, len(success) + 1) * 1000.0,
        eval_success=np.array(success),
    )


def test_first_reaching_takes_one_evaluation_and_first_sustained_takes_consecutive_ones():
    curves = _curves([0.2, 0.95, 0.5, 0.91, 0.92, 0.99])
    assert curves.first_reaching(0.9) == (2000.0, 200.0)
    # The lucky second evaluation is followed by a miss: the target is held from the fourth on.
    assert curves.first_sustained(0.9) == (5000.0, 500.0)
    assert curves.first_sustained(0.9, evaluations=3) == (6000.0, 600.0)
    assert curves.first_sustained(0.9, evaluations=1) == curves.first_reaching(0.9)
    assert curves.first_sustained(0.99, evaluations=2) is None
    assert _curves([]).first_sustained(0.9) is None
    with pytest.raises(ValueError, match="evaluations"):
        curves.first_sustained(0.9, evaluations=0)


def test_time_to_solve_reports_the_ablation_apart_from_the_baselines(tmp_path, benchmark_module):
    """Every finished run under the log root is reported, the ablation in its own table (with its
    override), and the ratio compares CHER-P with the SB3 baselines only, never with an ablation."""
    benchmark = benchmark_module("time_to_solve")
    cases = [
        ("CHER-P", 0, 50_000.0, 300.0),
        ("CHER-P", 1, 40_000.0, 260.0),
        ("CHER-P without the curriculum", 0, 40_000.0, 200.0),  # faster than CHER-P: not "the best other"
        ("CHER-P without observation normalisation", 0, None, None),
        ("TD3+HER, CHER schedule", 0, None, None),
    ]
    for name, seed, steps, wall in cases:
        folder = tmp_path / "logs" / benchmark.RUNS[name][2] / f"seed{seed}"
        folder.mkdir(parents=True)
        result = {
            "name": name, "seed": seed, "reached": steps is not None, "env_steps": steps, "wall_s": wall,
            "eval_steps": [10_000.0, 20_000.0], "eval_success": [0.5, 0.95 if steps else 0.1],
        }  # fmt: skip
        (folder / "result.json").write_text(json.dumps(result))
    runs = benchmark._finished_runs(tmp_path / "logs")
    assert sorted((r.name, r.seed) for r in runs) == sorted((c[0], c[1]) for c in cases)
    args = argparse.Namespace(
        env="SpaceRobotDualArm-v0", target=0.9, consecutive=2, eval_freq=10_000, eval_episodes=100,
        budget_minutes=12.0, parallel=2,
    )  # fmt: skip
    text = benchmark.report(runs, args, tmp_path)
    baselines, ablation = text.split("## Ablation")
    assert "| CHER-P | 0, 1 | 2 of 2 |" in baselines and "without" not in baselines
    assert "(TD3+HER, CHER schedule): below 0.39" in baselines  # 280 s of a 12 min budget
    assert "| CHER-P without the curriculum | 0 | 1 of 1 | 40000 (40000 - 40000) | 3.3 min" in ablation
    assert (
        "`callback:None` |" in ablation
        and "| CHER-P without observation normalisation | 0 | 0 of 1 |" in ablation
    )
    # An ablation run's command is CHER-P's config with its override.
    assert benchmark.RUNS["CHER-P without action L2"][1:] == (
        "zoo_configs/cher.yml",
        "ablation_no_action_l2",
        ("action_l2:0.0",),
    )


def test_the_normalisation_ablation_changes_nothing_but_the_normaliser(benchmark_module):
    """The override restates CHER-P's policy_kwargs (rl-zoo replaces the entry whole): it must stay the
    config's own with ``normalize_observations=False`` added."""
    from sb3_cher.zoo import load_zoo_config

    benchmark = benchmark_module("time_to_solve")
    override = benchmark.ABLATIONS["CHER-P without observation normalisation"][0]
    key, _, value = override.partition(":")
    config = load_zoo_config(str(Path(benchmark.REPO) / "zoo_configs" / "cher.yml"), "SpaceRobotDualArm-v0")
    assert key == "policy_kwargs"
    assert eval(value) == {**eval(config["policy_kwargs"]), "normalize_observations": False}
