"""Training speed of CHER against torch's thread count (``sb3-cher train --num-threads``).

A CHER run alternates two kinds of work: env steps, each choosing one action (a batch-1 actor pass),
and gradient updates on batches of 256. Each setting trains a fresh CHER on the dual arm with the
15-minute recipe's settings (``zoo_configs/cher_fast_explore.yml``: networks 3 x 256 with a separate
cost network, batch 256, 40 updates every 2 episodes of 100 steps, random starts), fills
``--warmup-steps`` untimed (random actions before ``learning_starts``), then times ``learn`` over
``--steps`` more env steps. Settings:

- ``1 thread``: ``torch.set_num_threads(1)`` (``sb3-cher train --num-threads 1``);
- ``N threads``: ``torch.set_num_threads(N)``.

Run it on an otherwise idle machine to choose the setting of a single run, and beside the work a run
will share the machine with (e.g. a second seed) to choose it for that case.

Rounds alternate between the settings so that a shared machine slows all of them alike; the median
round is reported, with its ratio to ``1 thread`` of the same rounds.

Usage::

    python benchmarks/training_threads.py --threads 2 --rounds 3 \\
        --output benchmarks/results/training_threads.md
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from constrained_goal_envs import code_version  # noqa: E402  (the benchmarks' commit stamp)

import sb3_cher  # noqa: F401, E402  (registers the environments)
from sb3_cher import CHER  # noqa: E402


def recipe_model(env_id: str, warmup_steps: int, seed: int) -> CHER:
    """CHER with the 15-minute recipe's settings (``zoo_configs/cher_fast_explore.yml``, written out here:
    rl_zoo3's own preprocessing turns the file's entries into these arguments during ``sb3-cher train``)."""
    env = gym.make(env_id, random_start=True)
    return CHER(
        "MultiInputPolicy",
        env,
        buffer_size=1_000_000,
        learning_starts=warmup_steps,
        batch_size=256,
        learning_rate=1e-3,
        gamma=0.98,
        tau=0.05,
        train_freq=(2, "episode"),
        gradient_steps=40,
        cost_method="penalty",
        penalty_coef=0.5,
        penalty_ramp_success=None,
        penalty_warm_start=None,
        action_l2=1.0,
        policy_kwargs=dict(net_arch=[256, 256, 256], share_cost_trunk=False),
        seed=seed,
    )


def time_setting(env_id: str, threads: int, args: argparse.Namespace) -> float:
    """Env steps per second of ``learn`` over ``args.steps`` steps after an untimed warm-up."""
    th.set_num_threads(threads)
    model = recipe_model(env_id, args.warmup_steps, args.seed)
    model.learn(args.warmup_steps)
    start = time.perf_counter()
    model.learn(args.steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    model.get_env().close()
    return args.steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="SpaceRobotDualArm-v0", help="goal environment ID with info['cost']")
    parser.add_argument("--threads", type=int, default=2, help="N: the threads of the multi-thread settings")
    parser.add_argument("--warmup-steps", type=int, default=2_000, help="untimed steps (learning_starts)")
    parser.add_argument("--steps", type=int, default=6_000, help="timed env steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (median reported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default=None, help="write a Markdown report to this file")
    args = parser.parse_args()
    if args.threads < 2:
        parser.error("--threads must be >= 2 (the 1-thread setting is the baseline)")
    settings = {"1 thread": 1, f"{args.threads} threads": args.threads}
    rates: dict[str, list[float]] = {name: [] for name in settings}
    for round_index in range(args.rounds):
        for name, threads in settings.items():
            rate = time_setting(args.env, threads, args)
            rates[name].append(rate)
            print(f"round {round_index + 1}: {name}: {rate:.1f} env steps/s", flush=True)
    baseline = statistics.median(rates["1 thread"])
    command = (
        f"python benchmarks/training_threads.py --env {args.env} --threads {args.threads} --warmup-steps "
        f"{args.warmup_steps} --steps {args.steps} --rounds {args.rounds} --seed {args.seed}"
    )
    lines = [
        "# Training speed against torch's thread count",
        "",
        f"Command: `{command}`",
        "",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC. Code: {code_version()}. "
        f"Machine: {os.cpu_count()} CPUs ({platform.machine()}), no GPU, torch {th.__version__}.",
        "",
        f"Setting: CHER on {args.env} with the 15-minute recipe's settings "
        "(zoo_configs/cher_fast_explore.yml: 3 x 256 networks and a separate cost network, batch 256, "
        "40 updates per 2 episodes of 100 steps, "
        f"random starts); {args.warmup_steps} untimed steps, then `learn` timed over {args.steps} env steps "
        "(collection and updates), a fresh model per round; rounds alternate between the settings.",
        "",
        "| setting | env steps/s (median) | all rounds | ratio to 1 thread |",
        "|---|---|---|---|",
    ]
    for name, values in rates.items():
        median = statistics.median(values)
        lines.append(
            f"| {name} | {median:.1f} | {', '.join(f'{v:.1f}' for v in values)} | {median / baseline:.2f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.output:
        with open(args.output, "w") as handle:
            handle.write(text)


if __name__ == "__main__":
    main()
