"""Constrained goal environments: a wrapper that adds a state cost to any goal env, and the envs built on it.

- :class:`ConstrainedGoalWrapper` puts a per-step cost in ``info["cost"]`` and offers a vectorised
  ``compute_cost``, with the costs of :mod:`sb3_cher.envs.constrained.costs`;
- ``ConstrainedPointDetour-v0`` (:class:`PointDetourGoalEnv`): every goal behind a costly disc;
- ``ConstrainedPointWall-v0`` (:class:`PointWallGoalEnv`): a 3-D point mass whose every goal lies
  behind a costly wall with one window (:class:`WallWithWindow`);
- ``ConstrainedPandaReach-v0`` and ``ConstrainedPandaPush-v0``: panda-gym tasks with a keep-out
  region and a speed limit (registered when panda-gym is installed).
"""

from sb3_cher.envs.constrained.costs import KeepOutBox, KeepOutSphere, SpeedLimit, StateCost
from sb3_cher.envs.constrained.point_detour import PointDetourGoalEnv
from sb3_cher.envs.constrained.point_wall import PointWallGoalEnv, WallWithWindow
from sb3_cher.envs.constrained.wrapper import COST_STATE_KEY, ConstrainedGoalWrapper

__all__ = [
    "COST_STATE_KEY",
    "ConstrainedGoalWrapper",
    "KeepOutBox",
    "KeepOutSphere",
    "PointDetourGoalEnv",
    "PointWallGoalEnv",
    "SpeedLimit",
    "StateCost",
    "WallWithWindow",
]
