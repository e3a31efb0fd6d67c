"""Tests of the experiments machinery (registry, configs, runner, reports, dispatch, fig4)."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import sb3_cher  # noqa: F401
from sb3_cher.experiments import EXPERIMENTS, experiment_main
from sb3_cher.experiments.registry import (
    ALGORITHMS,
    CONFIG_DIR,
    PAPER_TABLE1,
    PENALTY_SWEEP,
    SWEEP_ALGORITHMS,
    TASKS,
    get_task,
    select_algorithms,
)
from sb3_cher.experiments.runner import (
    RunSpec,
    make_spec,
    pack_folder,
    resolve_backend,
    run_all,
    unpack_folder,
)
from sb3_cher.experiments.table1 import aggregate, check_claims, cost_is_valid

POINT = "ConstrainedPointGoal-v0"
#: The keys in which the constrained variants may differ from CHER-P (zoo_configs/cher.yml).
COST_KEYS = {
    "cost_method",
    "penalty_coef",
    "cost_limit",
    "reward_plus_cost",
    "reward_cost_coef",
    "multiplier_update",
    "lagrangian_lr",
    "lagrangian_init",
    "lagrangian_upper",
}
TINY = dict(n_timesteps=200, test_episodes=2, test_seed=10_000, curve_freq=100, curve_episodes=1)


# --- dispatch -------------------------------------------------------------------------------------


def test_unknown_experiment_names_the_valid_ones():
    with pytest.raises(ValueError, match="table1.*fig3.*fig4"):
        experiment_main(["tabel1"])


def test_experiment_of_a_missing_module_is_refused_clearly(monkeypatch):
    monkeypatch.setitem(EXPERIMENTS, "ghost", "sb3_cher.experiments.no_such_module")
    with pytest.raises(ValueError, match="not available"):
        experiment_main(["ghost"])


def test_dispatch_passes_the_arguments_and_returns_the_status(monkeypatch):
    module = types.ModuleType("fake_experiment")
    seen = {}

    def main(argv):
        seen["argv"] = argv
        return 3

    module.main = main
    monkeypatch.setitem(sys.modules, "fake_experiment", module)
    monkeypatch.setitem(EXPERIMENTS, "fake", "fake_experiment")
    assert experiment_main(["fake", "--quick", "--seeds", "2"]) == 3
    assert seen["argv"] == ["--quick", "--seeds", "2"]


def test_cli_reports_an_unknown_experiment_with_status_2(capsys):
    from sb3_cher.cli import main

    assert main(["experiment", "nope"]) == 2
    assert "valid experiments" in capsys.readouterr().err


# --- registry and configs -------------------------------------------------------------------------


def test_every_algorithm_has_a_valid_config_for_every_task():
    for task in TASKS.values():
        for algorithm in ALGORITHMS + SWEEP_ALGORITHMS:
            spec = make_spec(algorithm, task, 0, None, 10, 10_000, 1000, 2)
            assert spec.env_id == algorithm.train_env(task)
            assert spec.test_env == task.eval_env


def test_space_robot_rows_share_network_and_budget():
    task = get_task("SpaceRobotDualArm-v0")
    budgets = set()
    for algorithm in ALGORITHMS:
        spec = make_spec(algorithm, task, 0, None, 10, 10_000, 1000, 2)
        budgets.add(spec.n_timesteps)
        assert "256, 256, 256" in spec.hyperparams["policy_kwargs"], algorithm.label
        if algorithm.dense:
            assert spec.env_id == "SpaceRobotDualArmDense-v0"
    assert len(budgets) == 1, budgets
    assert set(PAPER_TABLE1) == {a.label for a in ALGORITHMS}


@pytest.mark.parametrize(
    "variant",
    ["cher_p0.yml", "cher_p025.yml", "cher_p1.yml", "cher_p2.yml", "cher_p4.yml", "cher_l.yml", "her_rc.yml"],
)
def test_constrained_variants_differ_from_cher_p_only_in_the_cost(variant):
    reference = yaml.safe_load((CONFIG_DIR / "cher.yml").read_text())
    config = yaml.safe_load((CONFIG_DIR / variant).read_text())
    assert set(config) == set(reference)
    for env_id, entry in config.items():
        ref = reference[env_id]
        differing = {k for k in set(entry) | set(ref) if entry.get(k) != ref.get(k)}
        assert differing and differing <= COST_KEYS, (variant, env_id, differing)


def test_penalty_sweep_rows_have_their_lambda_p_and_stay_out_of_table1_by_default():
    by_key = {a.key: a for a in ALGORITHMS + SWEEP_ALGORITHMS}
    assert set(PENALTY_SWEEP) <= set(by_key)
    for key, penalty in PENALTY_SWEEP.items():
        config = yaml.safe_load(by_key[key].config_path().read_text())
        for env_id, entry in config.items():
            assert entry["cost_method"] == "penalty" and entry["penalty_coef"] == penalty, (key, env_id)
    defaults = {a.key for a in select_algorithms(None)}
    assert defaults == {a.key for a in ALGORITHMS} and not defaults & {a.key for a in SWEEP_ALGORITHMS}
    assert [a.key for a in select_algorithms(["cher_p4", "cher_p05", "cher_p025"])] == [
        "cher_p05",
        "cher_p025",
        "cher_p4",
    ]


def test_unknown_algorithm_key_and_task_are_refused():
    with pytest.raises(ValueError, match="valid keys"):
        select_algorithms(["cher_p05", "nope"])
    with pytest.raises(ValueError, match="known tasks"):
        get_task("CartPole-v1")
    assert [a.key for a in select_algorithms(None)] == [a.key for a in ALGORITHMS]


def test_spec_folder_changes_with_the_budget_not_the_seed():
    algorithm = select_algorithms(["cher_p05"])[0]
    a = make_spec(algorithm, get_task(POINT), 0, 100, 2, 10_000, 50, 1)
    b = make_spec(algorithm, get_task(POINT), 1, 100, 2, 10_000, 50, 1)
    c = make_spec(algorithm, get_task(POINT), 0, 101, 2, 10_000, 50, 1)
    assert a.relative_dir().parent == b.relative_dir().parent != c.relative_dir().parent
    assert RunSpec.from_json(a.to_json()) == a
    with pytest.raises(ValueError, match="steps"):
        make_spec(algorithm, get_task(POINT), 0, 0, 2, 10_000, 50, 1)


def test_backend_choice():
    assert resolve_backend("local", None) == "local"
    with pytest.raises(ValueError, match="valid choices"):
        resolve_backend("slurm", None)
    with pytest.raises(ValueError, match="ray"):
        resolve_backend("local", "ray://head:10001")
    try:
        import ray  # noqa: F401
    except ImportError:
        assert resolve_backend("auto", None) == "local"
        with pytest.raises(ValueError, match="pip install"):
            resolve_backend("ray", None)


def test_pack_and_unpack_a_run_folder_without_replay_buffers(tmp_path):
    (tmp_path / "src" / "train").mkdir(parents=True)
    (tmp_path / "src" / "DONE.json").write_text("{}")
    (tmp_path / "src" / "train" / "model.zip").write_bytes(b"weights")
    (tmp_path / "src" / "train" / "replay_buffer.pkl").write_bytes(b"big")
    unpack_folder(pack_folder(tmp_path / "src"), tmp_path / "dst")
    assert (tmp_path / "dst" / "train" / "model.zip").read_bytes() == b"weights"
    assert (tmp_path / "dst" / "DONE.json").is_file()
    assert not (tmp_path / "dst" / "train" / "replay_buffer.pkl").exists()


# --- aggregation and the claims -----------------------------------------------------------


def _row(e1, e2, cost):
    return {"e1_mean": e1, "e2_mean": e2, "cost_mean": cost}


def test_aggregate_is_over_seed_means():
    out = aggregate([
        {"e1_mean": 0.01, "e2_mean": 0.03, "cost_mean": 10.0, "success_rate": 1.0},
        {"e1_mean": 0.03, "e2_mean": 0.05, "cost_mean": 20.0, "success_rate": 0.5},
    ])  # fmt: skip
    assert out["seeds"] == 2
    assert out["e1_mean"] == pytest.approx(0.02) and out["e1_std"] == pytest.approx(0.01)
    assert out["cost_mean"] == pytest.approx(15.0) and out["success_rate_mean"] == pytest.approx(0.75)


def test_cost_validity_follows_the_paper():
    assert cost_is_valid(_row(0.04, 0.3, 1.0))  # e1 or e2 within 0.05 m
    assert not cost_is_valid(_row(0.06, 0.3, 1.0))


def test_claims_are_measured_both_ways():
    good = {
        "wu_ddpg": _row(0.3, 0.3, 9.0),
        "wang_ppo": _row(0.2, 0.2, 8.0),
        "sac_d": _row(0.1, 0.1, 5000.0),
        "her_rc": _row(0.3, 0.4, 40.0),
        "cher_l": _row(0.013, 0.014, 139.0),
        "cher_p0": _row(0.012, 0.014, 135.0),
        "cher_p1": _row(0.012, 0.014, 134.0),
        "cher_p05": _row(0.014, 0.015, 131.0),
    }
    # Without the seeds a comparison of two learned rows is one value each: never resolved.
    lines = check_claims(good)
    assert "**holds**" in lines[0] and all("not resolved" in line for line in lines[1:4])
    assert "falls monotonically" not in lines[4]  # lambda_p 0, 0.5, 1: 135, 131, 134
    seeds = {
        "her_rc": [_row(0.30, 0.40, 40.0), _row(0.32, 0.38, 42.0), _row(0.31, 0.39, 41.0)],
        "cher_p05": [_row(0.014, 0.015, 131.0), _row(0.013, 0.016, 130.0), _row(0.015, 0.014, 132.0)],
        "cher_p0": [_row(0.012, 0.014, 135.0), _row(0.013, 0.013, 136.0), _row(0.012, 0.015, 134.0)],
    }
    lines = check_claims(good, seeds)
    assert "HER-R+C is less accurate" in lines[1] and "**holds**" in lines[1]
    assert "HER-R+C has a higher cost" in lines[2] and "**does not hold**" in lines[2]  # lower, by far
    assert "**holds**" in lines[3]  # 131 +- 1 against 135 +- 1
    close = dict(seeds, cher_p0=[_row(0.012, 0.014, c) for c in (129.0, 133.0, 131.5)])
    assert "not resolved" in check_claims(good, close)[3]
    bad = dict(good, sac_d=_row(0.01, 0.01, 5.0), cher_p05=_row(0.014, 0.015, 140.0))
    lines = check_claims(bad, dict(seeds, cher_p05=[_row(0.014, 0.015, c) for c in (140.0, 141.0, 139.0)]))
    assert "does not hold" in lines[0] and "does not hold" in lines[3]


# --- runs: training, caching, failure reporting and the reports (one batch of tiny runs) -----------


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """CHER-P and Wang's PPO (VecNormalize) trained for 200 steps on the point env, plus a broken run."""
    log_dir = tmp_path_factory.mktemp("runs")
    task = get_task(POINT)
    cher, ppo = select_algorithms(["wang_ppo", "cher_p05"])
    specs = [make_spec(a, task, 0, TINY["n_timesteps"], *list(TINY.values())[1:]) for a in (cher, ppo)]
    broken = RunSpec(**{**specs[1].__dict__, "hyperparams": {**specs[1].hyperparams, "not_a_key": 1}})
    outcomes = run_all([*specs, broken], log_dir, workers=3, progress=False)
    return log_dir, outcomes


