"""Gymnasium environments of sb3-cher (installed as ``sb3_cher.envs``).

The IDs are registered when ``sb3_cher`` is imported.
"""

from importlib.util import find_spec as _find_spec

from gymnasium.envs.registration import register, registry

try:  # gymnasium-robotics prints a notice about its Adroit envs on import; it does not concern these envs
    from farama_notifications import notifications as _notifications

    _notifications.pop("gymnasium_robotics", None)
except ImportError:  # pragma: no cover
    pass


def _register(env_id: str, entry_point: str, **kwargs) -> None:
    if env_id not in registry:
        register(id=env_id, entry_point=entry_point, **kwargs)


_register(
    "SpaceRobotDualArm-v0",
    entry_point="sb3_cher.envs.space_robot_env:SpaceRobotDualArmEnv",
    max_episode_steps=100,
    # the TimeLimit truncates (gym.make(..., max_episode_steps=N) changes it); the env's own limit is off
    kwargs={"reward_type": "sparse", "max_episode_steps": None},
)
_register(
    "SpaceRobotDualArmDense-v0",
    entry_point="sb3_cher.envs.space_robot_env:SpaceRobotDualArmEnv",
    max_episode_steps=100,
    kwargs={"reward_type": "dense", "max_episode_steps": None},
)
_register(
    "ConstrainedPointGoal-v0",
    entry_point="sb3_cher.envs.point_goal:ConstrainedPointGoalEnv",
    max_episode_steps=50,
)
_register(
    "SpaceRobotDualArmTracking-v0",
    entry_point="sb3_cher.envs.tracking_env:SpaceRobotDualArmTrackingEnv",
    max_episode_steps=200,
)
_register(
    "ConstrainedPointDetour-v0",
    entry_point="sb3_cher.envs.constrained.point_detour:PointDetourGoalEnv",
    max_episode_steps=40,
)
_register(
    "ConstrainedPointWall-v0",
    entry_point="sb3_cher.envs.constrained.point_wall:PointWallGoalEnv",
    max_episode_steps=40,
)
# panda-gym is an optional extra (sb3-cher[panda]); its envs are made, and pybullet's panda scene
# loaded, only when one of these IDs is made
if _find_spec("panda_gym") is not None:
    _register(
        "ConstrainedPandaReach-v0",
        entry_point="sb3_cher.envs.constrained.panda:make_constrained_panda_reach",
        max_episode_steps=50,
    )
    _register(
        "ConstrainedPandaPush-v0",
        entry_point="sb3_cher.envs.constrained.panda:make_constrained_panda_push",
        max_episode_steps=50,
    )
    _register(
        "ConstrainedPandaPushNear-v0",
        entry_point="sb3_cher.envs.constrained.panda:make_constrained_panda_push",
        max_episode_steps=50,
        kwargs={"xy_range": 0.15},
    )
