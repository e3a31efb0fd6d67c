"""Evaluation of reach policies in the paper's Table 1 terms.

Table 1 reports, over test episodes, the final distance of each end-effector to its target (e1, e2 in
metres, mean ± std) and the episodic cost. Every evaluator here runs whole episodes with fresh seeds
(``seed + i`` for episode ``i``) and a deterministic policy. Anything with an SB3-style
``predict(obs, deterministic=True)`` works: a trained model or a model-based controller.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_cher.common.threads import torch_threads


class Predictor(Protocol):
    """What an evaluated policy must provide (the SB3 ``predict`` signature)."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ): ...


@dataclass
class EpisodeResult:
    """One test episode: final per-arm errors, episodic cost and success at the end."""

    seed: int
    e1: float
    e2: float
    cost: float
    success: bool
    collisions: int
    length: int


@dataclass
class EvaluationSummary:
    """Aggregate of :class:`EpisodeResult` rows (mean and standard deviation over episodes)."""

    env_id: str
    episodes: list[EpisodeResult] = field(default_factory=list)

    def _column(self, name: str) -> np.ndarray:
        return np.array([getattr(ep, name) for ep in self.episodes], dtype=float)

    def stats(self) -> dict[str, float]:
        """Return mean/std of e1, e2 and cost, and the success rate."""
        out: dict[str, float] = {"episodes": float(len(self.episodes))}
        for name in ("e1", "e2", "cost"):
            col = self._column(name)
            out[f"{name}_mean"], out[f"{name}_std"] = float(col.mean()), float(col.std())
        out["success_rate"] = float(self._column("success").mean())
        out["collision_episodes"] = float((self._column("collisions") > 0).mean())
        return out

    def table(self) -> str:
        """Return a Markdown table with the paper's Table 1 columns plus the success rate."""
        s = self.stats()
        return (
            "| env | episodes | e1 (m) | e2 (m) | cost | success |\n|---|---|---|---|---|---|\n"
            f"| {self.env_id} | {int(s['episodes'])} | {s['e1_mean']:.4f} ± {s['e1_std']:.4f} | "
            f"{s['e2_mean']:.4f} ± {s['e2_std']:.4f} | {s['cost_mean']:.3f} ± {s['cost_std']:.3f} | "
            f"{100 * s['success_rate']:.1f} % |"
        )

    def write_json(self, path: str) -> None:
        with open(path, "w") as f:
            json.dump(
                {
                    "env_id": self.env_id,
                    "stats": self.stats(),
                    "episodes": [asdict(e) for e in self.episodes],
                },
                f,
                indent=2,
            )

    def write_csv(self, path: str) -> None:
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(asdict(self.episodes[0])))
            writer.writeheader()
            writer.writerows(asdict(e) for e in self.episodes)


@dataclass(frozen=True)
class Transition:
    """One step of :func:`rollout`: the action taken and what ``env.step`` returned."""

    index: int  #: 0 for the first step after the reset
    action: np.ndarray
    obs: Any
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]


def rollout(
    policy: Predictor,
    env: gym.Env,
    seed: int,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    perturb: Callable[[np.ndarray], np.ndarray] | None = None,
    on_reset: Callable[[Any, dict[str, Any]], None] | None = None,
) -> Iterator[Transition]:
    """The one episode loop of the package (evaluation, Fig. 4, tracking): reset with ``seed`` (and
    ``options``), then step the deterministic policy until the episode ends or ``max_steps`` steps.

    :param perturb: maps the policy's action to the one applied (e.g. Fig. 4's action noise).
    :param on_reset: called with the reset's ``(obs, info)`` before the first step.
    :return: an iterator of :class:`Transition`, one per step.
    """
    obs, info = env.reset(seed=seed, options=options)
    if on_reset is not None:
        on_reset(obs, info)
    index = 0
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or index < max_steps):
        action, _ = policy.predict(obs, deterministic=True)
        if perturb is not None:
            action = perturb(action)
        obs, reward, terminated, truncated, info = env.step(action)
        yield Transition(index, action, obs, float(reward), bool(terminated), bool(truncated), info)
        index += 1


def run_episode(policy: Predictor, env: gym.Env, seed: int) -> EpisodeResult:
    """Run one deterministic episode and return its final errors and episodic cost."""
    total_cost, collisions, length = 0.0, 0, 0
    obs, info = None, {}
    for step in rollout(policy, env, seed):
        obs, info = step.obs, step.info
        total_cost += float(info.get("cost", 0.0))
        collisions += int(bool(info.get("collision", False)))
        length += 1
    # Envs that do not report per-arm errors (single-goal envs) get the goal distance as e1.
    goal_distance = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
    return EpisodeResult(
        seed=seed,
        e1=float(info.get("e1", goal_distance)),
        e2=float(info.get("e2", np.nan)),
        cost=total_cost,
        success=bool(info["is_success"]),
        collisions=collisions,
        length=length,
    )


def evaluate(
    policy: Predictor,
    env_id: str,
    n_episodes: int = 100,
    seed: int = 10_000,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    num_threads: int | None = 1,
) -> EvaluationSummary:
    """Evaluate ``policy`` on ``n_episodes`` fresh episodes of ``env_id``.

    :param policy: anything with ``predict(obs, deterministic=True)``.
    :param env_id: a registered env ID.
    :param n_episodes: number of test episodes.
    :param seed: seed of the first episode; episode ``i`` uses ``seed + i`` (keep it away from the
        training seeds).
    :param env_kwargs: constructor options of the env (e.g. ``{"random_start": True}``).
    :param progress: show a progress bar.
    :param num_threads: torch CPU threads while the episodes run (restored afterwards); ``None`` keeps
        the current setting. One observation at a time is a matrix-vector product per layer: more
        threads only add synchronisation, and on a busy machine they wait for each other (measured in
        ``docs/guides/training.md``: one thread 4.6-7.7x the ``predict`` rate of two on a loaded
        2-core machine).
    """
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(
            f"policy must have a predict(obs, deterministic=True) method, got {type(policy).__name__}"
        )
    if env_id not in gym.registry:
        raise ValueError(f"unknown env ID {env_id!r}; is the package that registers it imported?")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if num_threads is not None and (not isinstance(num_threads, int) or num_threads < 1):
        raise ValueError(f"num_threads must be None or an integer >= 1, got {num_threads!r}")
    env = gym.make(env_id, **(env_kwargs or {}))
    summary = EvaluationSummary(env_id=env_id)
    with torch_threads(num_threads):
        try:
            for i in tqdm(range(n_episodes), desc=f"eval {env_id}", disable=not progress):
                summary.episodes.append(run_episode(policy, env, seed + i))
        finally:
            env.close()
    return summary
