"""Tests of the servicer's LiDAR (envs/sensors) and of the tracking env's ``scan`` modes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pybullet
import pytest
from scipy.spatial.transform import Rotation

from sb3_cher.envs.sensors import (
    LidarConfig,
    LidarSensor,
    ScanDropout,
    cast_rays,
    look_at_rotation,
    ray_grid,
)
from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
#: A 1 m cube 2 m ahead of a sensor at the origin looking along +x.
CUBE = np.array([[0.0, 0.0, 0.0, 0.5, 0.5, 0.5]])
CUBE_CENTRE = np.array([2.0, 0.0, 0.0])
FORWARD = {"mount_position": (0.0, 0.0, 0.0), "mount_orientation": (0.0, 0.0, 0.0, 1.0)}


def _sensor(boxes=CUBE, **config):
    return LidarSensor({**FORWARD, "horizontal_fov_deg": 60.0, "vertical_fov_deg": 40.0, **config}, boxes)


@pytest.fixture(scope="module")
def env():
    environment = SpaceRobotDualArmTrackingEnv(spin_rate=1.5, rotation_source="true", center_source="true")
    yield environment
    environment.close()


def _body_frame(points, environment, t):
    return (points - environment.object.center) @ environment.object.orientation(t)


# ------------------------------------------------------------------------------------------- sensor
def test_cube_returns_lie_on_the_face_towards_the_sensor_only():
    sensor = _sensor(range_noise_std=0.0)
    returns = sensor.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
    assert len(returns.points) > 50
    np.testing.assert_allclose(returns.points[:, 0], 1.5, atol=1e-6)  # the -x face, nothing behind it
    assert np.all(np.abs(returns.points[:, 1:]) <= 0.5 + 1e-3)  # (Bullet rounds box edges slightly)
    # Bullet's convex ray test blends the normals of a ray that grazes an edge; elsewhere they are exact.
    inner = np.all(np.abs(returns.points[:, 1:]) < 0.49, axis=1)
    assert inner.mean() > 0.9
    np.testing.assert_allclose(returns.normals[inner], np.tile([-1.0, 0.0, 0.0], (inner.sum(), 1)), atol=1e-6)


def test_satellite_scan_is_self_occluded(env):
    """Every return lies on a face turned towards the sensor: none on the far side of the bus."""
    env.reset(seed=0)
    exact = LidarSensor(replace(env.sensor.config, range_noise_std=0.0), env.object.boxes, env.object_center)
    half = env.object.boxes[0, 3]  # the bus is the first box, a cube at the centre
    for t in (0.0, 0.4, 0.9, 1.7):
        base_position, base_orientation = env.robot.get_base_pose()
        orientation = env.object.orientation(t)
        returns = exact.cast(base_position, base_orientation, env.object.center, orientation)
        assert 200 <= len(returns.points) <= 400, len(returns.points)  # the default's design range
        towards_sensor = returns.sensor_position - returns.points
        assert np.all(np.einsum("ij,ij->i", returns.normals, towards_sensor) > 0)
        body = _body_frame(returns.points, env, t)
        sensor_body = _body_frame(returns.sensor_position[None], env, t)[0]
        bus = body[np.all(np.abs(body) <= half + 1e-6, axis=1)]
        assert len(bus) > 30
        # A point on the bus face +-k is visible only from beyond that face's plane.
        face_axis = np.argmax(np.abs(bus), axis=1)
        face_sign = np.sign(bus[np.arange(len(bus)), face_axis])
        assert np.all(face_sign * sensor_body[face_axis] > half)
        # ... so the half of the bus turned away from the sensor returns nothing.
        assert np.all(bus @ (sensor_body / np.linalg.norm(sensor_body)) > -0.05)
    exact.close()


def test_ray_culling_loses_no_hit(env):
    """The scan casts only the rays that meet a box; casting every ray gives the same hits (no blind
    zone here: the random poses bring faces nearer than it)."""
    config = replace(env.sensor.config, range_noise_std=0.0, min_range=0.0)
    exact = LidarSensor(config, env.object.boxes, env.object_center)
    rng = np.random.default_rng(5)
    origin, rotation = exact.world_pose(np.zeros(3), IDENTITY)
    directions = exact.ray_directions @ rotation.T
    for _ in range(20):
        orientation = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        centre = env.object_center + rng.normal(scale=0.1, size=3)
        scan = exact.cast(np.zeros(3), IDENTITY, centre, orientation)
        every = cast_rays(np.broadcast_to(origin, directions.shape), origin + 3.0 * directions, exact._client)
        np.testing.assert_array_equal(scan.ray_indices, np.flatnonzero(every.hit))
        np.testing.assert_allclose(scan.points, every.position[every.hit], atol=1e-9)
        assert len(scan.points) < exact.num_rays  # the view is partial: culling has rays to skip
    exact.close()


def test_range_noise_is_gaussian_along_each_ray():
    sigma = 0.01
    boxes = np.array([[0.0, 0.0, 0.0, 0.05, 3.0, 3.0]])  # a wall filling the field of view
    exact = _sensor(boxes, range_noise_std=0.0, ray_budget=4000)
    noisy = _sensor(boxes, range_noise_std=sigma, ray_budget=4000)
    truth = exact.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
    measured = noisy.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3), np.random.default_rng(3))
    np.testing.assert_array_equal(truth.ray_indices, measured.ray_indices)
    errors = measured.ranges - truth.ranges
    count = len(errors)
    assert count == exact.num_rays > 3000
    assert abs(errors.mean()) < 4 * sigma / np.sqrt(count)
    assert errors.std() == pytest.approx(sigma, rel=0.05)
    # Kolmogorov-Smirnov distance to N(0, sigma) small: the noise is Gaussian, not e.g. uniform.
    from scipy import stats

    assert stats.kstest(errors / sigma, "norm").pvalue > 0.001
    # The noise moves each point along its ray: the displacement is parallel to the ray direction.
    directions = noisy.ray_directions[measured.ray_indices]
    displacement = measured.points - truth.points
    np.testing.assert_allclose(np.cross(displacement, directions), 0.0, atol=1e-9)


def test_ray_budget_and_angular_resolution_are_respected():
    budgeted = _sensor(ray_budget=500)
    assert budgeted.num_rays <= 500
    # The finest uniform grid that fits: no spacing gives more rays within the budget.
    spacing = budgeted.angular_resolution_deg
    counts = []
    for candidate in np.linspace(spacing / 2, 2 * spacing, 301):
        swept = replace(budgeted.config, angular_resolution_deg=float(candidate), ray_budget=None)
        azimuths, elevations, _ = ray_grid(swept)
        counts.append(len(azimuths) * len(elevations))
    assert max(c for c in counts if c <= 500) == budgeted.num_rays
    with pytest.raises(ValueError, match="ray_budget"):  # a finer resolution than the budget allows
        _sensor(ray_budget=500, angular_resolution_deg=spacing / 1.5)
    gridded = _sensor(angular_resolution_deg=5.0, ray_budget=None)
    assert gridded.grid_shape == (9, 13)  # 40 / 5 + 1 rows, 60 / 5 + 1 columns
    assert gridded.num_rays == 117
    rows = gridded.ray_directions.reshape(9, 13, 3)
    spacing = np.degrees(np.arccos(np.clip(np.sum(rows[4, 1:] * rows[4, :-1], axis=1), -1, 1)))
    np.testing.assert_allclose(spacing, 5.0, atol=1e-9)  # the centre row is a great circle
    elevation = np.degrees(np.arcsin(rows[:, 6, 2]))
    np.testing.assert_allclose(np.diff(elevation), 5.0, atol=1e-9)
    np.testing.assert_allclose(elevation[[0, -1]], [-20.0, 20.0], atol=1e-9)  # the full field of view
    np.testing.assert_allclose(np.linalg.norm(gridded.ray_directions, axis=1), 1.0)


def test_dropout_when_the_target_is_out_of_view_or_range():
    sensor = _sensor()
    behind = Rotation.from_euler("z", 180, degrees=True).as_quat()  # the base turned away
    assert len(sensor.cast(np.zeros(3), behind, CUBE_CENTRE, np.eye(3)).points) == 0
    with pytest.raises(ScanDropout, match="dropout") as caught:
        sensor.scan(np.zeros(3), behind, CUBE_CENTRE, np.eye(3))
    assert caught.value.num_returns == 0 and caught.value.min_returns == sensor.config.min_returns
    assert isinstance(caught.value, ValueError)  # callers that treat bad estimates as ValueError coast
    with pytest.raises(ScanDropout):
        _sensor(max_range=1.0).scan(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
    # Half the cube out of view: fewer returns than min_returns is a dropout, more is not.
    returns = sensor.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
    assert len(_sensor(min_returns=len(returns.points)).scan(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3)))
    with pytest.raises(ScanDropout):
        _sensor(min_returns=len(returns.points) + 1).scan(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))


def test_a_surface_in_the_blind_zone_returns_nothing():
    """A face nearer than ``min_range`` is lost (not seen through): the cube 0.05 m ahead of the sensor
    gives no return with a 0.1 m blind zone, and its front face without one (the default)."""
    near = np.array([0.55, 0.0, 0.0])  # the -x face 0.05 m from the sensor
    assert LidarConfig().min_range == 0.0
    assert (
        len(_sensor(range_noise_std=0.0, min_range=0.1).cast(np.zeros(3), IDENTITY, near, np.eye(3)).points)
        == 0
    )
    blind_free = _sensor(range_noise_std=0.0, min_range=0.0).cast(np.zeros(3), IDENTITY, near, np.eye(3))
    assert len(blind_free.points) > 50
    np.testing.assert_allclose(blind_free.points[:, 0], 0.05, atol=1e-6)
    # Beyond the blind zone nothing changes.
    far = [
        _sensor(range_noise_std=0.0, min_range=m).cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
        for m in (0.0, 0.1)
    ]
    np.testing.assert_array_equal(far[0].points, far[1].points)


def test_sensor_moves_with_the_base():
    config = {"mount_position": (0.4, 0.1, 0.2), "range_noise_std": 0.0}
    sensor = LidarSensor(config, CUBE, aim_point=CUBE_CENTRE)
    first = sensor.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, np.eye(3))
    np.testing.assert_allclose(first.sensor_position, [0.4, 0.1, 0.2])
    np.testing.assert_allclose(
        first.sensor_rotation[:, 0], look_at_rotation(CUBE_CENTRE - [0.4, 0.1, 0.2])[:, 0]
    )
    # Move and turn the base and the cube together: the same rays hit the same body points.
    turn = Rotation.from_rotvec([0.1, -0.3, 0.5])
    shift = np.array([0.3, -0.2, 0.1])
    moved = sensor.cast(shift, turn.as_quat(), shift + turn.apply(CUBE_CENTRE), turn.as_matrix())
    np.testing.assert_array_equal(first.ray_indices, moved.ray_indices)
    np.testing.assert_allclose(moved.points, shift + turn.apply(first.points), atol=1e-6)
    np.testing.assert_allclose(moved.sensor_position, shift + turn.apply(first.sensor_position), atol=1e-12)
    # Move the base alone, 0.1 m along the boresight b: the rays shift parallel, and the range of a ray
    # of direction u to the cube's -x face shrinks by 0.1 b_x / u_x.
    boresight = first.sensor_rotation[:, 0]
    closer = sensor.cast(0.1 * boresight, IDENTITY, CUBE_CENTRE, np.eye(3))
    common, a, b = np.intersect1d(first.ray_indices, closer.ray_indices, return_indices=True)
    on_face = (np.abs(first.points[a, 0] - 1.5) < 1e-9) & (np.abs(closer.points[b, 0] - 1.5) < 1e-9)
    assert on_face.sum() > 50
    directions = sensor.ray_directions[common[on_face]] @ first.sensor_rotation.T
    expected = 0.1 * boresight[0] / directions[:, 0]
    np.testing.assert_allclose(first.ranges[a[on_face]] - closer.ranges[b[on_face]], expected, atol=1e-9)


def test_cast_rays_checks_its_arrays():
    client = pybullet.connect(pybullet.DIRECT)
    try:
        with pytest.raises(ValueError, match="shape"):
            cast_rays(np.zeros((3, 3)), np.ones((2, 3)), client)
        with pytest.raises(ValueError, match="finite"):
            cast_rays(np.zeros((1, 3)), np.full((1, 3), np.nan), client)
        hits = cast_rays(np.zeros((2, 3)), np.ones((2, 3)), client)  # an empty world: no hits
        assert not hits.hit.any() and np.all(hits.fraction == 1.0)
    finally:
        pybullet.disconnect(client)


@pytest.mark.parametrize(
    "config, error, match",
    [
        ({"horizontal_fov_deg": 0.0}, ValueError, "horizontal_fov_deg"),
        ({"vertical_fov_deg": 180.0}, ValueError, "vertical_fov_deg"),
        ({"horizontal_fov_deg": "wide"}, TypeError, "horizontal_fov_deg"),
        ({"angular_resolution_deg": -1.0}, ValueError, "angular_resolution_deg"),
        ({"angular_resolution_deg": None, "ray_budget": None}, ValueError, "ray_budget"),
        ({"ray_budget": 0}, ValueError, "ray_budget"),
        ({"ray_budget": 10.5}, TypeError, "ray_budget"),
        ({"angular_resolution_deg": 0.5}, ValueError, "ray_budget"),
        ({"min_returns": 10_000}, ValueError, "min_returns"),
        ({"range_noise_std": -0.001}, ValueError, "range_noise_std"),
        ({"max_range": float("inf")}, ValueError, "max_range"),
        ({"min_range": -0.1}, ValueError, "min_range"),
        ({"min_range": 3.0}, ValueError, "min_range"),
        ({"min_range": float("nan")}, ValueError, "min_range"),
        ({"mount_position": (0.0, 0.0)}, ValueError, "mount_position"),
        ({"mount_orientation": (0.0, 0.0, 0.0, 0.0)}, ValueError, "mount_orientation"),
        ({"field_of_view": 90.0}, TypeError, "field_of_view"),
    ],
)
def test_bad_lidar_config_is_refused(config, error, match):
    with pytest.raises(error, match=match):
        LidarConfig.coerce(config)


def test_bad_sensor_arguments_are_refused():
    with pytest.raises(ValueError, match="aim_point"):
        LidarSensor({"mount_orientation": None}, CUBE)
    with pytest.raises(ValueError, match="boxes"):
        LidarSensor(FORWARD, np.zeros((2, 5)))
    with pytest.raises(TypeError, match="lidar_config"):
        LidarConfig.coerce(5)
    sensor = _sensor()
    with pytest.raises(ValueError, match="target_orientation"):
        sensor.cast(np.zeros(3), IDENTITY, CUBE_CENTRE, 2 * np.eye(3))
    with pytest.raises(ValueError, match="base_orientation"):
        sensor.cast(np.zeros(3), [0.0, 0.0, 0.0, 2.0], CUBE_CENTRE, np.eye(3))


# ------------------------------------------------------------------------------------------- env
def test_env_scans_with_the_lidar_by_default(env):
    assert env.scan_mode == "lidar" and env.sensor is not None
    obs, info = env.reset(seed=1)
    np.testing.assert_allclose(info["sensor_position"], env.sensor_position)
    cloud = env._scan(0.0, allow_drop=False)
    assert cloud.ndim == 2 and cloud.shape[1] == 3 and 200 <= len(cloud) <= 400
    # Every point lies on the satellite's surface, up to the range noise.
    body = _body_frame(cloud, env, 0.0)
    boxes = env.object.boxes
    outside = np.abs(body[:, None, :] - boxes[None, :, :3]) - boxes[None, :, 3:]
    distance = np.min(np.linalg.norm(np.maximum(outside, 0.0), axis=-1), axis=1)
    assert np.max(distance) < 5 * env.sensor.config.range_noise_std
    # The arms move the free-floating base and the sensor with it.
    moved = []
    for _ in range(15):
        obs, _, _, _, info = env.step(np.ones(12))
        moved.append(info["sensor_position"])
        expected = env.sensor.world_pose(*env.robot.get_base_pose())[0]
        np.testing.assert_allclose(info["sensor_position"], expected)
        assert info["scan_points"] >= env.sensor.config.min_returns
        assert not info["estimate_failed"], info["estimate_error"]
    assert np.linalg.norm(moved[-1] - moved[0]) > 1e-4
    # True rotations on LiDAR views: the prediction follows the target.
    truth = env.object.target_positions(info["time"] + env.dt).reshape(6)
    assert np.linalg.norm(obs["desired_goal"] - truth) < 0.01


def test_arms_never_touch_the_satellite(env):
    """The satellite's collision boxes exist only in the LiDAR's private client."""
    env.reset(seed=2)
    client = env.bullet_client
    assert client.getCollisionShapeData(env._object_body, -1) == ()  # visual only in the robot's world
    tip = env.robot.get_ee_positions()[0]
    # Put the satellite's bus right on the left tool tip and drive the arms through it.
    client.resetBasePositionAndOrientation(env._object_body, tip.tolist(), [0, 0, 0, 1])
    for _ in range(5):
        env.sim.step()
        assert client.getContactPoints(bodyA=env.robot_id, bodyB=env._object_body) == ()
    # The same pose in the sensor's world is solid: rays from the tip outwards hit it.
    returns = env.sensor.cast(np.zeros(3), IDENTITY, tip, np.eye(3))
    assert len(returns.points) > 0
    assert pybullet.getNumBodies(physicsClientId=env.sensor._client) == 1


def test_full_surface_scan_and_frame_drops():
    environment = SpaceRobotDualArmTrackingEnv(
        spin_rate=1.0, rotation_source="true", scan="full_surface", max_episode_steps=5
    )
    _, info = environment.reset(seed=0)
    assert environment.sensor is None and environment.sensor_position is None
    assert np.all(np.isnan(info["sensor_position"]))
    cloud = environment._scan(0.0, allow_drop=False)
    assert cloud.shape == (environment.cloud_points, 6)  # today's idealised samples with normals
    environment.close()


def test_frame_drops_in_lidar_mode_are_reported_and_coasted(env):
    env.frame_drop_probability = 0.5
    try:
        env.reset(seed=4)
        infos = [env.step(np.zeros(12))[-1] for _ in range(30)]
    finally:
        env.frame_drop_probability = 0.0
    failed = [info["estimate_failed"] for info in infos]
    assert 5 < sum(failed) < 25
    assert all("dropped" in info["estimate_error"] for info in infos if info["estimate_failed"])
    assert all(info["scan_points"] < 16 for info in infos if info["estimate_failed"])


def test_bad_scan_arguments_are_refused():
    with pytest.raises(ValueError, match="scan"):
        SpaceRobotDualArmTrackingEnv(scan="camera")
    with pytest.raises(ValueError, match="lidar_config"):
        SpaceRobotDualArmTrackingEnv(scan="full_surface", lidar_config={"ray_budget": 100})
    with pytest.raises(TypeError, match="lidar_config"):
        SpaceRobotDualArmTrackingEnv(lidar_config=[1, 2])
    with pytest.raises(TypeError, match="unknown LidarConfig"):
        SpaceRobotDualArmTrackingEnv(lidar_config={"rays": 100})


def test_a_real_dropout_in_the_env_is_survived(env):
    """Turn the robot away from the satellite: the LiDAR sees nothing and the tracker coasts; turned
    back, the scans are used again and the prediction is on the target."""
    env.reset(seed=6)
    for _ in range(5):
        env.step(np.zeros(12))
    client = env.bullet_client
    position, quaternion = client.getBasePositionAndOrientation(env.robot_id)
    away = Rotation.from_euler("z", 180, degrees=True).as_quat()
    client.resetBasePositionAndOrientation(env.robot_id, position, away.tolist())
    for count in (1, 2):
        _, _, _, _, info = env.step(np.zeros(12))
        assert info["estimate_failed"] and "dropout" in info["estimate_error"]
        assert info["scan_points"] == 0 and info["dropouts"] == count
    client.resetBasePositionAndOrientation(env.robot_id, position, quaternion)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.zeros(12))
        assert not info["estimate_failed"], info["estimate_error"]
        assert info["scan_points"] >= env.sensor.config.min_returns and info["dropouts"] == 2
    truth = env.object.target_positions(info["time"] + env.dt).reshape(6)
    assert np.linalg.norm(obs["desired_goal"] - truth) < 0.01