def test_runs_finish_with_test_results_and_curves(tiny_runs):
    _, outcomes = tiny_runs
    for outcome in outcomes[:2]:
        assert outcome.status == "done", outcome.record
        episodes = json.loads((outcome.run_dir / "test.json").read_text())["episodes"]
        assert [e["seed"] for e in episodes] == [10_000, 10_001]
        curve = (outcome.run_dir / "test_curve.csv").read_text().splitlines()
        assert len(curve) >= 3  # header, the untrained policy, ..., the final model
        assert "TestCurveCallback" in (outcome.run_dir / "config.yml").read_text()
        assert outcome.record["n_timesteps"] == TINY["n_timesteps"]


def test_a_failed_run_is_reported_with_its_log(tiny_runs):
    outcome = tiny_runs[1][2]
    assert outcome.status == "failed"
    assert (outcome.run_dir / "FAILED.json").is_file() and not (outcome.run_dir / "DONE.json").exists()
    assert outcome.log_path.is_file()
    assert "not_a_key" in "\n".join(outcome.record["log_tail"])


def test_a_shipped_run_comes_back_as_its_folder(tiny_runs, tmp_path):
    """What a Ray task does on a cluster node, here on this machine (the broken spec fails fast)."""
    from sb3_cher.experiments.runner import execute_shipped

    broken = tiny_runs[1][2].spec
    returncode, archive = execute_shipped(broken.to_json())
    assert returncode != 0
    unpack_folder(archive, tmp_path / "back")
    assert RunSpec.from_json((tmp_path / "back" / "spec.json").read_text()) == broken
    assert "not_a_key" in (tmp_path / "back" / "train.log").read_text()


