"""sb3-cher: Constrained Hindsight Experience Replay for Stable-Baselines3.

Importing the package registers its Gymnasium environments (``SpaceRobotDualArm-v0``,
``SpaceRobotDualArmDense-v0``, ``ConstrainedPointGoal-v0``, ...). Heavy members are imported
lazily so that ``import sb3_cher`` stays cheap for users who only need the environments.
"""

from __future__ import annotations

import importlib
from typing import Any

import sb3_cher.envs  # noqa: F401  (registers the environment IDs)
from sb3_cher.version import __version__

_LAZY = {
    "CHER": "sb3_cher.cher",
    "CostTD3": "sb3_cher.cher",
    "CostDDPG": "sb3_cher.cher",
    "CostHerReplayBuffer": "sb3_cher.cher",
    "load_pretrained": "sb3_cher.pretrained",
    "list_pretrained": "sb3_cher.pretrained",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sb3_cher' has no attribute {name!r}")
