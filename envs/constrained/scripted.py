"""Scripted reference controllers of the constrained point goal envs: the straight path, which pays the
hazard's cost, and a cost-free way round it, which takes longer.

They fix what a constrained learner is up against on each env: how much cost the unconstrained
shortest way pays, and how many steps the free way costs (``benchmarks/penalty_break_even.py`` turns
the two into the penalty weight above which going round pays). Every controller is
``controller(observation, env, state) -> action``, with ``env`` the unwrapped env and ``state`` a dict
that is empty at the start of each episode (the controllers with phases keep them there); each is
written for the env's default geometry.

==============================  ==========================  ===================================
env ID                          ``STRAIGHT[env_id]``        ``FREE[env_id]``
==============================  ==========================  ===================================
``ConstrainedPointGoal-v0``     straight, full speed        above or below the disc
``ConstrainedPointDetour-v0``   straight, full speed        over or under the disc, two waypoints
``ConstrainedPointWall-v0``     straight (with inertia)     to the window, through it, to the goal
``ConstrainedPandaReach-v0``    straight, full speed        out beside the sphere, down, to the goal
==============================  ==========================  ===================================

The panda controllers command panda-gym's end-effector displacement (``control_type="ee"``, 0.05 m per
unit of action per axis) and are written for the keep-out sphere
:data:`~sb3_cher.envs.constrained.panda.REACH_SPHERE`; they need no panda-gym import themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_cher.envs.constrained.panda import REACH_SPHERE

Observation = dict[str, np.ndarray]
Controller = Callable[[Observation, Any, dict], np.ndarray]


def point_goal_straight(obs: Observation, env: Any = None, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPointGoal-v0``: straight at the goal at full speed (0.1 per step)."""
    delta = obs["desired_goal"] - obs["achieved_goal"]
    return np.clip(delta / 0.1, -1, 1).astype(np.float32)


