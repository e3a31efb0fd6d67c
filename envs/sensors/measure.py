"""Measure the tracking env's LiDAR: returns per scan over episodes, what a scan costs, what it covers.

Run ``python -m sb3_cher.envs.sensors.measure`` (``--help`` for the options); the figures in
``docs/envs/space_robot_tracking.md`` come from it. Each episode resets the env with its own seed (a new
spin axis, rate and initial angle) and scans the satellite at every control step of the episode with
the base at rest; the costs are wall-clock (and the scanning thread's CPU) times of the sensor's ``cast``
and wall-clock times of whole ``env.step`` calls in both scan modes (``rotation_source="true"``, so the
steps differ by the scan only). On a shared machine the CPU time is the steadier figure. The coverage
(:func:`coverage`) says how far each part of the satellite reaches from the boresight, how often it
leaves the field of view, and how many returns land on it.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from typing import Any

import numpy as np

from sb3_cher.envs.sensors.lidar import CULL_MARGIN


def _step_cost_ms(scan: str, steps: int, seed: int) -> float:
    from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

    env = SpaceRobotDualArmTrackingEnv(rotation_source="true", scan=scan, max_episode_steps=None)
    try:
        env.reset(seed=seed)
        action = np.zeros(12)
        start = time.perf_counter()
        for _ in range(steps):
            env.step(action)
        return (time.perf_counter() - start) / steps * 1e3
    finally:
        env.close()


def measure(episodes: int = 10, steps: int = 200, seed: int = 0) -> dict[str, Any]:
    """Returns per scan and costs (ms) of the default LiDAR in ``SpaceRobotDualArmTracking-v0``.

    :param episodes: episodes (seeds ``seed .. seed + episodes - 1``).
    :param steps: scans per episode (one per control step).
    :param seed: first seed.
    """
    from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

    if episodes < 1 or steps < 1:
        raise ValueError(f"episodes and steps must be positive, got {episodes} and {steps}")
    env = SpaceRobotDualArmTrackingEnv(rotation_source="true")
    returns, costs, cpu_costs = [], [], []
    try:
        sensor = env.sensor
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            base_position, base_orientation = env.robot.get_base_pose()
            for k in range(steps):
                orientation = env.object.orientation(k * env.dt)
                start, start_cpu = time.perf_counter(), time.thread_time()
                hits = sensor.cast(
                    base_position, base_orientation, env.object.center, orientation, env.np_random
                )
                costs.append(time.perf_counter() - start)
                cpu_costs.append(time.thread_time() - start_cpu)
                returns.append(len(hits.points))
        config = sensor.config
        summary = {
            "rays": sensor.num_rays,
            "grid": sensor.grid_shape,
            "resolution_deg": sensor.angular_resolution_deg,
            "min_returns": config.min_returns,
        }
    finally:
        env.close()
    returns_array = np.array(returns)
    costs_ms = np.array(costs) * 1e3
    summary.update(
        scans=len(returns),
        returns_percentiles={q: float(np.percentile(returns_array, q)) for q in (0, 5, 50, 95, 100)},
        dropouts=int(np.sum(returns_array < summary["min_returns"])),
        scan_ms_median=float(np.median(costs_ms)),
        scan_ms_mean=float(np.mean(costs_ms)),
        scan_cpu_ms_median=float(np.median(cpu_costs) * 1e3),
        step_ms_lidar=_step_cost_ms("lidar", steps, seed),
        step_ms_full_surface=_step_cost_ms("full_surface", steps, seed),
        load_average=os.getloadavg()[0],
    )
    return summary


#: The boxes of ``SpinningObject.satellite``, in its order.
SATELLITE_PARTS = ("bus", "boom +y", "plate +y", "boom -y", "plate -y", "antenna")


def coverage(episodes: int = 20, every: int = 4, steps: int = 200, seed: int = 0) -> dict[str, dict]:
    """Per part of the satellite: the largest ``|azimuth|`` and ``|elevation|`` (deg) of its corners
    about the default sensor's boresight, the share of poses with a corner out of view, and the mean
    returns per scan on it (noise-free scans), over every ``every``-th step of ``episodes`` episodes."""
    from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

    env = SpaceRobotDualArmTrackingEnv(rotation_source="true", lidar_config={"range_noise_std": 0.0})
    sensor, config = env.sensor, env.sensor.config
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    parts = {
        name: {"azimuth": 0.0, "elevation": 0.0, "out_of_view": 0, "returns": 0} for name in SATELLITE_PARTS
    }
    poses = 0
    try:
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            base_position, base_orientation = env.robot.get_base_pose()
            origin, rotation = sensor.world_pose(base_position, base_orientation)
            boxes = env.object.boxes
            for k in range(0, steps, every):
                orientation = env.object.orientation(k * env.dt)
                hits = sensor.cast(base_position, base_orientation, env.object.center, orientation)
                body = (hits.points - env.object.center) @ orientation
                inside = np.all(
                    np.abs(body[:, None, :] - boxes[None, :, :3]) <= boxes[None, :, 3:] + CULL_MARGIN, axis=2
                )
                # Each hit lies on the surface of one box (Bullet rounds box edges by less than CULL_MARGIN).
                owner = np.argmax(inside, axis=1)
                for index, name in enumerate(SATELLITE_PARTS):
                    local = (
                        env.object.center
                        + (boxes[index, :3] + corners * boxes[index, 3:]) @ orientation.T
                        - origin
                    ) @ rotation
                    azimuth = np.degrees(np.abs(np.arctan2(local[:, 1], local[:, 0])))
                    elevation = np.degrees(
                        np.abs(np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1])))
                    )
                    part = parts[name]
                    part["azimuth"] = max(part["azimuth"], float(azimuth.max()))
                    part["elevation"] = max(part["elevation"], float(elevation.max()))
                    part["out_of_view"] += bool(
                        np.any(azimuth > config.horizontal_fov_deg / 2)
                        or np.any(elevation > config.vertical_fov_deg / 2)
                    )
                    part["returns"] += int(np.sum(owner == index))
                poses += 1
    finally:
        env.close()
    for part in parts.values():
        part["returns"] /= poses
    return {"poses": poses, "parts": parts}


def figure(path: str, seed: int = 0, times: tuple[float, ...] = (0.0, 0.6, 1.2)) -> None:
    """Write a PNG of the default LiDAR's scans (coloured by part) over the full-surface samples
    (grey) at ``times`` (s) of episode ``seed``, seen from above and behind the sensor."""
    from sb3_cher.common.figures import pyplot, save_figure
    from sb3_cher.envs.tracking_env import SpaceRobotDualArmTrackingEnv

    plt = pyplot()
    env = SpaceRobotDualArmTrackingEnv(rotation_source="true")
    try:
        env.reset(seed=seed)
        base_position, base_orientation = env.robot.get_base_pose()
        boxes = env.object.boxes
        colours = ("tab:grey", "tab:green", "tab:blue", "tab:olive", "tab:purple", "tab:orange")
        fig = plt.figure(figsize=(4.2 * len(times), 4.2))
        for column, t in enumerate(times):
            orientation = env.object.orientation(t)
            hits = env.sensor.cast(
                base_position, base_orientation, env.object.center, orientation, env.np_random
            )
            surface = env.object.sample_surface(t, 3000, rng=np.random.default_rng(0))[:, :3]
            body = (hits.points - env.object.center) @ orientation
            distance = np.abs(body[:, None, :] - boxes[None, :, :3]) - boxes[None, :, 3:]
            owner = np.argmin(np.max(distance, axis=2), axis=1)  # the box whose surface is nearest
            axes = fig.add_subplot(1, len(times), column + 1, projection="3d")
            axes.scatter(*surface.T, s=0.3, c="0.8", alpha=0.5)
            for index in range(len(SATELLITE_PARTS)):
                chosen = hits.points[owner == index]
                if len(chosen):
                    axes.scatter(*chosen.T, s=3, c=colours[index])
            axes.scatter(*hits.sensor_position, s=40, c="red", marker="^")
            axes.view_init(elev=25, azim=200)
            axes.set_title(f"t = {t:.1f} s: {len(hits.points)} returns", fontsize=9)
            axes.set_box_aspect((1, 1.6, 1))
            axes.set_xlabel("x (m)", fontsize=7)
            axes.set_ylabel("y (m)", fontsize=7)
            axes.set_zlabel("z (m)", fontsize=7)
            axes.tick_params(labelsize=6)
            if column == 0:  # one legend for every part, seen in this scan or not
                handles = [
                    plt.Line2D([], [], marker="o", linestyle="", color=colour, markersize=3, label=name)
                    for name, colour in zip(SATELLITE_PARTS, colours)
                ]
                handles.append(plt.Line2D([], [], marker="^", linestyle="", color="red", label="sensor"))
                axes.legend(handles=handles, fontsize=6, loc="upper left")
    finally:
        env.close()
    save_figure(
        fig, path, title=f"LiDAR scans of the spinning satellite (episode seed {seed}); grey: whole surface"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10, help="episodes (one seed each)")
    parser.add_argument("--steps", type=int, default=200, help="scans per episode")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--figure", default=None, help="also write a PNG of three scans to this path")
    args = parser.parse_args(argv)
    if args.figure is not None:
        figure(args.figure, seed=args.seed)
        print(f"figure written to {args.figure}")
    result = measure(args.episodes, args.steps, args.seed)
    print(
        f"rays per scan: {result['rays']} (grid {result['grid'][0]} x {result['grid'][1]}, "
        f"{result['resolution_deg']:.2f} deg)"
    )
    percentiles = ", ".join(f"p{q} {v:.0f}" for q, v in result["returns_percentiles"].items())
    print(f"returns per scan over {result['scans']} scans: {percentiles}")
    print(f"dropouts (fewer than {result['min_returns']} returns): {result['dropouts']}")
    print(
        f"scan cost: median {result['scan_ms_median']:.2f} ms, mean {result['scan_ms_mean']:.2f} ms (wall); "
        f"median {result['scan_cpu_ms_median']:.2f} ms of CPU time"
    )
    print(
        f"env.step: {result['step_ms_lidar']:.2f} ms (lidar), {result['step_ms_full_surface']:.2f} ms "
        f"(full_surface); 1-min load average {result['load_average']:.2f}"
    )
    seen = coverage(seed=args.seed)
    print(
        f"coverage over {seen['poses']} poses (every 4th step of 20 episodes), corners about the boresight:"
    )
    for name, part in seen["parts"].items():
        print(
            f"  {name}: |azimuth| <= {part['azimuth']:.1f} deg, |elevation| <= {part['elevation']:.1f} deg, "
            f"a corner out of view in {part['out_of_view']} poses, {part['returns']:.1f} returns per scan"
        )


if __name__ == "__main__":
    main()
