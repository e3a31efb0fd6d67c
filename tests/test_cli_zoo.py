"""The command line, the rl_zoo3 integration, evaluation and the pretrained registry."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import sb3_cher
from sb3_cher.cli import COMMANDS, main, parse_env_kwargs
from sb3_cher.pretrained import list_pretrained, load_pretrained, pretrained_metadata
from sb3_cher.zoo import algorithm_class, validate_zoo_config
from sb3_cher.zoo_configs import CONFIG_DIR, config_path, shipped_configs

REPO = Path(__file__).resolve().parents[1]

#: zoo algorithm of each shipped config (the others are CHER's)
CONFIG_ALGOS = {
    "wu_ddpg_dense.yml": "ddpg",
    "wang_ppo_dense.yml": "ppo",
    "sac_dense.yml": "sac",
    "td3_her.yml": "td3",
    "td3_her_cher_schedule.yml": "td3",
    "tqc_her_cher_schedule.yml": "tqc",
    "tqc_her_rlzoo.yml": "tqc",
}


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


@pytest.mark.parametrize("name", [c for c in shipped_configs() if "pose_estimator" not in c])
def test_shipped_zoo_configs_are_valid(name):
    """Every entry of every shipped RL config passes the checks (keys, value types, policy_kwargs)."""
    path = config_path(name)
    entries = yaml.load(path.read_text(), Loader=yaml.UnsafeLoader)
    assert entries
    for env_id in entries:
        validate_zoo_config(str(path), CONFIG_ALGOS.get(Path(name).name, "cher"), env_id)


def test_configs_are_found_inside_the_package():
    """The configs are the repository's zoo_configs/ (one source), found through the package."""
    assert CONFIG_DIR.resolve() == (REPO / "zoo_configs").resolve()
    assert config_path("zoo_configs/cher.yml") == config_path("cher.yml") == CONFIG_DIR / "cher.yml"
    with pytest.raises(FileNotFoundError, match="no shipped zoo config named 'nope.yml'.*cher.yml"):
        config_path("nope.yml")
    registry = (REPO / "sb3_cher" / "experiments" / "registry.py").read_text()
    assert "parents[" not in registry


def test_top_level_help_lists_the_commands_and_version(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: sb3-cher")
    assert "``" not in out  # argparse text, not the module docstring's reST
    for name in COMMANDS:
        assert name in out
    assert main([]) == 0 and "usage: sb3-cher" in capsys.readouterr().out
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"sb3-cher {sb3_cher.__version__}"
    assert main(["--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_eval_help_describes_eval(capsys):
    assert main(["eval", "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: sb3-cher eval")
    assert "Table 1" in out and "--episodes" in out and "``" not in out


def test_rl_zoo3_train_cannot_see_cher_but_gets_the_envs(tmp_path):
    """The documented rl_zoo3 route: --algo cher is refused by rl_zoo3 itself; --gym-packages sb3_cher
    gives its own algorithms the envs."""
    base = [sys.executable, "-m", "rl_zoo3.train", "--env", "ConstrainedPointGoal-v0", "--gym-packages"]
    refused = subprocess.run(
        [*base, "sb3_cher", "--algo", "cher"], capture_output=True, text=True, cwd=tmp_path
    )
    assert refused.returncode == 2 and "invalid choice: 'cher'" in refused.stderr
    conf = tmp_path / "td3.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "ConstrainedPointGoal-v0": {
                    "n_timesteps": 200,
                    "policy": "MultiInputPolicy",
                    "learning_starts": 100,
                    "replay_buffer_class": "HerReplayBuffer",
                    "policy_kwargs": "dict(net_arch=[16])",
                }
            }
        )
    )
    args = ["sb3_cher", "--algo", "td3", "--conf-file", str(conf), "-n", "200", "-f", str(tmp_path / "logs")]
    args += ["--eval-freq", "-1", "--num-threads", "1", "--seed", "0"]
    run = subprocess.run([*base, *args], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "logs" / "td3" / "ConstrainedPointGoal-v0_1" / "ConstrainedPointGoal-v0.zip").is_file()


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
    """``sb3-cher train`` through rl_zoo3: with --save-replay-buffer checkpoints carry the replay buffer,
    a run resumes from them (with the shipped config when --conf-file is left out), checkpoints without
    the option hold the model only, and ``sb3-cher eval`` reads the result."""
    logs = tmp_path / "logs"
    common = ["--algo", "cher", "--env", "ConstrainedPointGoal-v0", "-f", str(logs)]
    common += ["--eval-freq", "-1", "--num-threads", "1", "--seed", "3"]
    first = ["train", *common, "--conf-file", "zoo_configs/cher.yml", "-n", "1000", "--save-freq", "600"]
    assert main([*first, "--save-replay-buffer"]) == 0
    run_dir = logs / "cher" / "ConstrainedPointGoal-v0_1"
    checkpoint = run_dir / "rl_model_600_steps.zip"
    assert checkpoint.is_file() and (run_dir / "replay_buffer.pkl").is_file()
    capsys.readouterr()

    resume = ["train", *common, "-n", "200", "--save-freq", "100", "--trained-agent", str(checkpoint)]
    assert main(resume) == 0
    printed = capsys.readouterr().out
    assert "Loading replay buffer" in printed
    assert str(CONFIG_DIR / "cher.yml") in printed  # rl_zoo3 names the config it loaded
    second = logs / "cher" / "ConstrainedPointGoal-v0_2"
    final = second / "ConstrainedPointGoal-v0.zip"
    assert final.is_file() and (second / "rl_model_100_steps.zip").is_file()
    assert not (second / "replay_buffer.pkl").exists()

    out_json = tmp_path / "eval.json"
    args = ["eval", "--model", str(final), "--env", "ConstrainedPointGoal-v0", "--episodes", "3"]
    assert main([*args, "--json", str(out_json), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| ConstrainedPointGoal-v0 | 3 |" in printed
    stats = json.loads(out_json.read_text())["stats"]
    assert stats["episodes"] == 3 and 0.0 <= stats["success_rate"] <= 1.0
    assert os.path.getsize(out_json) > 0


def test_conf_file_resolves_to_shipped_configs_outside_the_repository(tmp_path, monkeypatch):
    from sb3_cher.cli import resolve_conf_file

    monkeypatch.chdir(tmp_path)  # no zoo_configs/ here
    assert resolve_conf_file(None, "cher") == str(CONFIG_DIR / "cher.yml")
    assert resolve_conf_file(None, "ppo") is None  # nothing shipped: rl_zoo3's own hyperparams/ppo.yml
    assert resolve_conf_file("zoo_configs/her_rc.yml", "cher") == str(CONFIG_DIR / "her_rc.yml")
    assert resolve_conf_file("cher_random_start.yml", "cher") == str(CONFIG_DIR / "cher_random_start.yml")
    (tmp_path / "mine.yml").write_text("{}")
    assert resolve_conf_file("mine.yml", "cher") == "mine.yml"  # a file of that name wins
    assert resolve_conf_file("json", "cher") == "json"  # an importable module: rl_zoo3's Python format
    with pytest.raises(ValueError, match="config file 'nope.yml' does not exist.*her_rc.yml"):
        resolve_conf_file("nope.yml", "cher")
