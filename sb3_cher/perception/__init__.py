"""Module II perception: point clouds, PointNet relative rotation, rotation axis/angle, ICP baselines.

Main entry points::

    from sb3_cher.perception import PoseEstimator, rotation_axis_angle

    estimator = PoseEstimator.pretrained(method="hybrid")   # shipped weights, CPU
    rotation = estimator.relative_rotation(cloud_a, cloud_b)  # (3, 3), frame a -> frame b
    axis, angle = rotation_axis_angle(rotation)               # Eq. 17

open3d is imported lazily (only by the functions that need it).
"""

from sb3_cher.common.so3 import (
    angular_distance,
    axis_angle_to_matrix,
    random_rotations,
    rotation_angle,
    rotation_axis_angle,
)
from sb3_cher.perception.estimator import (
    METHODS,
    PoseEstimate,
    PoseEstimator,
    load_weights,
    pretrained_weights_path,
    save_weights,
)
from sb3_cher.perception.icp import (
    FPFHConfig,
    ICPConfig,
    RegistrationResult,
    SymmetricICPConfig,
    batched_symmetric_icp,
    fpfh_ransac_register,
    icp_register,
    symmetric_icp_register,
)
from sb3_cher.perception.objects import (
    Mesh,
    ObjectSet,
    cube_mesh,
    default_object_split,
    load_mesh_file,
    load_mesh_folder,
    pybullet_named_meshes,
    random_satellite_mesh,
    random_urdf_mesh,
    satellite_mesh,
)
from sb3_cher.perception.pointnet import (
    InferenceRotationNet,
    PointNetConfig,
    PointNetEncoder,
    RelativeRotationNet,
)
from sb3_cher.perception.preprocess import estimate_normals, preprocess_scan, validate_cloud, validate_pair
from sb3_cher.perception.rotations import geodesic_loss, project_to_so3
from sb3_cher.perception.sampling import (
    PairGenerator,
    RotationDistribution,
    normalize_pair,
    render_partial_view,
    sample_pair,
    sample_surface,
)

__all__ = [
    "METHODS",
    "FPFHConfig",
    "ICPConfig",
    "InferenceRotationNet",
    "Mesh",
    "ObjectSet",
    "PairGenerator",
    "PointNetConfig",
    "PointNetEncoder",
    "PoseEstimate",
    "PoseEstimator",
    "RegistrationResult",
    "RelativeRotationNet",
    "RotationDistribution",
    "SymmetricICPConfig",
    "angular_distance",
    "axis_angle_to_matrix",
    "batched_symmetric_icp",
    "cube_mesh",
    "default_object_split",
    "estimate_normals",
    "fpfh_ransac_register",
    "geodesic_loss",
    "icp_register",
    "load_mesh_file",
    "load_mesh_folder",
    "load_weights",
    "normalize_pair",
    "preprocess_scan",
    "pretrained_weights_path",
    "project_to_so3",
    "pybullet_named_meshes",
    "random_rotations",
    "random_satellite_mesh",
    "random_urdf_mesh",
    "render_partial_view",
    "rotation_angle",
    "rotation_axis_angle",
    "sample_pair",
    "sample_surface",
    "satellite_mesh",
    "save_weights",
    "symmetric_icp_register",
    "validate_cloud",
    "validate_pair",
]
