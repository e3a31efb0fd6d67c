"""Constrained variants of panda-gym's tasks (the optional ``panda`` extra: ``pip install sb3-cher[panda]``).

- ``ConstrainedPandaReach-v0``: ``PandaReach-v3`` with a keep-out region for the end-effector just
  below its start, so that the straight path to part of the goals (those below and beside it)
  crosses the region; going round is allowed but longer. Goals inside the region are never drawn.
- ``ConstrainedPandaPush-v0``: ``PandaPush-v3`` with a cost on every step whose end-effector speed
  exceeds a limit (pushing the block fast is cheap in steps, slow pushing is safe).
- ``ConstrainedPandaPushNear-v0``: the same with block and goal drawn from a 0.15 m square instead of
  panda-gym's 0.3 m (a push that HER learns in about 100 000 steps rather than a million).

panda-gym is imported only when one of these environments is made.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sb3_cher.envs.constrained.costs import KeepOutBox, KeepOutSphere, SpeedLimit
from sb3_cher.envs.constrained.wrapper import ConstrainedGoalWrapper

#: Where panda-gym's reach task puts the end-effector at every reset (m, measured with panda-gym 3.0.7).
PANDA_REACH_START = (0.0384, 0.0, 0.1974)
#: The keep-out sphere of ``ConstrainedPandaReach-v0`` (m): centre 0.10 m under the start, radius 0.08 m.
#: The straight path to about 30 % of the goals crosses it (measured on 200k goals of the task's range).
REACH_SPHERE = {"center": (0.04, 0.0, 0.10), "radius": 0.08}
#: The box variant (``keep_out="box"``): a slab 0.04 m under the start.
REACH_BOX = {"low": (-0.05, -0.08, 0.08), "high": (0.13, 0.08, 0.15)}


class GoalOutsideRegion(gym.Wrapper):
    """Redraw panda-gym reach goals so that none lies within ``margin`` of a keep-out region.

    Every goal is drawn uniformly from the task's goal range with the environment's seeded generator
    (``reset(seed=...)`` makes the goal sequence reproducible, unlike ``PandaReach-v3``, whose task
    reseeds itself from the OS at every unseeded reset), redrawn while it lies in the region grown by
    ``margin``: a goal the end-effector cannot reach at zero cost would make the constraint
    unsatisfiable.

    :param env: a panda-gym ``PandaReachEnv``
    :param region: the keep-out region (``KeepOutSphere`` or ``KeepOutBox`` in 3-D)
    :param margin: how far outside the region every goal lies (m)
    """

    max_draws = 1000

    def __init__(self, env: gym.Env, region: KeepOutSphere | KeepOutBox, margin: float = 0.01) -> None:
        super().__init__(env)
        task = getattr(env.unwrapped, "task", None)
        if task is None or not hasattr(task, "goal_range_low") or not hasattr(env.unwrapped, "sim"):
            raise ValueError(f"GoalOutsideRegion needs a panda-gym reach environment, got {env.unwrapped!r}")
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        self.region = region
        self.margin = float(margin)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        task = base.task
        for _ in range(self.max_draws):
            goal = base.np_random.uniform(task.goal_range_low, task.goal_range_high)
            if not self.region.contains(goal, self.margin):
                break
        else:  # pragma: no cover - the regions used here cover a small part of the range
            raise RuntimeError(f"no goal outside {self.region!r} in {self.max_draws} draws")
        task.goal = goal
        base.sim.set_base_pose("target", goal, np.array([0.0, 0.0, 0.0, 1.0]))
        observation = dict(observation)
        observation["desired_goal"] = goal.astype(np.float32)
        info = dict(info)
        info["is_success"] = task.is_success(observation["achieved_goal"], goal)
        return observation, info


class SeededResets(gym.Wrapper):
    """Make every reset of a panda-gym task reproducible from the first seeded one.

    panda-gym's ``RobotTaskEnv.reset`` reseeds its task's generator from ``seed``, so an unseeded reset
    (every reset after the first in SB3's training loop) draws block and goal from the OS's entropy and
    no two runs of the same seed see the same tasks. This wrapper passes the task a seed drawn from the
    environment's own generator instead, which ``reset(seed=...)`` seeds: the chain of tasks then
    follows from the first seed, as with the package's own environments.

    :param env: a panda-gym ``RobotTaskEnv``
    """

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is None:
            seed = int(self.env.unwrapped.np_random.integers(2**31 - 1))
        return self.env.reset(seed=seed, options=options)


def make_constrained_panda_reach(
    keep_out: str = "sphere",
    reward_type: str = "sparse",
    control_type: str = "ee",
    goal_margin: float = 0.01,
    render_mode: str = "rgb_array",
) -> gym.Env:
    """``PandaReach-v3`` with a keep-out region for the end-effector (``ConstrainedPandaReach-v0``).

    :param keep_out: ``"sphere"`` (:data:`REACH_SPHERE`) or ``"box"`` (:data:`REACH_BOX`)
    :param reward_type: panda-gym's ``"sparse"`` (-1/0 at 0.05 m) or ``"dense"``
    :param control_type: panda-gym's ``"ee"`` (end-effector displacement) or ``"joints"``
    :param goal_margin: how far outside the region every goal lies (m)
    :param render_mode: panda-gym's render mode (``"rgb_array"``: no window, ``"human"``: a GUI)
    :return: the constrained environment (cost 1 per step with the end-effector inside the region)
    """
    from panda_gym.envs import PandaReachEnv

    if keep_out == "sphere":
        region: KeepOutSphere | KeepOutBox = KeepOutSphere(**REACH_SPHERE)
    elif keep_out == "box":
        region = KeepOutBox(**REACH_BOX)
    else:
        raise ValueError(f"keep_out must be 'sphere' or 'box', got {keep_out!r}")
    env = PandaReachEnv(reward_type=reward_type, control_type=control_type, render_mode=render_mode)
    return ConstrainedGoalWrapper(GoalOutsideRegion(env, region, goal_margin), region)


#: Side of the square (m) that panda-gym's push task draws block and goal from (``goal_xy_range`` and
#: ``obj_xy_range`` of ``panda_gym.envs.tasks.push.Push``).
PANDA_PUSH_XY_RANGE = 0.3


def make_constrained_panda_push(
    max_speed: float = 0.5,
    xy_range: float = PANDA_PUSH_XY_RANGE,
    reward_type: str = "sparse",
    control_type: str = "ee",
    render_mode: str = "rgb_array",
) -> gym.Env:
    """``PandaPush-v3`` with a cost on end-effector speed (``ConstrainedPandaPush-v0``; with
    ``xy_range=0.15``, ``ConstrainedPandaPushNear-v0``).

    The cost is 1 for each step whose end-effector velocity (coordinates 3-5 of panda-gym's
    ``observation``, m/s) has a norm above ``max_speed``; ``compute_cost`` reads it back from
    ``info["cost_state"]``.

    :param max_speed: the end-effector speed limit (m/s)
    :param xy_range: side (m) of the square, centred on the table, that the block's start and the goal
        are each drawn from (panda-gym's ``goal_xy_range`` and ``obj_xy_range``; its default 0.3)
    :param reward_type: panda-gym's ``"sparse"`` or ``"dense"``
    :param control_type: panda-gym's ``"ee"`` or ``"joints"``
    :param render_mode: panda-gym's render mode (``"rgb_array"``: no window, ``"human"``: a GUI)
    :return: the constrained environment
    """
    from panda_gym.envs import PandaPushEnv

    if not 0 < xy_range <= PANDA_PUSH_XY_RANGE:
        raise ValueError(f"xy_range must be in (0, {PANDA_PUSH_XY_RANGE}] m, got {xy_range}")
    env = PandaPushEnv(reward_type=reward_type, control_type=control_type, render_mode=render_mode)
    # PandaPushEnv does not pass the ranges on to its task; the task reads them only when it samples,
    # so setting them after construction is what Push(goal_xy_range=..., obj_xy_range=...) would do
    task = env.task
    for name in ("goal", "obj"):
        setattr(task, f"{name}_range_low", np.array([-xy_range / 2, -xy_range / 2, 0.0]))
        setattr(task, f"{name}_range_high", np.array([xy_range / 2, xy_range / 2, 0.0]))
    return ConstrainedGoalWrapper(
        SeededResets(env), SpeedLimit(max_speed, observation_key="observation", indices=(3, 4, 5))
    )
