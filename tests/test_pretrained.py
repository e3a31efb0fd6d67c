"""The shipped CHER-P policy loads offline and does what its record says."""

from __future__ import annotations

import pytest

import sb3_cher
from sb3_cher.evaluation import evaluate
from sb3_cher.pretrained import pretrained_metadata


def test_cher_p_is_listed_with_its_record():
    assert "cher-p" in sb3_cher.list_pretrained()
    record = pretrained_metadata("cher-p")
    for key in ("command", "seed", "env_steps", "wall_time_min", "machine", "config", "evaluation"):
        assert key in record
    assert record["env_steps"] > 0 and record["evaluation"]["episodes"] >= 200


@pytest.mark.parametrize("env_kwargs", [{}, {"random_start": True}, {"base_mass": 200.0}])
def test_cher_p_reaches_fresh_goals(env_kwargs):
    model = sb3_cher.load_pretrained("cher-p")
    assert isinstance(model, sb3_cher.CHER)
    summary = evaluate(model, "SpaceRobotDualArm-v0", n_episodes=4, seed=123_456, env_kwargs=env_kwargs)
    stats = summary.stats()
    assert stats["success_rate"] == 1.0
    assert stats["e1_mean"] < 0.02 and stats["e2_mean"] < 0.02
