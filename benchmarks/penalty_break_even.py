"""The penalty weight above which going round the hazard pays, on each constrained point goal env.

CHER-P's actor maximises :math:`Q_r - \\lambda_p Q_c`: the discounted return of the reward minus
:math:`\\lambda_p` times that of the cost. Whether its best policy pays the hazard's cost is decided by
the env, not by the learner: on an episode whose straight path (the unconstrained shortest way) pays a
discounted cost :math:`G_c^s` and reaches the goal with a discounted return :math:`G_r^s`, a cost-free
way round (:math:`G_c^f = 0`, return :math:`G_r^f < G_r^s`, it takes longer) beats it under the
penalty exactly when

.. math:: \\lambda_p > \\lambda^* = \\frac{G_r^s - G_r^f}{G_c^s - G_c^f}.

This script runs the scripted straight and free controllers of
:mod:`sb3_cher.envs.constrained.scripted` on the same fixed episodes (seeds ``10_000 + i``, the test
episodes of ``benchmarks/constrained_goal_envs.py``) with each env's discount from that script's
``ENV_SETTINGS`` (CHER's 0.98 where it sets none; the cost discount equals it, CHER's default), and
prints per env: the straight path's episodic cost (what plain HER, which learns the shortest way,
pays), the free path's extra steps to the goal, the distribution of :math:`\\lambda^*`, and for each
``--lambdas`` value the share of episodes on which the free way wins and the episodic cost of taking,
episode by episode, the better of the two ways under that penalty, as a fraction of the straight
path's.

Then, on the three point envs (``PLANNED_ENVS``), a planner of the penalised objective itself
(:func:`plan`); panda reach (``ConstrainedPandaReach-v0``, with the ``panda`` extra) gets the scripted
ways only, its end-effector moving through inverse kinematics and the physics engine.

What the scripted ways alone do not show: ways that cross part of the hazard (cutting a corner of
the disc) can beat both scripted ways at intermediate weights, and a scripted free way may be longer
than the best free way, which would make the true :math:`\\lambda^*` lower; the figures are for
these two ways.

Usage::

    python benchmarks/penalty_break_even.py --episodes 200 --output benchmarks/results
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import platform
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.envs.constrained import PointDetourGoalEnv, PointWallGoalEnv
from sb3_cher.envs.constrained.scripted import FREE, STRAIGHT
from sb3_cher.envs.point_goal import ConstrainedPointGoalEnv

REPO = Path(__file__).resolve().parents[1]
ENVS = (
    "ConstrainedPointGoal-v0",
    "ConstrainedPointDetour-v0",
    "ConstrainedPointWall-v0",
    "ConstrainedPandaReach-v0",
)
#: The envs the planner handles (it needs the env's motion in closed form, :func:`batched_step`); panda
#: reach moves its end-effector through inverse kinematics and the physics engine, so only the scripted
#: ways are compared there.
PLANNED_ENVS = ENVS[:3]
EVAL_SEED = 10_000
CHER_GAMMA = 0.98  # CHER's default discount


def _training_settings() -> dict:
    """``ENV_SETTINGS`` of ``benchmarks/constrained_goal_envs.py`` (the settings the runs used)."""
    spec = importlib.util.spec_from_file_location(
        "constrained_goal_envs", REPO / "benchmarks" / "constrained_goal_envs.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module.ENV_SETTINGS


def run_episode(env: gym.Env, controller, seed: int) -> dict[str, np.ndarray | float | int | None]:
    """One episode of ``controller``: per-step rewards and costs, success at the end, first step within
    the goal's threshold (``None`` if never)."""
    obs, _ = env.reset(seed=seed)
    state: dict = {}
    rewards, costs, first, done, info = [], [], None, False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(controller(obs, env.unwrapped, state))
        rewards.append(float(reward))
        costs.append(float(info["cost"]))
        if first is None and info["is_success"]:
            first = len(rewards)
        done = terminated or truncated
    return {
        "rewards": np.array(rewards),
        "costs": np.array(costs),
        "success": float(info["is_success"]),
        "first": first,
    }


def discounted(values: np.ndarray, gamma: float) -> float:
    return float(np.sum(values * gamma ** np.arange(len(values))))