class _FakeRay(types.ModuleType):
    """Just enough of Ray's API (init, remote, wait, get) to run tasks synchronously in this process."""

    def __init__(self):
        super().__init__("ray")
        self.initialized_with = None

    def is_initialized(self):
        return self.initialized_with is not None

    def init(self, address=None):
        self.initialized_with = address or "local"

    def remote(self, num_cpus=1):
        def wrap(function):
            return types.SimpleNamespace(remote=lambda *args: function(*args))

        return wrap

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return ref


def test_the_ray_backend_ships_specs_and_unpacks_the_results(tiny_runs, tmp_path, monkeypatch):
    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    broken = tiny_runs[1][2].spec
    outcomes = run_all([broken], tmp_path, backend="auto", ray_address="ray://head:10001", progress=False)
    assert fake.initialized_with == "ray://head:10001"
    assert outcomes[0].status == "failed" and outcomes[0].run_dir.is_relative_to(tmp_path)
    assert "not_a_key" in outcomes[0].log_path.read_text()


def test_a_finished_run_is_not_redone(tiny_runs):
    log_dir, outcomes = tiny_runs
    done = outcomes[0].run_dir / "DONE.json"
    before = done.stat().st_mtime_ns
    again = run_all([outcomes[0].spec], log_dir, progress=False)
    assert again[0].status == "cached" and done.stat().st_mtime_ns == before


