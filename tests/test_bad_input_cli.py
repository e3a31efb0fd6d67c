"""Bad input to the command line and to CHER's files: each refused with a message naming the problem.

Every row is a probe that once ended in a traceback (``sb3-cher``'s ``main`` caught only ``ValueError``)
or in an error from deep inside a library (``BadZipFile``, ``KeyError 'policy.optimizer'``,
``JSONDecodeError``, a numpy broadcast error at the first transition). Each is run through
:func:`sb3_cher.cli.main`: exit status 2, one line on stderr that matches the expected message, no
traceback.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import sb3_cher
from sb3_cher.cli import main

POINT = "ConstrainedPointGoal-v0"


def _tiny_cher(env_id: str) -> sb3_cher.CHER:
    env = gym.make(env_id)
    return sb3_cher.CHER(
        "MultiInputPolicy", env, buffer_size=300, learning_starts=50, policy_kwargs=dict(net_arch=[8])
    )


def _rewrite_zip(
    source: Path, target: Path, drop: str | None = None, replace: dict[str, bytes] | None = None
):
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for name in src.namelist():
            if name == drop:
                continue
            dst.writestr(name, (replace or {}).get(name, src.read(name)))
    return target


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Model files and configs for the probes: one good model and its broken copies."""
    root = tmp_path_factory.mktemp("bad_input")
    model = _tiny_cher(POINT)
    good = root / "good.zip"
    model.save(good)
    out = {"good": good}
    out["garbage"] = root / "garbage.zip"
    out["garbage"].write_bytes(b"this is not a zip archive" * 10)
    out["no_policy"] = _rewrite_zip(good, root / "no_policy.zip", drop="policy.pth")
    out["broken_data"] = _rewrite_zip(good, root / "broken_data.zip", replace={"data": b'{"policy_class": '})
    # a run folder whose replay buffer is another env's (the dual arm's observations are 43-dim)
    resume = root / "resume"
    resume.mkdir()
    model.save(resume / "model.zip")
    dual = _tiny_cher("SpaceRobotDualArm-v0")
    dual.save_replay_buffer(resume / "replay_buffer.pkl")
    out["foreign_buffer_model"] = resume / "model.zip"
    out["foreign_buffer"] = resume / "replay_buffer.pkl"
    entry = {"n_timesteps": 100, "policy": "MultiInputPolicy", "learning_starts": 50}
    configs = {
        "yaml_syntax": f"{POINT}:\n  n_timesteps: [100\n  policy: MultiInputPolicy\n",
        "not_a_mapping": "- just\n- a list\n",
        "fifty": yaml.safe_dump({POINT: {**entry, "learning_starts": "fifty"}}),
        "policy_kwargs": yaml.safe_dump(
            {POINT: {**entry, "policy_kwargs": "dict(net_arch=[8], net_arc=[8])"}}
        ),
        "no_n_timesteps": yaml.safe_dump({POINT: {"policy": "MultiInputPolicy"}}),
        "bool_batch": yaml.safe_dump({POINT: {**entry, "batch_size": True}}),
    }
    for name, text in configs.items():
        out[name] = root / f"{name}.yml"
        out[name].write_text(text)
    return out


EVAL = ["eval", "--env", POINT, "--episodes", "1", "--no-progress"]
TRAIN = ["train", "--algo", "cher", "--env", POINT, "-n", "100", "--eval-freq", "-1"]

