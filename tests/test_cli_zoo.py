"""The command line, the rl_zoo3 integration, evaluation and the pretrained registry."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

import sb3_cher
from sb3_cher.cli import main, parse_env_kwargs
from sb3_cher.pretrained import list_pretrained, load_pretrained, pretrained_metadata
from sb3_cher.zoo import algorithm_class, validate_zoo_config

REPO = Path(__file__).resolve().parents[1]


def test_parse_env_kwargs_literals_and_strings():
    assert parse_env_kwargs(["base_mass:200.0", "random_start:True", "reward_type:dense"]) == {
        "base_mass": 200.0,
        "random_start": True,
        "reward_type": "dense",
    }
    with pytest.raises(ValueError, match="key:value"):
        parse_env_kwargs(["base_mass=200"])


def test_unknown_algorithm_names_choices():
    assert algorithm_class("cher") is sb3_cher.CHER
    with pytest.raises(ValueError, match="unknown algorithm 'chr'.*'cher'"):
        algorithm_class("chr")


def test_unknown_config_key_is_refused(tmp_path):
    conf = tmp_path / "bad.yml"
    conf.write_text(yaml.safe_dump({"ConstrainedPointGoal-v0": {"n_timesteps": 10, "penalty_coeff": 0.5}}))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['penalty_coeff'\].*penalty_coef"):
        validate_zoo_config(str(conf), "cher", "ConstrainedPointGoal-v0")


def test_committed_zoo_configs_are_valid():
    for env_id in ("SpaceRobotDualArm-v0", "ConstrainedPointGoal-v0"):
        validate_zoo_config(str(REPO / "zoo_configs" / "cher.yml"), "cher", env_id)


def test_cli_errors_name_the_problem(capsys):
    assert main(["bogus"]) == 2
    assert "unknown command 'bogus'" in capsys.readouterr().err
    assert main(["eval", "--model", "jacobian", "--env", "SpaceRobotDualArmm-v0"]) == 2
    err = capsys.readouterr().err
    assert "unknown env ID 'SpaceRobotDualArmm-v0'" in err and "SpaceRobotDualArm-v0" in err
    assert main(["train", "--algo", "cher2", "--env", "ConstrainedPointGoal-v0"]) == 2
    assert "unknown algorithm 'cher2'" in capsys.readouterr().err
    assert main(["eval", "--model", "no-such-model", "--env", "ConstrainedPointGoal-v0"]) == 2
    assert "neither a model file" in capsys.readouterr().err


def test_pretrained_registry_lists_and_refuses_unknown():
    shipped = list_pretrained()
    assert isinstance(shipped, dict)
    with pytest.raises(KeyError, match="no pretrained model named 'nope'"):
        pretrained_metadata("nope")
    with pytest.raises(KeyError):
        load_pretrained("nope")


def test_train_checkpoint_resume_and_eval(tmp_path, capsys):
    """``sb3-cher train`` through rl_zoo3: checkpoints carry the replay buffer, a run resumes from them,
    and ``sb3-cher eval`` reads the result."""
    logs = tmp_path / "logs"
    conf = str(REPO / "zoo_configs" / "cher.yml")
    common = ["--algo", "cher", "--env", "ConstrainedPointGoal-v0", "--conf-file", conf, "-f", str(logs)]
    common += ["--eval-freq", "-1", "--num-threads", "1", "--seed", "3"]
    assert main(["train", *common, "-n", "1000", "--save-freq", "600", "--save-replay-buffer"]) == 0
    run_dir = logs / "cher" / "ConstrainedPointGoal-v0_1"
    checkpoint = run_dir / "rl_model_600_steps.zip"
    assert checkpoint.is_file() and (run_dir / "replay_buffer.pkl").is_file()
    capsys.readouterr()

    assert main(["train", *common, "-n", "200", "--trained-agent", str(checkpoint)]) == 0
    assert "Loading replay buffer" in capsys.readouterr().out
    final = logs / "cher" / "ConstrainedPointGoal-v0_2" / "ConstrainedPointGoal-v0.zip"
    assert final.is_file()

    out_json = tmp_path / "eval.json"
    args = ["eval", "--model", str(final), "--env", "ConstrainedPointGoal-v0", "--episodes", "3"]
    assert main([*args, "--json", str(out_json), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| ConstrainedPointGoal-v0 | 3 |" in printed
    stats = json.loads(out_json.read_text())["stats"]
    assert stats["episodes"] == 3 and 0.0 <= stats["success_rate"] <= 1.0
    assert os.path.getsize(out_json) > 0
