"""Model-based controllers that stand in for a trained policy (SB3 ``predict`` interface).

They use the simulator's model of the robot, which the learned methods do not: they are references
(a reachability check of the workspace and a baseline row), labelled model-based wherever reported.
"""

from sb3_cher.controllers.generalized_jacobian import (
    ClearanceModel,
    FreeFloatingKinematics,
    FreeFloatingTerms,
)
from sb3_cher.controllers.jacobian import JACOBIAN_TYPES, JacobianController

#: The model-based controllers by name: the one registry that ``sb3-cher eval --model``, Table 1's
#: model-based rows and the tracking experiment's ``--controllers`` take names from. Each takes the env.
CONTROLLERS = {"jacobian": JacobianController}

__all__ = [
    "CONTROLLERS",
    "JACOBIAN_TYPES",
    "ClearanceModel",
    "FreeFloatingKinematics",
    "FreeFloatingTerms",
    "JacobianController",
]