#: (argv with {file} placeholders, regex the error line must match)
CLI_ROWS = [
    (
        [*EVAL, "--model", "jacobian", "--env-kwargs", "foo:1"],
        r"takes no option\(s\) \['foo'\].*hazard_radius",
    ),
    ([*EVAL, "--model", "jacobian", "--seed", "-1"], r"argument --seed: must be >= 0, got -1"),
    ([*EVAL, "--model", "jacobian", "--episodes", "0"], r"argument --episodes: must be >= 1, got 0"),
    ([*EVAL, "--model", "jacobian", "--seed", "x"], r"argument --seed: expected an integer, got 'x'"),
    ([*EVAL, "--model", "pose-estimator"], r"'pose-estimator' is a shipped model but not a policy.*cher-p"),
    (
        [*EVAL, "--model", "jacobian", "--json", "/nonexistent/x.json"],
        r"--json .*folder '/nonexistent' does not",
    ),
    (
        [*EVAL, "--model", "jacobian", "--csv", "/nonexistent/x.csv"],
        r"--csv .*folder '/nonexistent' does not",
    ),
    ([*EVAL, "--model", "{garbage}"], r"garbage\.zip is not a saved model \(not a zip archive\)"),
    (
        [*EVAL, "--model", "{no_policy}"],
        r"no_policy\.zip is not a complete saved model: it lacks \['policy\.pth'\]",
    ),
    ([*EVAL, "--model", "{broken_data}"], r"broken_data\.zip: its 'data' entry is not valid JSON"),
    ([*EVAL, "--model", "{good}", "--algo", "td4"], r"unknown algorithm 'td4'"),
    ([*EVAL, "--model", "jacobian", "--env", "NoSuchEnv-v0"], r"unknown env ID 'NoSuchEnv-v0'"),
    (
        [*TRAIN, "--conf-file", "{yaml_syntax}"],
        r"yaml_syntax\.yml is not valid YAML at line 3, column 9: expected ','",
    ),
    ([*TRAIN, "--conf-file", "{not_a_mapping}"], r"must map env IDs to hyperparameters, got a list"),
    ([*TRAIN, "--conf-file", "{fifty}"], r"learning_starts must be int, got str 'fifty'"),
    ([*TRAIN, "--conf-file", "{bool_batch}"], r"batch_size must be int, got bool True"),
    ([*TRAIN, "--conf-file", "{policy_kwargs}"], r"unknown policy_kwargs key\(s\) \['net_arc'\].*net_arch"),
    ([*TRAIN, "--conf-file", "{no_n_timesteps}"], r"lacks the key\(s\) \['n_timesteps'\]"),
    ([*TRAIN, "--conf-file", "missing.yml"], r"config file 'missing\.yml' does not exist.*cher\.yml"),
    ([*TRAIN, "--hyperparams", "learning_starts:fifty"], r"--hyperparams 'learning_starts:fifty': rl_zoo3"),
    ([*TRAIN, "--hyperparams", "learning_starts:'fifty'"], r"learning_starts must be int, got str 'fifty'"),
    (
        [*TRAIN, "--hyperparams", "learning_starts"],
        r"--hyperparams item 'learning_starts' is not of the form",
    ),
    ([*TRAIN, "--env-kwargs", "foo:1"], r"takes no option\(s\) \['foo'\]"),
    (
        [*TRAIN, "--trained-agent", "/nonexistent/model.zip"],
        r"--trained-agent '/nonexistent/model\.zip' is not",
    ),
    (
        [*TRAIN, "--trained-agent", "{foreign_buffer_model}"],
        r"replay buffer .* does not fit this model.*\(43,\)",
    ),
]


