"""The shipped CHER-P policy loads offline and does what its record says."""

from __future__ import annotations

import json
import zipfile

import pytest

import sb3_cher
from sb3_cher.evaluation import evaluate
from sb3_cher.pretrained import pretrained_metadata, pretrained_path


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


def test_cher_p_loads_for_inference_light_and_predicts_as_the_full_model(tmp_path):
    """The inference load: a two-episode buffer and a stand-in optimiser; same actions as the full load;
    refuses to train; a save of it loads back with Adam and the same actions."""
    import numpy as np

    from sb3_cher.pretrained import InferenceOptimizer, load_pretrained, make_pretrained_env

    env = make_pretrained_env("cher-p")
    light = load_pretrained("cher-p", env=env)
    full = load_pretrained("cher-p", env=env, for_training=True)
    assert light.replay_buffer.buffer_size == 2 * env.spec.max_episode_steps
    saved = json.loads(zipfile.ZipFile(pretrained_path("cher-p")).read("data"))
    assert full.replay_buffer.buffer_size == saved["buffer_size"] == 1_000_000
    assert isinstance(light.actor.optimizer, InferenceOptimizer)
    assert not isinstance(full.actor.optimizer, InferenceOptimizer)
    obs, _ = env.reset(seed=7)
    action = light.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(action, full.predict(obs, deterministic=True)[0])

    light.save(tmp_path / "copy")
    again = sb3_cher.CHER.load(tmp_path / "copy", env=env)
    assert not isinstance(again.actor.optimizer, InferenceOptimizer)
    np.testing.assert_array_equal(action, again.predict(obs, deterministic=True)[0])

    light.learning_starts = 0
    with pytest.raises(RuntimeError, match="for_training=True"):
        light.learn(3 * env.spec.max_episode_steps)
    env.close()


def test_load_pretrained_imports_neither_rl_zoo3_nor_dynamo():
    """What made the load take seconds: rl_zoo3's import (to look up the class) and torch._dynamo's (the
    first torch optimiser). A fresh process, so nothing earlier imported them."""
    import subprocess
    import sys

    code = (
        "import sys, sb3_cher; m = sb3_cher.load_pretrained('cher-p'); "
        "print(sorted(k for k in ('rl_zoo3', 'torch._dynamo') if k in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_shipped_pose_estimator_is_not_a_policy():
    assert "pose-estimator" in sb3_cher.list_pretrained()
    assert "pose-estimator" not in sb3_cher.list_pretrained(kind="policy")
    with pytest.raises(ValueError, match="'pose-estimator' is a shipped pose_estimator, not a policy"):
        sb3_cher.load_pretrained("pose-estimator")


def test_evaluate_runs_on_one_torch_thread_and_restores_them():
    import torch

    seen = []

    class Recorder:
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            seen.append(torch.get_num_threads())
            return observation["desired_goal"] * 0.0, None

    before = torch.get_num_threads()
    evaluate(Recorder(), "ConstrainedPointGoal-v0", n_episodes=1, seed=0, progress=False)
    assert set(seen) == {1} and torch.get_num_threads() == before
    for bad in ({"seed": -1}, {"n_episodes": 0}, {"num_threads": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            evaluate(Recorder(), "ConstrainedPointGoal-v0", **{"n_episodes": 1, "seed": 0, **bad})
