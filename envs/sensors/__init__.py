"""Sensors of the space-robot environments (installed as ``sb3_cher.envs.sensors``).

:class:`LidarSensor` is a LiDAR mounted on the servicer's base that ray-casts self-occluded, noisy
partial views of a target; :func:`cast_rays` is the batched ray test it shares with
:func:`sb3_cher.perception.sampling.render_partial_view`.
"""

from sb3_cher.envs.sensors.lidar import (
    LidarConfig,
    LidarReturns,
    LidarSensor,
    ScanDropout,
    look_at_rotation,
    ray_grid,
)
from sb3_cher.envs.sensors.raycast import RayHits, cast_rays

__all__ = [
    "LidarConfig",
    "LidarReturns",
    "LidarSensor",
    "RayHits",
    "ScanDropout",
    "cast_rays",
    "look_at_rotation",
    "ray_grid",
]