def test_table1_and_fig3_report_the_finished_runs(tiny_runs, tmp_path):
    from sb3_cher.experiments import fig3, table1

    log_dir, _ = tiny_runs
    common = [
        "--env", POINT, "--algorithms", "wang_ppo", "cher_p05", "--steps", "200", "--seeds", "1",
        "--test-episodes", "2", "--curve-freq", "100", "--curve-episodes", "1", "--log-dir", str(log_dir),
        "--backend", "local", "--no-progress",
    ]  # fmt: skip
    assert table1.main([*common, "--no-model-based", "--output", str(tmp_path / "t1")]) == 0
    text = (tmp_path / "t1" / "table1.md").read_text()
    assert "Wang's method" in text and "CHER-P (λp=0.5)" in text
    assert "0.255 ± 0.110" in text  # the paper's number next to ours
    assert "Command: `sb3-cher experiment table1" in text and "seeds 0..0" in text
    rows = json.loads((tmp_path / "t1" / "table1.json").read_text())["rows"]
    assert rows["cher_p05"]["seeds"] == 1 and np.isfinite(rows["cher_p05"]["e1_mean"])
    assert (tmp_path / "t1" / "table1.png").stat().st_size > 0
    # The page written again from the JSON alone: the same table, the original command, a line saying so.
    again = tmp_path / "t1_again"
    assert table1.main(["--report-from", str(tmp_path / "t1" / "table1.json"), "--output", str(again)]) == 0
    table = [line for line in text.splitlines() if line.startswith("| ")]
    text_again = (again / "table1.md").read_text()
    assert table == [line for line in text_again.splitlines() if line.startswith("| ")]
    assert "seeds 0..0" in text_again and "written again from that run's `table1.json`" in text_again
    assert json.loads((again / "table1.json").read_text())["rows"] == rows
    with pytest.raises(FileNotFoundError, match="report-from"):
        table1.main(["--report-from", str(tmp_path / "missing.json"), "--output", str(again)])
    assert fig3.main([*common, "--output", str(tmp_path / "f3")]) == 0
    assert (tmp_path / "f3" / "fig3.png").stat().st_size > 0
    assert "Wang's method" in (tmp_path / "f3" / "fig3.csv").read_text()


