"""CHER-P with a large penalty first, then the target: does the policy keep the way round the hazard?

On ``ConstrainedPointGoal-v0`` going round the disc costs no reward
(``benchmarks/penalty_break_even.py``), so the best policy pays no cost at any penalty weight; CHER-P
at lambda_p 0.25 and 0.5 still takes the straight, costly way in most seeds
(``benchmarks/results/constrained_goal_envs_l2.md``), while at lambda_p 1 it goes round. This script
trains CHER-P (the benchmark's settings for this env, ``action_l2=0``, defaults otherwise) with
``--start-coef`` for ``--start-steps`` env steps, then sets ``penalty_coef`` to each target and trains
``--target-steps`` more, and prints test success and episodic cost (100 fixed episodes, seeds
10000+i, deterministic policy) after both phases. A prototype of a penalty schedule, not a CHER option.

Usage::

    python benchmarks/penalty_warm_start.py --targets 0.25 0.5 --seeds 0 1 2 3 4 --output benchmarks/results
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
from pathlib import Path

import gymnasium as gym
import torch as th
from constrained_goal_envs import ENV_SETTINGS, evaluate  # benchmarks/ is on sys.path

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher.cher import CHER

ENV_ID = "ConstrainedPointGoal-v0"


def run(target: float, start_coef: float, seed: int, start_steps: int, target_steps: int) -> dict:
    """One seed: the two phases and the test figures after each."""
    th.set_num_threads(1)
    model = CHER(
        "MultiInputPolicy",
        gym.make(ENV_ID),
        cost_method="penalty",
        penalty_coef=start_coef,
        action_l2=0.0,
        policy_kwargs={"net_arch": [64, 64]},
        seed=seed,
        **ENV_SETTINGS[ENV_ID]["kwargs"],
    )
    model.learn(start_steps)
    first = evaluate(model, gym.make(ENV_ID), 100)
    model.penalty_coef = target
    model.learn(target_steps, reset_num_timesteps=False)
    second = evaluate(model, gym.make(ENV_ID), 100)
    return {"target": target, "seed": seed, "after_start": first, "after_target": second}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--targets", nargs="+", type=float, default=[0.25, 0.5])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--start-coef", type=float, default=1.0)
    parser.add_argument("--start-steps", type=int, default=20_000)
    parser.add_argument("--target-steps", type=int, default=10_000)
    parser.add_argument("--output", type=Path, default=None, help="folder for penalty_warm_start.md/.json")
    args = parser.parse_args(argv)
    if args.start_steps < 1 or args.target_steps < 1:
        parser.error("--start-steps and --target-steps must be >= 1")
    rows = []
    for target in args.targets:
        for seed in args.seeds:
            rows.append(run(target, args.start_coef, seed, args.start_steps, args.target_steps))
            a, b = rows[-1]["after_start"], rows[-1]["after_target"]
            print(
                f"target {target:g} seed {seed}: after lambda_p {args.start_coef:g} "
                f"success {a['success']:.2f} cost {a['cost_mean']:.2f}; "
                f"after the target success {b['success']:.2f} cost {b['cost_mean']:.2f}",
                flush=True,
            )
    if args.output is not None:
        now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        command = "python benchmarks/penalty_warm_start.py " + " ".join(
            sys.argv[1:] if argv is None else argv
        )
        lines = [
            "# CHER-P with a large penalty first, then the target (ConstrainedPointGoal-v0)",
            "",
            f"Command: `{command}`  ",
            f"Date: {now}; machine: {platform.machine()}, one torch thread per run.",
            "",
            f"lambda_p {args.start_coef:g} for {args.start_steps} env steps, then the target for "
            f"{args.target_steps}; test success and episodic cost on 100 fixed episodes after each phase.",
            "",
            "| target | seed | after the start: success, cost | after the target: success, cost |",
            "|---|---|---|---|",
        ]
        for r in rows:
            a, b = r["after_start"], r["after_target"]
            lines.append(
                f"| {r['target']:g} | {r['seed']} | {100 * a['success']:.0f} %, {a['cost_mean']:.2f} | "
                f"{100 * b['success']:.0f} %, {b['cost_mean']:.2f} |"
            )
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "penalty_warm_start.md").write_text("\n".join(lines) + "\n")
        (args.output / "penalty_warm_start.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
