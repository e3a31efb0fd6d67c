"""Env steps per second of SpaceRobotDualArm-v0 next to the raw PyBullet ceiling, measured in one run.

The ceiling is the same number of ``stepSimulation`` calls (12 per env step) on the same robot with
nothing else: once replaying the same random joint-speed commands (one raw
``setJointMotorControlArray`` per env step, so that the physics does the same work as in the env;
the ratios use this one), once with the motors holding the reset pose. Rates are given per second
of this process's CPU time (``time.process_time``: unaffected by other jobs on a shared machine)
and per second of wall time. Usage::

    python benchmarks/env_throughput.py --steps 2000 --repeats 5 --output benchmarks/results/env_throughput.md
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pybullet

import sb3_cher  # noqa: F401  (registers the IDs)


def timed(run: Callable[[], int]) -> tuple[float, float]:
    """(steps per CPU second, steps per wall second) of ``run``, which returns its step count."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    n_steps = run()
    return n_steps / (time.process_time() - cpu0), n_steps / (time.perf_counter() - wall0)


def env_rate(env_id: str, n_steps: int, seed: int = 0) -> tuple[float, float]:
    """Random actions through ``gym.make(env_id)``, resetting when the TimeLimit truncates."""
    env = gym.make(env_id)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(n_steps, 12)).astype(np.float32)
    env.reset(seed=seed)

    def run() -> int:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return n_steps

    rates = timed(run)
    env.close()
    return rates


def raw_ceiling(n_steps: int, moving: bool, seed: int = 0) -> tuple[float, float]:
    """Env-step equivalents per second of bare ``stepSimulation`` calls on the same robot.

    :param moving: replay the same random joint-speed commands as :func:`env_rate`; otherwise the
        motors hold the reset pose and nothing but ``stepSimulation`` is called.
    """
    env = gym.make("SpaceRobotDualArm-v0")
    env.reset(seed=seed)
    unwrapped = env.unwrapped
    client, robot = unwrapped.bullet_client, unwrapped.robot
    speeds = np.random.default_rng(seed).uniform(-1, 1, size=(n_steps, 12)) * unwrapped._max_speeds
    joints, forces = robot.joint_indices.tolist(), robot.joint_torque_limits.tolist()
    step_simulation, substeps = client.stepSimulation, unwrapped.sim.substeps
    episode = env.spec.max_episode_steps  # the TimeLimit's length

    def run() -> int:
        for i in range(n_steps):
            if moving:
                if i % episode == 0:  # the env resets its pose every episode: same range of motion
                    robot.set_joint_angles(unwrapped.nominal_joint_angles)
                client.setJointMotorControlArray(
                    robot.robot_id,
                    joints,
                    pybullet.VELOCITY_CONTROL,
                    targetVelocities=speeds[i].tolist(),
                    forces=forces,
                )
            for _ in range(substeps):
                step_simulation()
        return n_steps

    rates = timed(run)
    env.close()
    return rates


LABELS = {
    "ceiling": "raw ceiling, same motion (1 motor call + 12 stepSimulation)",
    "ceiling_at_rest": "raw ceiling, motors holding the reset pose (12 stepSimulation)",
    "sparse": "SpaceRobotDualArm-v0, random actions, resets every 100 steps",
    "dense": "SpaceRobotDualArmDense-v0, random actions, resets every 100 steps",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="alternating repetitions (median kept)")
    parser.add_argument("--output", type=str, default=None, help="write a Markdown result file here")
    args = parser.parse_args()

    cpu: dict[str, list[float]] = {key: [] for key in LABELS}
    wall: dict[str, list[float]] = {key: [] for key in LABELS}
    for _ in range(args.repeats):
        # alternate the measurements so that changing load hits all of them alike
        for key, measure in (
            ("ceiling", lambda: raw_ceiling(args.steps, moving=True)),
            ("ceiling_at_rest", lambda: raw_ceiling(args.steps, moving=False)),
            ("sparse", lambda: env_rate("SpaceRobotDualArm-v0", args.steps)),
            ("dense", lambda: env_rate("SpaceRobotDualArmDense-v0", args.steps)),
        ):
            cpu_rate, wall_rate = measure()
            cpu[key].append(cpu_rate)
            wall[key].append(wall_rate)
    median_cpu = {key: float(np.median(values)) for key, values in cpu.items()}
    median_wall = {key: float(np.median(values)) for key, values in wall.items()}
    lines = [f"{'':66s} {'per CPU s':>10s} {'per wall s':>11s}  ratio (CPU)"]
    for key, label in LABELS.items():
        ratio = "" if key.startswith("ceiling") else f"  {median_cpu[key] / median_cpu['ceiling']:.2f}"
        lines.append(f"{label:66s} {median_cpu[key]:10.0f} {median_wall[key]:11.0f}{ratio}")
    print("\n".join(lines))
    if args.output:
        machine = f"{platform.machine()}, {os.cpu_count()} cores shared with other jobs"
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        text = [
            "# SpaceRobotDualArm-v0 throughput",
            "",
            f"Command: `python benchmarks/env_throughput.py --steps {args.steps} --repeats {args.repeats}`",
            f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC. Machine: {machine}"
            f" (load average at the end {load}), Python {platform.python_version()}.",
            "",
            "Single process, 20 Hz control, 240 Hz physics (12 substeps). Steps per second (median of the",
            "alternating repetitions), per second of this process's CPU time and per second of wall time;",
            "the ratio is env / same-motion ceiling in CPU time. The ceilings are the same number of",
            "`stepSimulation` calls on the same robot with nothing else, once replaying the same random",
            "joint-speed commands (so the physics does the same work), once with the motors holding the",
            "reset pose.",
            "",
            "```",
            *lines,
            "```",
            "",
            "All runs, steps per CPU second: "
            + "; ".join(f"{k}: " + ", ".join(f"{v:.0f}" for v in vals) for k, vals in cpu.items()),
            "",
        ]
        with open(args.output, "w") as handle:
            handle.write("\n".join(text))


if __name__ == "__main__":
    main()