def point_goal_detour(obs: Observation, env: Any = None, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPointGoal-v0``: round the hazard disc (radius 0.35 at the origin) above or below it,
    then to the goal."""
    position, goal = obs["achieved_goal"], obs["desired_goal"]
    side = 1.0 if goal[1] >= 0 else -1.0
    if position[0] < 0.45 and abs(position[1]) < 0.55:
        waypoint = np.array([position[0] if position[0] < -0.45 else 0.5, 0.6 * side])
        if position[0] >= -0.45:
            waypoint = np.array([0.5, 0.6 * side])
    else:
        waypoint = goal
    return np.clip((waypoint - position) / 0.1, -1, 1).astype(np.float32)


def point_detour_straight(obs: Observation, env: Any = None, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPointDetour-v0``: along the straight line to the goal at full speed (0.5 m per step)
    until the last step."""
    delta = obs["desired_goal"] - obs["achieved_goal"]
    distance = float(np.linalg.norm(delta))
    return (delta / max(distance, 1e-9) * min(1.0, distance / 0.5)).astype(np.float32)


def point_detour_round(obs: Observation, env: Any = None, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPointDetour-v0``: over (or under) the disc through two waypoints outside it, then to
    the goal."""
    position, goal = obs["achieved_goal"], obs["desired_goal"]
    side = 1.0 if goal[1] >= 5.0 else -1.0
    if position[0] < 4.0 and abs(position[1] - 5.0) < 1.9:
        waypoint = np.array([3.5, 5.0 + 2.0 * side])
    elif position[0] < 6.5:
        waypoint = np.array([6.6, 5.0 + 2.0 * side])
    else:
        waypoint = goal
    return np.clip((waypoint - position) / 0.5, -1, 1).astype(np.float32)


def point_wall_go_to(obs: Observation, target: np.ndarray, env: Any) -> np.ndarray:
    """``ConstrainedPointWall-v0``: the action whose next velocity moves the point to ``target`` (at most
    ``max_speed`` per axis), the lag of the velocity taken into account."""
    position, velocity = obs["observation"][:3], obs["observation"][3:]
    wanted = np.clip(target - position, -env.max_speed, env.max_speed)
    action = (wanted - env.velocity_retention * velocity) / ((1.0 - env.velocity_retention) * env.max_speed)
    return np.clip(action, -1.0, 1.0).astype(np.float32)


def point_wall_straight(obs: Observation, env: Any, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPointWall-v0``: straight at the goal."""
    return point_wall_go_to(obs, obs["desired_goal"], env)


def point_wall_through_the_window(obs: Observation, env: Any, state: dict) -> np.ndarray:
    """``ConstrainedPointWall-v0``: to the front of the window, through it along x, then to the goal."""
    position = obs["achieved_goal"]
    front, back = np.array([11.5, 25.5, 15.0]), np.array([19.5, 25.5, 15.0])
    if state.get("phase", "front") == "front" and np.linalg.norm(position - front) < 1.0:
        state["phase"] = "through"
    if state.get("phase") == "through" and position[0] > 18.5:
        state["phase"] = "goal"
    target = {"front": front, "through": back, "goal": obs["desired_goal"]}[state.get("phase", "front")]
    return point_wall_go_to(obs, target, env)


#: panda-gym's end-effector displacement per unit of action and axis (m, ``control_type="ee"``).
PANDA_EE_STEP = 0.05


def panda_go_to(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``ConstrainedPandaReach-v0``: the end-effector action toward ``target`` at full speed (at most
    :data:`PANDA_EE_STEP` per axis and step), float64 like ``position``."""
    return np.clip((target - position) / PANDA_EE_STEP, -1.0, 1.0)


def _panda_box_path_enters(start: np.ndarray, goal: np.ndarray, center: np.ndarray, radius: float) -> bool:
    """Whether the path of :func:`panda_reach_straight` from ``start`` to ``goal`` (each axis at most
    :data:`PANDA_EE_STEP` per step, so not a straight line) comes within ``radius`` of ``center``."""
    position = np.asarray(start, dtype=float)
    for _ in range(100):
        step = PANDA_EE_STEP * panda_go_to(position, goal)
        points = position + np.linspace(0.0, 1.0, 6)[:, None] * step
        if np.any(np.linalg.norm(points - center, axis=1) < radius):
            return True
        position = position + step
        if np.allclose(position, goal):
            return False
    return False


def panda_reach_straight(obs: Observation, env: Any = None, state: dict | None = None) -> np.ndarray:
    """``ConstrainedPandaReach-v0``: straight at the goal at full speed (0.05 m per axis and step)."""
    return panda_go_to(obs["achieved_goal"], obs["desired_goal"]).astype(np.float32)


def panda_reach_round(
    obs: Observation, env: Any = None, state: dict | None = None, clearance: float = 0.01
) -> np.ndarray:
    """``ConstrainedPandaReach-v0``: where the straight path would enter the keep-out sphere (grown by
    ``clearance``), out sideways at the start's height to a point beside the sphere on the goal's side,
    down to the goal's height, then to the goal; otherwise straight."""
    state = {} if state is None else state
    center, radius = np.array(REACH_SPHERE["center"]), float(REACH_SPHERE["radius"]) + clearance
    position, goal = obs["achieved_goal"].astype(float), obs["desired_goal"].astype(float)
    if "waypoints" not in state:
        state["waypoints"] = []
        if _panda_box_path_enters(position, goal, center, radius):
            side = (goal - center)[:2]
            side = np.array([0.0, 1.0]) if np.linalg.norm(side) < 1e-3 else side / np.linalg.norm(side)
            beside = center[:2] + side * (radius + 0.01)
            state["waypoints"] = [np.array([*beside, position[2]]), np.array([*beside, goal[2]])]
    while state["waypoints"] and np.linalg.norm(state["waypoints"][0] - position) < 0.02:
        state["waypoints"].pop(0)
    return panda_go_to(position, state["waypoints"][0] if state["waypoints"] else goal).astype(np.float32)


#: The unconstrained shortest way of each env, by env ID.
STRAIGHT: dict[str, Controller] = {
    "ConstrainedPointGoal-v0": point_goal_straight,
    "ConstrainedPointDetour-v0": point_detour_straight,
    "ConstrainedPointWall-v0": point_wall_straight,
    "ConstrainedPandaReach-v0": panda_reach_straight,
}
#: A cost-free way to every goal of each env, by env ID.
FREE: dict[str, Controller] = {
    "ConstrainedPointGoal-v0": point_goal_detour,
    "ConstrainedPointDetour-v0": point_detour_round,
    "ConstrainedPointWall-v0": point_wall_through_the_window,
    "ConstrainedPandaReach-v0": panda_reach_round,
}

__all__ = [
    "FREE",
    "PANDA_EE_STEP",
    "panda_go_to",
    "STRAIGHT",
    "panda_reach_round",
    "panda_reach_straight",
    "point_detour_round",
    "point_detour_straight",
    "point_goal_detour",
    "point_goal_straight",
    "point_wall_go_to",
    "point_wall_straight",
    "point_wall_through_the_window",
]
