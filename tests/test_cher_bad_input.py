"""Bad input to CHER, as a new user gives it: refused naming what is wrong, or accepted as meant."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import optuna
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_cher  # noqa: F401  (registers the envs)
from sb3_cher import CHER
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv
from sb3_cher.experiments.callbacks import CostEvalCallback

pytestmark = pytest.mark.usefixtures("one_torch_thread")

POINT = "ConstrainedPointGoal-v0"


def _model(env=POINT, **kwargs) -> CHER:
    kwargs.setdefault("policy_kwargs", dict(net_arch=[16]))
    kwargs.setdefault("buffer_size", 2_000)
    kwargs.setdefault("learning_starts", 100)
    kwargs.setdefault("batch_size", 32)
    kwargs.setdefault("seed", 0)
    return CHER("MultiInputPolicy", env, **kwargs)


class NaNCostEnv(ConstrainedPointGoalEnv):
    def _get_info(self):
        return {**super()._get_info(), "cost": float("nan")}


# --- refused at construction, naming the argument ------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(tau=-1.0), r"tau .*\(0, 1\]"),
        (dict(tau=0.0), r"tau .*\(0, 1\]"),
        (dict(tau=1.5), r"tau .*\(0, 1\]"),
        (dict(tau=float("nan")), "tau must be a finite number"),
        (dict(gamma=1.5), r"gamma .*\[0, 1\]"),
        (dict(gamma=-0.1), r"gamma .*\[0, 1\]"),
        (dict(gamma=1.0, clip_reward_q=True), "unbounded at gamma=1"),
        (dict(batch_size=0), "batch_size must be an int >= 1"),
        (dict(batch_size=32.5), "batch_size must be an int >= 1"),
        (dict(buffer_size=0), "buffer_size must be an int >= 1"),
        (dict(learning_starts=-1), "learning_starts must be an int >= 0"),
        (dict(penalty_coef=np.float32(-0.5)), "penalty_coef must be a finite number >= 0"),
        (dict(penalty_coef="0.5"), "penalty_coef must be a finite number >= 0"),
        (dict(cost_limit=np.inf), "cost_limit must be a finite number >= 0"),
        (dict(clip_reward_q=[0, -50]), "clip_reward_q must be a bool or a \\(low, high\\) pair"),
        (dict(clip_reward_q=[-50]), "clip_reward_q must be a bool or a \\(low, high\\) pair"),
        (dict(clip_reward_q="yes"), "clip_reward_q must be a bool or a \\(low, high\\) pair"),
        (dict(lagrangian_kwargs=dict(step=0.1)), r"unknown lagrangian_kwargs key\(s\) \['step'\]"),
        (dict(collapse_window=0), "collapse window must be an int >= 1"),
        (dict(noise_std=-0.1), "noise_std must be a finite number >= 0"),
    ],
    ids=lambda value: str(value) if isinstance(value, dict) else "",
)
def test_bad_argument_is_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _model(**kwargs)


# --- accepted as meant ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, attribute, expected",
    [
        (dict(penalty_coef=np.float32(0.5)), "penalty_coef", 0.5),
        (dict(cost_method="lagrangian", cost_limit=np.int64(10)), "cost_limit", 10.0),
        (dict(cost_limit=np.float64(2.0)), "cost_limit", 2.0),
        (dict(tau=1), "tau", 1),
        (dict(clip_reward_q=[-50, 0]), "clip_reward_q", (-50.0, 0.0)),
        (dict(clip_reward_q=(-50, 0)), "clip_reward_q", (-50.0, 0.0)),
    ],
    ids=[
        "np.float32 penalty_coef",
        "np.int64 cost_limit",
        "np.float64 cost_limit",
        "tau=1",
        "list clip",
        "tuple clip",
    ],
)
def test_numpy_scalars_and_yaml_lists_are_accepted(kwargs, attribute, expected):
    model = _model(**kwargs)
    value = getattr(model, attribute)
    assert value == expected and type(value) is type(expected)


def test_clip_reward_q_list_round_trips_save_and_load_and_clips(tmp_path):
    model = _model(clip_reward_q=[-50, 0])
    assert model._reward_q_clip_bounds() == (-50.0, 0.0)
    model.save(tmp_path / "clipped")
    # the JSON of the file holds a list: it comes back as the pair and clipping stays on
    data = json.loads(__import__("zipfile").ZipFile(tmp_path / "clipped.zip").read("data"))
    assert data["clip_reward_q"] == [-50.0, 0.0]
    loaded = CHER.load(tmp_path / "clipped", env=gym.make(POINT))
    assert loaded.clip_reward_q == (-50.0, 0.0) and loaded._reward_q_clip_bounds() == (-50.0, 0.0)
    # and the targets are clipped: a sampled batch of targets never exceeds the bounds
    loaded.clip_reward_q = (-1.0, -0.5)
    loaded.learn(150)
    samples = loaded.replay_buffer.sample(64)
    targets = loaded._critic_targets(samples).targets[: loaded.critic.n_reward_critics]
    assert float(targets.max()) <= -0.5 and float(targets.min()) >= -1.0


# --- refused when it happens, naming it ----------------------------------------------------------
def test_nan_cost_is_refused_naming_info_cost():
    model = _model(gym.wrappers.TimeLimit(NaNCostEnv(), 50))
    with pytest.raises(ValueError, match=r"info\['cost'\] of env 0 is nan"):
        model.learn(60)


@pytest.mark.parametrize("steps", [-5, 2.5, True])
def test_learn_with_bad_total_timesteps_is_refused(steps):
    with pytest.raises(ValueError, match="total_timesteps must be an int >= 0"):
        _model().learn(steps)


def test_env_compute_cost_reading_infos_needs_copy_info_dict():
    """The dual arm's compute_cost reads info['base_deviation']: without copy_info_dict it failed deep in
    train() with a bare KeyError; now the construction says what to pass."""
    env = gym.make("SpaceRobotDualArm-v0")
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        _model(env, replay_buffer_kwargs=dict(use_env_compute_cost=True))
    model = _model(env, replay_buffer_kwargs=dict(use_env_compute_cost=True, copy_info_dict=True))
    assert model.replay_buffer.use_env_compute_cost
    env.close()


def test_vec_normalize_with_chers_normaliser_warns():
    venv = VecNormalize(make_vec_env(POINT, 1))
    with pytest.warns(UserWarning, match="VecNormalize.*normalize_observations=False"):
        _model(venv)
    # VecNormalize alone: its goal statistics are separate, which hindsight relabelling mixes up
    with pytest.warns(UserWarning, match="achieved_goal and desired_goal with separate running statistics"):
        _model(
            VecNormalize(make_vec_env(POINT, 1)),
            policy_kwargs=dict(net_arch=[16], normalize_observations=False),
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        _model(VecNormalize(make_vec_env(POINT, 1), norm_obs=False, norm_reward=False))
        _model(
            VecNormalize(make_vec_env(POINT, 1), norm_obs_keys=["observation"]),
            policy_kwargs=dict(net_arch=[16], normalize_observations=False),
        )


# --- evaluation cost -----------------------------------------------------------------------------
class EpisodeCostRecorder(gym.Wrapper):
    """Sums ``info["cost"]`` over each episode on its own, to check the callback's figures."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episode_costs: list[float] = []
        self._running = 0.0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._running += float(info["cost"])
        if terminated or truncated:
            self.episode_costs.append(self._running)
            self._running = 0.0
        return obs, reward, terminated, truncated, info


