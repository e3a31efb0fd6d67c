"""Reading learning curves (sb3_cher/runs.py): the time-to-target rules of benchmarks/time_to_solve.py."""

from __future__ import annotations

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
