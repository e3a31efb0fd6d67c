"""Sample the goal workspace of ``SpaceRobotDualArm-v0``: bounding boxes and a scatter plot.

Usage (writes the figure of the docs and prints the table)::

    python -m sb3_cher.envs.workspace --n-goals 1000 --output docs/envs/space_robot_workspace.png
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from sb3_cher.envs.robots.dual_ur5 import BASE_SIDE
from sb3_cher.envs.space_robot_env import SpaceRobotDualArmEnv


def sample_goals(n_goals: int, seed: int = 0, **env_kwargs: Any) -> np.ndarray:
    """Draw ``n_goals`` goal pairs with the env's own sampler; returns (n_goals, 2, 3) in m.

    :param n_goals: number of goal pairs.
    :param seed: seed of the generator.
    :param env_kwargs: constructor arguments of :class:`SpaceRobotDualArmEnv` (e.g. ``goal_joint_range``).
    """
    if n_goals < 1:
        raise ValueError(f"n_goals must be positive, got {n_goals}")
    env = SpaceRobotDualArmEnv(**env_kwargs)
    rng = np.random.default_rng(seed)
    goals = np.array([env.task.sample_goal(rng).reshape(2, 3) for _ in range(n_goals)])
    env.close()
    return goals


def bounding_boxes(goals: np.ndarray) -> list[dict[str, np.ndarray]]:
    """Per-arm min, max and extent (m) of (n, 2, 3) goals."""
    return [
        {
            "min": goals[:, arm].min(axis=0),
            "max": goals[:, arm].max(axis=0),
            "extent": np.ptp(goals[:, arm], axis=0),
        }
        for arm in range(2)
    ]


def markdown_table(goals: np.ndarray) -> str:
    """The workspace bounding boxes as a Markdown table."""
    rows = ["| arm | x range (m) | y range (m) | z range (m) | extent x, y, z (m) |", "|---|---|---|---|---|"]
    for name, box in zip(("left", "right"), bounding_boxes(goals)):
        ranges = " | ".join(f"{lo:+.3f} .. {hi:+.3f}" for lo, hi in zip(box["min"], box["max"]))
        rows.append(f"| {name} | {ranges} | {', '.join(f'{e:.3f}' for e in box['extent'])} |")
    return "\n".join(rows)


def plot(goals: np.ndarray, start_tips: np.ndarray, path: str) -> None:
    """Scatter the goals in top (x-y) and front (y-z) views with the base outline and start tips."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    half = BASE_SIDE / 2
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    views = [(0, 1, "x (m)", "y (m)", "top view"), (1, 2, "y (m)", "z (m)", "front view (from +x)")]
    for ax, (i, j, xlabel, ylabel, title) in zip(axes, views):
        ax.add_patch(plt.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, color="goldenrod", lw=2))
        for arm, colour, name in ((0, "tab:red", "left-arm goals"), (1, "tab:green", "right-arm goals")):
            ax.scatter(goals[:, arm, i], goals[:, arm, j], s=3, alpha=0.4, color=colour, label=name)
            ax.plot(start_tips[arm, i], start_tips[arm, j], "k*", ms=12)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", markerscale=4, fontsize=8)
    fig.suptitle(f"{len(goals)} sampled goals per arm (base outline in gold, start tool tips as stars)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description="Sample and plot the goal workspace of SpaceRobotDualArm-v0")
    parser.add_argument("--n-goals", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--goal-joint-range", type=float, default=0.6)
    parser.add_argument("--output", type=str, default=None, help="PNG path for the scatter plot")
    args = parser.parse_args()
    goals = sample_goals(args.n_goals, args.seed, goal_joint_range=args.goal_joint_range)
    env = SpaceRobotDualArmEnv()
    start_tips, _ = env.robot.tip_positions_at(env.nominal_joint_angles)
    env.close()
    print(markdown_table(goals))
    distances = np.linalg.norm(goals - start_tips[None], axis=-1)
    print(
        "goal distance from the start tip (m): "
        + "; ".join(
            f"{name} mean {d.mean():.3f}, median {np.median(d):.3f}, max {d.max():.3f}"
            for name, d in zip(("left", "right"), distances.T)
        )
    )
    if args.output:
        plot(goals, start_tips, args.output)
        print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