@pytest.mark.parametrize("argv, message", CLI_ROWS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in CLI_ROWS])
def test_cli_refuses_bad_input_naming_it(files, argv, message, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # train's logs/ and eval's outputs land here
    argv = [arg.format(**{k: str(v) for k, v in files.items()}) for arg in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert re.search(message, err), err


def test_json_path_is_checked_before_any_episode(monkeypatch, capsys):
    """A bad --json is refused before the evaluation runs (it used to fail after all the episodes)."""

    def must_not_run(*args, **kwargs):
        raise AssertionError("evaluate() ran before the output path was checked")

    monkeypatch.setattr("sb3_cher.evaluation.evaluate", must_not_run)
    assert main([*EVAL, "--model", "jacobian", "--json", "/nonexistent/x.json"]) == 2
    assert "does not exist" in capsys.readouterr().err


#: CHER's own load paths, called directly: (what, call, regex)
FILE_ROWS = [
    ("garbage", lambda f: sb3_cher.CHER.load(f["garbage"]), r"not a saved model \(not a zip archive\)"),
    ("no policy.pth", lambda f: sb3_cher.CHER.load(f["no_policy"]), r"lacks \['policy\.pth'\]"),
    ("broken data", lambda f: sb3_cher.CHER.load(f["broken_data"]), r"'data' entry is not valid JSON"),
    ("missing file", lambda f: sb3_cher.CHER.load(Path(f["good"]).with_name("none")), r"no model file"),
]


@pytest.mark.parametrize("what, call, message", FILE_ROWS, ids=[row[0] for row in FILE_ROWS])
def test_cher_load_refuses_broken_files(files, what, call, message):
    with pytest.raises((ValueError, FileNotFoundError), match=message):
        call(files)


def test_another_envs_buffer_is_refused_and_the_model_keeps_its_own(files):
    model = sb3_cher.CHER.load(files["good"], env=gym.make(POINT))
    own = model.replay_buffer
    with pytest.raises(ValueError, match=r"does not fit this model.*observations .*'observation': \(43,\)"):
        model.load_replay_buffer(files["foreign_buffer"])
    assert model.replay_buffer is own
    model.learn(60)  # still trains: the refused buffer did not replace its own


@pytest.mark.parametrize(
    "content, message",
    [
        ("", r"first line is not '#' \+ JSON"),
        ('{"t_start": 0}\nr,l,t\n', r"first line is not '#' \+ JSON"),
        ('#{"t_start": 0}\nr,t\n-1,1.0\n', r"no column\(s\) \['l'\]"),
    ],
)
def test_run_curves_refuse_a_broken_monitor_file(tmp_path, content, message):
    from sb3_cher.runs import read_run

    (tmp_path / "0.monitor.csv").write_text(content)
    with pytest.raises(ValueError, match=message):
        read_run(tmp_path)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"initial": "fifty"}, TypeError, r"initial must be a number, got str 'fifty'"),
        ({"final": float("nan")}, ValueError, r"final must be finite"),
        ({"final": 0.1, "initial": 0.05}, ValueError, r"need 0 < final <= initial"),
        ({"factor": 1.5}, ValueError, r"factor must be in \(0, 1\)"),
        ({"success_rate": None}, TypeError, r"success_rate must be a number, got NoneType"),
        ({"window": 2.5}, TypeError, r"window must be an integer, got float 2\.5"),
        ({"window": 0}, ValueError, r"window must be >= 1"),
    ],
)
def test_curriculum_callback_refuses_bad_settings(kwargs, error, message):
    from sb3_cher.training import ThresholdCurriculumCallback

    with pytest.raises(error, match=message):
        ThresholdCurriculumCallback(**kwargs)


class _ZeroPolicy:
    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return observation["desired_goal"] * 0.0, None


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"policy": object()}, TypeError, r"policy must have a predict\(obs, deterministic=True\) method"),
        ({"env_id": "NoSuchEnv-v0"}, ValueError, r"unknown env ID 'NoSuchEnv-v0'"),
        ({"n_episodes": 2.5}, ValueError, r"n_episodes must be an integer >= 1, got 2\.5"),
        ({"seed": True}, ValueError, r"seed must be an integer >= 0, got True"),
        ({"num_threads": -2}, ValueError, r"num_threads must be None or an integer >= 1"),
    ],
)
def test_evaluate_refuses_bad_arguments(kwargs, error, message):
    from sb3_cher.evaluation import evaluate

    arguments = {"policy": _ZeroPolicy(), "env_id": POINT, "n_episodes": 1, "seed": 0, **kwargs}
    with pytest.raises(error, match=message):
        evaluate(arguments.pop("policy"), arguments.pop("env_id"), progress=False, **arguments)