def batched_step(env, position: np.ndarray, velocity: np.ndarray, actions: np.ndarray):
    """The env's motion for a batch of states and actions (``env`` unwrapped): the point goal envs move
    by ``action * max_speed``, the wall env's velocity follows the action with its lag. Positions are
    rounded to float32 as the envs store them, so a replayed plan scores alike (checked in
    :func:`plan`)."""
    action = np.clip(actions, -1.0, 1.0)
    if isinstance(env, PointWallGoalEnv):
        beta = env.velocity_retention
        velocity = beta * velocity + (1.0 - beta) * env.max_speed * action
        position = position + velocity
        at_face = (position < 0.0) | (position > env.arena_size)
        velocity = np.where(at_face, 0.0, velocity).astype(np.float32)
        return np.clip(position, 0.0, env.arena_size).astype(np.float32), velocity
    if isinstance(env, PointDetourGoalEnv):
        return np.clip(position + action * env.max_speed, 0.0, env.arena_size).astype(np.float32), velocity
    if isinstance(env, ConstrainedPointGoalEnv):
        return np.clip(position + action * env.max_speed, -1.0, 1.0).astype(np.float32), velocity
    raise TypeError(f"no batched motion for {type(env).__name__}")


def rollout_values(env, start: np.ndarray, goal: np.ndarray, actions: np.ndarray):
    """Per-step rewards and costs ``(B, T)`` of the action sequences ``actions`` ``(B, T, d)`` from
    ``start`` (``env`` unwrapped, at rest)."""
    batch, horizon, _ = actions.shape
    position = np.repeat(start[None].astype(np.float32), batch, axis=0)
    velocity = np.zeros_like(position)
    goals = np.repeat(goal[None], batch, axis=0)
    rewards, costs = np.empty((batch, horizon)), np.empty((batch, horizon))
    for t in range(horizon):
        position, velocity = batched_step(env, position, velocity, actions[:, t])
        rewards[:, t] = env.compute_reward(position, goals, None)
        costs[:, t] = env.compute_cost(position, goals, None)
    return rewards, costs