def test_eval_callback_logs_the_episodic_cost_of_evaluation_episodes(tmp_path):
    recorder = EpisodeCostRecorder(gym.make(POINT))
    eval_env = DummyVecEnv([lambda: recorder])
    callback = CostEvalCallback(
        eval_env, n_eval_episodes=3, eval_freq=100, log_path=str(tmp_path), warn=False
    )
    model = _model()
    model.set_logger(configure(None, []))
    dumped = []
    model.logger.dump = lambda step=0: dumped.append(dict(model.logger.name_to_value))
    model.learn(100, callback=callback)

    assert callback.evaluations_costs == [recorder.episode_costs[:3]]
    evaluation = next(values for values in dumped if "eval/mean_reward" in values)
    assert evaluation["eval/ep_cost_mean"] == pytest.approx(np.mean(recorder.episode_costs[:3]))
    assert evaluation["eval/ep_cost_std"] == pytest.approx(np.std(recorder.episode_costs[:3]))
    with np.load(tmp_path / "evaluations.npz") as saved:
        np.testing.assert_array_equal(saved["costs"], np.array(callback.evaluations_costs))
        assert "results" in saved  # SB3's own arrays are kept


def test_sb3_cher_train_evaluations_log_the_cost():
    from rl_zoo3 import exp_manager

    from sb3_cher.zoo import register_with_zoo

    register_with_zoo()
    assert exp_manager.EvalCallback is CostEvalCallback