# --- fig4 (with the model-based controller: no training needed) ------------------------------------


def test_error_trajectory_starts_at_the_reset_errors():
    from sb3_cher.controllers import JacobianController
    from sb3_cher.experiments.fig4 import error_trajectory

    env = gym.make("SpaceRobotDualArm-v0", max_episode_steps=5, random_start=True)
    controller = JacobianController(env)
    errors = error_trajectory(controller, env, seed=3)
    obs, _ = env.reset(seed=3)
    initial = env.unwrapped.task.arm_distances(obs["achieved_goal"], obs["desired_goal"])
    assert errors.shape == (6, 2) and np.allclose(errors[0], initial)
    assert errors[-1].max() < errors[0].max()  # the controller closes in on the goals
    noisy = error_trajectory(controller, env, 3, noise_std=0.5, rng=np.random.default_rng(0))
    assert not np.allclose(noisy, errors)
    with pytest.raises(ValueError, match="noise_std"):
        error_trajectory(controller, env, 3, noise_std=-1.0)


def test_fig4_end_to_end_with_the_controller(tmp_path):
    from sb3_cher.experiments import fig4

    argv = [
        "--model", "jacobian", "--pairs", "1", "--repetitions", "2", "--masses", "0.5", "1.0",
        "--mass-episodes", "1", "--output", str(tmp_path), "--no-progress",
    ]  # fmt: skip
    assert fig4.main(argv) == 0
    text = (tmp_path / "fig4.md").read_text()
    assert "| 200 (50 %)" in text and "| 400 (100 %)" in text
    data = json.loads((tmp_path / "fig4.json").read_text())
    assert data["pairs"][0]["n"] == 2 and len(data["pairs"][0]["mean"]) == 101
    assert (tmp_path / "fig4.png").stat().st_size > 0
    with pytest.raises(ValueError, match="masses"):
        fig4.main(["--model", "jacobian", "--masses", "0", "--output", str(tmp_path)])


def test_fig4_notes_say_how_a_model_file_was_trained(tmp_path):
    from sb3_cher.experiments import fig4

    argv = [
        "--model", "jacobian", "--pairs", "1", "--repetitions", "1", "--masses", "1.0",
        "--mass-episodes", "1", "--output", str(tmp_path), "--no-progress",
        "--note", "trained by sb3-cher train --seed 0", "--note=fixed start only, 300000 env steps",
    ]  # fmt: skip
    assert fig4.main(argv) == 0
    text = (tmp_path / "fig4.md").read_text()
    assert "Note 1: trained by sb3-cher train --seed 0  " in text
    assert "Note 2: fixed start only, 300000 env steps  " in text
    command = next(line for line in text.splitlines() if line.startswith("Command:"))
    assert command.count("--note ...") == 2 and "fixed start" not in command
    provenance = json.loads((tmp_path / "fig4.json").read_text())["provenance"]
    assert provenance["Note 2"] == "fixed start only, 300000 env steps"
    with pytest.raises(ValueError, match="--note"):
        fig4.main([*argv, "--note", " "])


def test_fig4_auto_without_a_policy_says_what_to_pass(tmp_path, monkeypatch):
    from sb3_cher.experiments import fig4

    monkeypatch.setattr("sb3_cher.pretrained.list_pretrained", lambda: {})
    with pytest.raises(ValueError, match="--model"):
        fig4.resolve_policy("auto", "cher", str(tmp_path))


def test_paper_table_has_every_row_of_the_paper():
    assert len(PAPER_TABLE1) == 8 and PAPER_TABLE1["CHER-P (λp=0.5)"][:4] == (0.014, 0.002, 0.015, 0.004)
    assert Path(CONFIG_DIR, "cher.yml").is_file()