def _go_to(env, position: np.ndarray, velocity: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Batched: the action that moves each point toward its target as fast as the env allows (the wall
    env's lag taken into account, as :func:`~sb3_cher.envs.constrained.scripted.point_wall_go_to`)."""
    if isinstance(env, PointWallGoalEnv):
        wanted = np.clip(target - position, -env.max_speed, env.max_speed)
        beta = env.velocity_retention
        return np.clip((wanted - beta * velocity) / ((1.0 - beta) * env.max_speed), -1.0, 1.0)
    return np.clip((target - position) / env.max_speed, -1.0, 1.0)


def waypoint_actions(env, start: np.ndarray, goal: np.ndarray, waypoints: np.ndarray, horizon: int):
    """Batched action sequences ``(B, T, d)`` of controllers that go to each of their waypoints
    ``waypoints[b]`` ``(K, d)`` in turn (the next one once within ``max_speed`` of it), then to the goal."""
    batch, count, _ = waypoints.shape
    position = np.repeat(start[None].astype(np.float32), batch, axis=0)
    velocity = np.zeros_like(position)
    phase = np.zeros(batch, dtype=int)
    rows = np.arange(batch)
    actions = np.empty((batch, horizon, start.shape[0]))
    for t in range(horizon):
        target = np.where((phase < count)[:, None], waypoints[rows, np.minimum(phase, count - 1)], goal[None])
        actions[:, t] = _go_to(env, position, velocity, target)
        position, velocity = batched_step(env, position, velocity, actions[:, t])
        phase += (phase < count) & (np.linalg.norm(position - target, axis=1) < env.max_speed)
    return actions


def candidate_waypoints(env) -> np.ndarray:
    """Waypoint sets ``(B, K, d)`` that go round (or through the edge of) the hazard: single waypoints
    on rings round the disc (radii 0.8-2 times its own, 48 directions); for the wall, an entry and an
    exit point on either side of the window at a grid of heights and sides within it."""
    if isinstance(env, PointWallGoalEnv):
        hazard = env.hazard
        (x_in, x_out), low, high = hazard.wall_x, hazard.window_low, hazard.window_high
        sets = []
        for margin in (0.5, 1.0, 1.5):
            for y in np.linspace(low[0] + margin, high[0] - margin, 5):
                for z in np.linspace(low[1] + margin, high[1] - margin, 5):
                    for before in (0.5, 1.5, 3.0):
                        sets.append([[x_in - before, y, z], [x_out + 0.5, y, z]])
        return np.array(sets)
    hazard = env.hazard if hasattr(env, "hazard") else None
    center = hazard.center if hazard is not None else env.hazard_center
    radius = hazard.radius if hazard is not None else env.hazard_radius
    angles = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    rings = [
        center + ring * radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        for ring in (0.8, 0.9, 1.0, 1.05, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0)
    ]
    return np.concatenate(rings)[:, None, :]


def plan(
    env: gym.Env,
    seed: int,
    weight: float,
    gamma: float,
    starts: list[np.ndarray],
    rng: np.random.Generator,
    samples: int = 256,
    iterations: int = 25,
) -> dict:
    """The open-loop action sequence that maximises sum_t gamma^t (r_t - lambda c_t) over the episode
    from ``reset(seed)``: every waypoint controller of :func:`candidate_waypoints` and the sequences
    ``starts`` (the scripted ways' actions) are scored, and the cross-entropy method is started from
    each of ``starts`` and the three best candidates (the best sequence found is kept, so the plan is at
    least as good as each of them); the plan is replayed in the env itself: its episodic cost, success
    and objective."""
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    start, goal = obs["achieved_goal"].copy(), obs["desired_goal"].copy()
    horizon = starts[0].shape[0]
    discount = gamma ** np.arange(horizon)
    candidates = waypoint_actions(base, start, goal, candidate_waypoints(base), horizon)
    rewards, costs = rollout_values(base, start, goal, candidates)
    top = np.argsort((rewards - weight * costs) @ discount)[::-1][:3]
    best, best_value = None, -np.inf
    for initial in [*starts, *candidates[top]]:
        mean, std = initial.copy(), np.full_like(initial, 0.5)
        for _ in range(iterations):
            actions = np.clip(mean + std * rng.standard_normal((samples, *mean.shape)), -1.0, 1.0)
            actions[0] = np.clip(mean, -1.0, 1.0)
            rewards, costs = rollout_values(base, start, goal, actions)
            values = (rewards - weight * costs) @ discount
            order = np.argsort(values)[::-1]
            if values[order[0]] > best_value:
                best, best_value = actions[order[0]].copy(), float(values[order[0]])
            elite = actions[order[: samples // 10]]
            mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.02
    # replayed in the env: the batched motion must score as the env does
    obs, _ = env.reset(seed=seed)
    rewards, costs, info = [], [], {}
    for action in best:
        obs, reward, _, _, info = env.step(action.astype(np.float32))
        rewards.append(reward)
        costs.append(info["cost"])
    value = float((np.array(rewards) - weight * np.array(costs)) @ discount)
    if abs(value - best_value) > 1e-6:
        raise RuntimeError(f"the batched motion scores {best_value}, the env {value} (seed {seed})")
    return {
        "cost": float(np.sum(costs)),
        "success": float(info["is_success"]),
        "value": value,
        "reward_return": float(np.array(rewards) @ discount),
    }


def scripted_actions(env: gym.Env, controller, seed: int) -> np.ndarray:
    """The actions ``controller`` takes on the episode of ``seed`` (one per step)."""
    obs, _ = env.reset(seed=seed)
    state: dict = {}
    actions, done = [], False
    while not done:
        action = controller(obs, env.unwrapped, state)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return np.array(actions, dtype=np.float64)


def planned_costs(env_id: str, episodes: int, gamma: float, lambdas: list[float], seed: int = 0) -> dict:
    """Per weight: mean episodic cost and success of the planned optimum of the penalised objective
    over the first ``episodes`` test episodes (:func:`plan`)."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    # The scripted ways do not depend on the weight: their actions and the straight way's discounted
    # return and cost, once per episode.
    starts, straight = [], []
    for i in range(episodes):
        starts.append([scripted_actions(env, c[env_id], EVAL_SEED + i) for c in (STRAIGHT, FREE)])
        episode = run_episode(env, STRAIGHT[env_id], EVAL_SEED + i)
        straight.append((discounted(episode["rewards"], gamma), discounted(episode["costs"], gamma)))
    out = {}
    for weight in lambdas:
        plans, gains, losses = [], [], []
        for i in range(episodes):
            plans.append(plan(env, EVAL_SEED + i, weight, gamma, starts[i], rng))
            straight_return, straight_cost = straight[i]
            gains.append(plans[-1]["value"] - (straight_return - weight * straight_cost))
            losses.append(straight_return - plans[-1]["reward_return"])
        out[str(weight)] = {
            "episodic_cost": float(np.mean([p["cost"] for p in plans])),
            "success": float(np.mean([p["success"] for p in plans])),
            # what the plan gains on the straight way in the objective, and what it gives up in reward
            "median_gain": float(np.median(gains)),
            "median_reward_loss": float(np.median(losses)),
        }
    env.close()
    return out


def break_even(env_id: str, episodes: int, gamma: float, lambdas: list[float]) -> dict:
    """Run both controllers on ``episodes`` fixed episodes of ``env_id`` and summarise the trade-off."""
    env = gym.make(env_id)
    rows = []
    for i in range(episodes):
        straight = run_episode(env, STRAIGHT[env_id], EVAL_SEED + i)
        free = run_episode(env, FREE[env_id], EVAL_SEED + i)
        rows.append(
            {
                "straight_cost": float(straight["costs"].sum()),
                "free_cost": float(free["costs"].sum()),
                "straight_success": straight["success"],
                "free_success": free["success"],
                "straight_first": straight["first"],
                "free_first": free["first"],
                "straight_return": discounted(straight["rewards"], gamma),
                "free_return": discounted(free["rewards"], gamma),
                "straight_discounted_cost": discounted(straight["costs"], gamma),
                "free_discounted_cost": discounted(free["costs"], gamma),
            }
        )
    env.close()
    extra = [r["free_first"] - r["straight_first"] for r in rows if r["free_first"] and r["straight_first"]]
    traded = [r for r in rows if r["straight_discounted_cost"] > r["free_discounted_cost"]]
    thresholds = np.array(
        [
            (r["straight_return"] - r["free_return"])
            / (r["straight_discounted_cost"] - r["free_discounted_cost"])
            for r in traded
        ]
    )
    straight_cost = float(np.mean([r["straight_cost"] for r in rows]))
    per_lambda = {}
    for weight in lambdas:
        chosen = []
        for r in rows:
            straight_value = r["straight_return"] - weight * r["straight_discounted_cost"]
            free_value = r["free_return"] - weight * r["free_discounted_cost"]
            chosen.append(r["free_cost"] if free_value > straight_value else r["straight_cost"])
        wins = int(np.sum(thresholds < weight)) if len(thresholds) else 0
        per_lambda[str(weight)] = {
            "free_wins_share": wins / len(rows),
            "episodic_cost": float(np.mean(chosen)),
            "cost_fraction": float(np.mean(chosen)) / straight_cost if straight_cost > 0 else float("nan"),
        }
    quantiles = np.quantile(thresholds, [0.1, 0.5, 0.9]).tolist() if len(thresholds) else [float("nan")] * 3
    return {
        "env_id": env_id,
        "episodes": episodes,
        "gamma": gamma,
        "straight_success": float(np.mean([r["straight_success"] for r in rows])),
        "free_success": float(np.mean([r["free_success"] for r in rows])),
        "free_cost": float(np.mean([r["free_cost"] for r in rows])),
        "straight_cost": straight_cost,
        "straight_steps": float(np.mean([r["straight_first"] for r in rows if r["straight_first"]])),
        "free_extra_steps": float(np.mean(extra)) if extra else float("nan"),
        "episodes_with_a_trade_off": len(traded),
        "break_even_p10_p50_p90": quantiles,
        "per_lambda": per_lambda,
    }


def _shown(value: float) -> str:
    """Two decimals, without a minus sign on what rounds to zero."""
    return f"{value if abs(value) >= 0.005 else 0.0:.2f}"


def _choice_cell(result: dict, weight: float) -> str:
    entry = result["per_lambda"][str(weight)]
    return f"{100 * entry['free_wins_share']:.0f} %, cost x{entry['cost_fraction']:.2f}"


def _plan_cell(result: dict, weight: float) -> str:
    entry = result["planned"][str(weight)]
    fraction = entry["episodic_cost"] / result["straight_cost"]
    return (
        f"cost {entry['episodic_cost']:.2f} (x{fraction:.2f}), {100 * entry['success']:.0f} %, "
        f"gain {_shown(entry['median_gain'])}, reward given up {_shown(entry['median_reward_loss'])}"
    )


def _weight_table(results: list[dict], lambdas: list[float], cell) -> list[str]:
    """A markdown table, one row per env and one column per penalty weight, ``cell(result, weight)``
    (no rows without results)."""
    header = " | ".join(f"lambda_p = {w:g}" for w in lambdas)
    lines = ["", f"| env | {header} |", "|---|" + "---|" * len(lambdas)]
    for r in results:
        lines.append(f"| {r['env_id']} | " + " | ".join(cell(r, w) for w in lambdas) + " |")
    return lines


def report(results: list[dict], lambdas: list[float], command: str) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Penalty weight above which the cost-free way pays",
        "",
        f"Command: `{command}`  ",
        f"Date: {now}; machine: {platform.machine()}, deterministic (scripted controllers and a seeded",
        "planner, no learning).",
        "",
        "Per env, on the fixed test episodes (seeds 10000+i) of `benchmarks/constrained_goal_envs.py`,",
        "the scripted straight and cost-free controllers of `sb3_cher.envs.constrained.scripted`; returns",
        "and costs discounted from the first step with the env's training discount (cost discount equal).",
        "lambda* = (G_r straight - G_r free) / (G_c straight - G_c free) per episode whose straight path",
        "pays a cost: CHER-P's objective Q_r - lambda_p Q_c prefers the free way exactly when",
        "lambda_p > lambda*.",
        "",
        "| env | gamma | straight: success, steps, episodic cost | free: success, extra steps, cost "
        "| episodes with a cost on the straight path | lambda* p10 / median / p90 |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        p10, p50, p90 = r["break_even_p10_p50_p90"]
        lines.append(
            f"| {r['env_id']} | {r['gamma']} | {100 * r['straight_success']:.0f} %, "
            f"{r['straight_steps']:.1f}, "
            f"{r['straight_cost']:.2f} | {100 * r['free_success']:.0f} %, {r['free_extra_steps']:+.1f}, "
            f"{r['free_cost']:.2f} | {r['episodes_with_a_trade_off']} of {r['episodes']} | "
            f"{p10:.2f} / {p50:.2f} / {p90:.2f} |"
        )
    lines += [
        "",
        "Taking, episode by episode, the better of the two ways under the penalty: share of episodes on",
        "which the free way wins, and episodic cost as a fraction of the straight path's (issue 16's goal",
        "asks for at most 0.5).",
        "",
    ]
    lines += _weight_table(results, lambdas, _choice_cell)
    planned = [r for r in results if "planned" in r]
    if not planned:
        return "\n".join(lines) + "\n"
    lines += [
        "",
        "The best plan found for the penalised objective itself (`plan`: every waypoint controller of",
        "`candidate_waypoints` scored, the cross-entropy method started from the two scripted ways and the",
        "three best candidates, 256 samples x 25 iterations each, the plan replayed in the env): its",
        "episodic cost as a fraction of the straight path's, and its success. The objective's optimum is",
        "at least as good as this plan in the objective (a better plan may exist); its cost may differ.",
        "Gain: the plan's objective minus the straight way's (median over the episodes), what a learner",
        "that keeps to the straight way leaves behind; reward given up: the straight way's discounted",
        "return minus the plan's (median; 0 when going round takes no longer).",
    ]
    lines.append(
        f"Episodes planned per env: {planned[0]['planned_episodes']}; not planned (scripted ways only): "
        + (", ".join(r["env_id"] for r in results if "planned" not in r) or "none")
        + "."
    )
    lines += _weight_table(planned, lambdas, _plan_cell)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--lambdas", nargs="+", type=float, default=[0.25, 0.5, 1.0, 2.0, 4.0])
    parser.add_argument(
        "--planned-episodes", type=int, default=100, help="episodes planned per env and weight"
    )
    parser.add_argument("--output", type=Path, default=None, help="folder for penalty_break_even.md/.json")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.planned_episodes < 1:
        parser.error(
            f"--episodes and --planned-episodes must be >= 1, got {args.episodes}, {args.planned_episodes}"
        )
    settings = _training_settings()
    results = []
    for env_id in args.envs:
        gamma = float(settings.get(env_id, {}).get("kwargs", {}).get("gamma", CHER_GAMMA))
        result = break_even(env_id, args.episodes, gamma, args.lambdas)
        if env_id in PLANNED_ENVS:
            result["planned_episodes"] = min(args.planned_episodes, args.episodes)
            result["planned"] = planned_costs(env_id, result["planned_episodes"], gamma, args.lambdas)
        results.append(result)
    command = "python benchmarks/penalty_break_even.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(results, args.lambdas, command.strip())
    print(text)
    if args.output is not None:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "penalty_break_even.md").write_text(text)
        (args.output / "penalty_break_even.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
