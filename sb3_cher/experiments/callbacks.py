"""Training callbacks of the experiments: learning curves measured on fixed test episodes."""

from __future__ import annotations

import csv
import os
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from sb3_cher.evaluation import run_episode

#: Columns of ``test_curve.csv``.
CURVE_COLUMNS = (
    "timesteps",
    "train_episodes",
    "e1_mean",
    "e1_std",
    "e2_mean",
    "e2_std",
    "cost_mean",
    "cost_std",
    "success_rate",
)


class NormalizedPredictor:
    """A model's deterministic ``predict`` on raw observations, through its ``VecNormalize`` if any.

    SB3's ``model.predict`` expects the observations its networks were trained on: with a
    ``VecNormalize`` training env (``normalize:`` in a zoo config) those are normalised, so a raw
    env observation must first go through the same running statistics.

    :param model: a trained SB3 model.
    :param vec_normalize: the ``VecNormalize`` of its training (or ``None``).
    """

    def __init__(self, model: Any, vec_normalize: Any = None) -> None:
        self.model = model
        self.vec_normalize = vec_normalize

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ):
        if self.vec_normalize is not None:
            observation = self.vec_normalize.normalize_obs(observation)
        return self.model.predict(observation, state, episode_start, deterministic)


class TestCurveCallback(BaseCallback):
    """Every ``eval_freq`` env steps, run the same deterministic test episodes and log e1, e2 and cost.

    The paper's Fig. 3 plots the final position errors and the episodic cost of test episodes
    against training episodes; rl-zoo's ``EvalCallback`` keeps returns and successes only, and a
    ``Monitor`` keeps the last step's cost, not the episode's. This callback appends one row of
    :data:`CURVE_COLUMNS` to a CSV file per evaluation (and one at the end of training), always on
    episodes ``seed, seed + 1, ...``, so every algorithm and seed is measured on the same episodes.

    :param path: the CSV file to append to.
    :param env_id: env ID of the test episodes.
    :param eval_freq: env steps between evaluations (counted over all training envs).
    :param n_episodes: test episodes per evaluation.
    :param seed: seed of the first test episode.
    :param env_kwargs: options of the test env.
    :param verbose: 1 prints each evaluation.
    """

    def __init__(
        self,
        path: str,
        env_id: str,
        eval_freq: int = 10_000,
        n_episodes: int = 10,
        seed: int = 10_000,
        env_kwargs: dict[str, Any] | None = None,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        if eval_freq < 1 or n_episodes < 1:
            raise ValueError(f"eval_freq and n_episodes must be >= 1, got {eval_freq!r}, {n_episodes!r}")
        self.path, self.env_id = str(path), env_id
        self.eval_freq, self.n_episodes, self.seed = int(eval_freq), int(n_episodes), int(seed)
        self.env_kwargs = dict(env_kwargs or {})
        self._env: gym.Env | None = None
        self._next_eval = 0
        self._last_eval = -1
        self._train_episodes = 0

    def _on_training_start(self) -> None:
        self._env = gym.make(self.env_id, **self.env_kwargs)
        self._next_eval = self.num_timesteps  # the untrained policy is the first point of the curve
        if os.path.exists(self.path):
            os.remove(self.path)  # a rerun of a failed run starts its curve afresh

    def _on_step(self) -> bool:
        self._train_episodes += int(np.sum(self.locals.get("dones", 0)))
        if self.num_timesteps >= self._next_eval:
            self._evaluate()
            self._next_eval = self.num_timesteps + self.eval_freq
        return True

    def _on_training_end(self) -> None:
        if self._last_eval != self.num_timesteps:
            self._evaluate()
        if self._env is not None:
            self._env.close()

    def _evaluate(self) -> None:
        assert self._env is not None
        policy = NormalizedPredictor(self.model, self.model.get_vec_normalize_env())
        episodes = [run_episode(policy, self._env, self.seed + i) for i in range(self.n_episodes)]
        e1 = np.array([ep.e1 for ep in episodes])
        e2 = np.array([ep.e2 for ep in episodes])
        cost = np.array([ep.cost for ep in episodes])
        row = {
            "timesteps": self.num_timesteps,
            "train_episodes": self._train_episodes,
            "e1_mean": e1.mean(),
            "e1_std": e1.std(),
            "e2_mean": e2.mean(),
            "e2_std": e2.std(),
            "cost_mean": cost.mean(),
            "cost_std": cost.std(),
            "success_rate": np.mean([ep.success for ep in episodes]),
        }
        new_file = not os.path.exists(self.path)
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
            if new_file:
                writer.writeheader()
            writer.writerow(row)
        self._last_eval = self.num_timesteps
        if self.verbose:
            print(
                f"[test curve] step {self.num_timesteps}: e1 {row['e1_mean']:.4f} m, "
                f"e2 {row['e2_mean']:.4f} m, "
                f"cost {row['cost_mean']:.3f}, success {row['success_rate']:.2f}"
            )


class CostEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that also logs the episodic cost of its evaluation episodes.

    ``EvalCallback`` records ``eval/mean_reward`` and ``eval/success_rate`` only; this adds
    ``eval/ep_cost_mean`` and ``eval/ep_cost_std`` (the sum of ``info["cost"]`` over each evaluation
    episode), and saves the costs as ``costs`` in ``evaluations.npz`` next to SB3's arrays. An env
    that reports no cost logs none. Arguments are ``EvalCallback``'s.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._episode_costs: list[float] = []
        self._running_costs: dict[int, float] = {}
        self.evaluations_costs: list[list[float]] = []

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._episode_costs, self._running_costs = [], {}
        continue_training = super()._on_step()
        if evaluating and self._episode_costs:
            self.evaluations_costs.append(list(self._episode_costs))
            if self.log_path is not None:
                # SB3 has just written the file: add the costs to it
                # (SB3's log_path has no suffix; np.savez appends ".npz")
                with np.load(self.log_path + ".npz") as saved:
                    arrays = dict(saved)
                np.savez(self.log_path, **arrays, costs=np.array(self.evaluations_costs, dtype=np.float64))
        return continue_training

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info, env_index = locals_["info"], locals_["i"]
        cost = info.get("cost")
        if cost is not None:
            self._running_costs[env_index] = self._running_costs.get(env_index, 0.0) + float(cost)
        if locals_["done"] and env_index in self._running_costs:
            self._episode_costs.append(self._running_costs.pop(env_index))
            # recorded before EvalCallback dumps the logger: the last value covers every episode
            self.logger.record("eval/ep_cost_mean", float(np.mean(self._episode_costs)))
            self.logger.record("eval/ep_cost_std", float(np.std(self._episode_costs)))


def read_curve(path: str) -> dict[str, np.ndarray]:
    """Read a ``test_curve.csv`` into columns (empty arrays when the file has no rows)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {key: np.array([float(r[key]) for r in rows]) for key in CURVE_COLUMNS}