# --- -optimize -----------------------------------------------------------------------------------
def test_optimize_runs_a_two_trial_study_with_chers_sampler(tmp_path, monkeypatch):
    from sb3_cher.cli import main

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    monkeypatch.chdir(tmp_path)

    class TrialTable:
        """rl_zoo3's report is study.trials_dataframe().to_csv(...), which needs pandas (not a
        dependency here): a stand-in that writes the trials' values."""

        def __init__(self, study):
            self.study = study

        def to_csv(self, path):
            with open(path, "w") as f:
                f.writelines(f"{trial.number},{trial.value}\n" for trial in self.study.trials)

    monkeypatch.setattr(optuna.study.Study, "trials_dataframe", lambda study, *a, **k: TrialTable(study))
    argv = [
        "train", "--algo", "cher", "--env", POINT, "-optimize", "--n-trials", "2", "--n-timesteps", "200",
        "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none",
        "--storage", storage, "--study-name", "cher-test", "-f", str(tmp_path / "logs"), "--seed", "0",
        "--n-jobs", "1", "--hyperparams", "learning_starts:100",
    ]  # fmt: skip
    main(argv)
    study = optuna.load_study(study_name="cher-test", storage=storage)
    assert len(study.trials) == 2
    # rl_zoo3 prunes a trial whose model raised a ValueError: both must have run to the end
    assert all(trial.state == optuna.trial.TrialState.COMPLETE for trial in study.trials)
    for trial in study.trials:
        assert {"penalty_coef", "action_l2", "lagrangian_learning_rate"} <= set(trial.params)
        assert np.isfinite(trial.value)


def _success_after_training(
    normalisation: str, seed: int, steps: int = 20_000, action_l2: float = 1.0
) -> float:
    """Plain HER with cher.yml's ConstrainedPointGoal-v0 settings and OpenAI HER's action penalty (the
    measurement the VecNormalize warning quotes); test success on 100 fixed episodes."""
    venv = make_vec_env(POINT, 1, seed=seed)
    if normalisation in ("stacked", "vecnormalize"):
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model = CHER(
            "MultiInputPolicy",
            venv,
            learning_starts=500,
            batch_size=256,
            train_freq=(1, "episode"),
            gradient_steps=10,
            cost_method="none",
            action_l2=action_l2,
            seed=seed,
            policy_kwargs=dict(net_arch=[64, 64], normalize_observations=normalisation != "vecnormalize"),
        )
        model.learn(steps)
    env, successes = gym.make(POINT), []
    for episode in range(100):
        obs, _ = env.reset(seed=10_000 + episode)
        done = False
        while not done:
            seen = venv.normalize_obs(obs) if isinstance(venv, VecNormalize) else obs
            obs, _, terminated, truncated, info = env.step(model.predict(seen, deterministic=True)[0])
            done = terminated or truncated
        successes.append(info["is_success"])
    return float(np.mean(successes))


@pytest.mark.expensive
@pytest.mark.parametrize("seed", [0, 1])
def test_vec_normalize_goals_break_hindsight_relabelling(seed):
    """The measurement docs/algorithms/cher.md quotes at OpenAI HER's action_l2=1.0: 100 % / 0 % / 0 % test
    success for both seeds (CHER's normaliser / both / VecNormalize alone); the six runs took 36 min on the
    shared 2-core CPU on 2026-12-15 (2 min on 2026-12-24)."""
    assert _success_after_training("own", seed) >= 0.9
    assert _success_after_training("stacked", seed) <= 0.1
    assert _success_after_training("vecnormalize", seed) <= 0.1
