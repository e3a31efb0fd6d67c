"""Gradient updates per second of CHER next to Stable-Baselines3's TD3 / DDPG with the same networks.

Both algorithms get the paper's networks (3 hidden layers of 256, ReLU), batch 256, a hindsight
replay buffer (``future``, 4 relabelled goals) filled with the same number of random-action steps
of the same environment, and are timed on ``model.train(gradient_steps=N)``: sampling, target
computation, critic and actor steps, soft updates. CHER does strictly more work (a cost critic and
its target, the cost relabelling, observation normalisation); the rounds alternate between the
algorithms so that a shared, busy machine slows all of them alike, and the median round is reported.

Usage::

    python benchmarks/update_throughput.py --env SpaceRobotDualArm-v0 --updates 100 --rounds 5 \\
        --output benchmarks/results/update_throughput.md
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import torch as th
from stable_baselines3 import DDPG, TD3, HerReplayBuffer

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher import CHER

NET_ARCH = [256, 256, 256]


def build_models(env_id: str, warmup_steps: int, seed: int) -> dict[str, object]:
    """Create each model and fill its replay buffer with ``warmup_steps`` random-action steps."""
    common = dict(
        buffer_size=max(10 * warmup_steps, 10_000),
        learning_starts=warmup_steps,
        batch_size=256,
        seed=seed,
        verbose=0,
    )
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4))

    def sb3(algorithm: type) -> Callable[[], object]:
        return lambda: algorithm(
            "MultiInputPolicy", gym.make(env_id), policy_kwargs=dict(net_arch=NET_ARCH), **her, **common
        )

    def cher(mode: str, share_cost_trunk: bool) -> Callable[[], object]:
        policy_kwargs = dict(net_arch=NET_ARCH, share_cost_trunk=share_cost_trunk)
        return lambda: CHER(
            "MultiInputPolicy", gym.make(env_id), mode=mode, policy_kwargs=policy_kwargs, **common
        )

    builders: dict[str, Callable[[], object]] = {
        "SB3 TD3 (2 critics)": sb3(TD3),
        "CHER-P td3 (default: cost heads on the 2 reward trunks)": cher("td3", True),
        "CHER-P td3 (2 reward + 1 separate cost network, the paper's)": cher("td3", False),
        "SB3 DDPG (1 critic)": sb3(DDPG),
        "CHER-P ddpg (default: cost head on the reward trunk)": cher("ddpg", True),
        "CHER-P ddpg (1 reward + 1 separate cost network, the paper's)": cher("ddpg", False),
    }
    models = {}
    for name, build in builders.items():
        model = build()
        # learning_starts == total steps: the buffer fills with random actions, no update yet
        model.learn(warmup_steps)
        models[name] = model
    return models


def time_updates(model, n_updates: int) -> float:
    """Wall-clock updates per second of ``model.train(n_updates)``."""
    start = time.perf_counter()
    model.train(gradient_steps=n_updates, batch_size=256)
    return n_updates / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="SpaceRobotDualArm-v0", help="goal environment ID with info['cost']")
    parser.add_argument("--warmup-steps", type=int, default=1_000, help="random steps in each replay buffer")
    parser.add_argument("--updates", type=int, default=100, help="gradient updates per timed round")
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds per algorithm (median reported)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default=None, help="write a Markdown report to this file")
    args = parser.parse_args()
    if args.threads > 0:
        th.set_num_threads(args.threads)

    models = build_models(args.env, args.warmup_steps, args.seed)
    for model in models.values():  # warm-up round, not timed (allocator, lazy init)
        time_updates(model, 10)
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            rates[name].append(time_updates(model, args.updates))
    medians = {name: statistics.median(values) for name, values in rates.items()}

    td3_rate, ddpg_rate = medians["SB3 TD3 (2 critics)"], medians["SB3 DDPG (1 critic)"]
    lines = [
        "| algorithm | updates/s (median) | all rounds | ratio to SB3 baseline |",
        "|---|---|---|---|",
    ]
    for name, median in medians.items():
        baseline = ddpg_rate if "ddpg" in name.lower() else td3_rate
        rounds = ", ".join(f"{value:.1f}" for value in rates[name])
        lines.append(f"| {name} | {median:.1f} | {rounds} | {median / baseline:.2f} |")
    table = "\n".join(lines)
    command = (
        f"python benchmarks/update_throughput.py --env {args.env} --warmup-steps {args.warmup_steps} "
        f"--updates {args.updates} --rounds {args.rounds}"
        + (f" --threads {args.threads}" if args.threads else "")
    )
    header = (
        f"env {args.env}, batch 256, networks {NET_ARCH} (actor and critics), HER future k=4, "
        f"torch {th.__version__} with {th.get_num_threads()} threads, "
        f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()})"
    )
    print(header)
    print(table)
    if args.output:
        now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        with open(args.output, "w") as report:
            report.write("# Update throughput: CHER vs Stable-Baselines3 TD3 / DDPG\n\n")
            report.write(f"Command: `{command}`\n\n")
            report.write(
                f"Date: {now}. Machine: {os.cpu_count()}-core CPU, shared with other jobs, no GPU.\n\n"
            )
            report.write(f"Setting: {header}.\n\n")
            report.write(
                "Each round times `model.train(gradient_steps=N)` (sampling, targets, critic and actor "
                "steps, soft updates); rounds alternate between the algorithms. The ratio compares "
                "with the SB3 algorithm of the same family (TD3 or DDPG).\n\n"
            )
            report.write(table + "\n")
        print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
