"""Time to solve SpaceRobotDualArm-v0: CHER-P against SB3's TD3 + HerReplayBuffer.

Both algorithms train at the same time (one torch thread each, so they share the machine alike) with
``sb3-cher train`` from their committed configs (``zoo_configs/cher.yml`` and
``zoo_configs/td3_her.yml``: rl-zoo's usual HER settings with the same network), evaluated every
``--eval-freq`` steps on ``--eval-episodes`` episodes at the paper's 0.05 m success test. A run stops
when its evaluation success first reaches ``--target`` or at ``--budget-minutes``. The script prints,
for each, the env steps and wall-clock seconds to the target and their ratio, and writes the learning
curves (success and e1/e2 against env steps and against wall-clock) as PNG and the raw numbers as CSV.

Usage::

    python benchmarks/time_to_solve.py --budget-minutes 60 --output benchmarks/results
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from sb3_cher.runs import plot_learning_curves, read_run

REPO = Path(__file__).resolve().parents[1]
RUNS = {
    "CHER-P": ("cher", "zoo_configs/cher.yml"),
    "TD3+HER (rl-zoo)": ("td3", "zoo_configs/td3_her.yml"),
}


def launch(name: str, algo: str, conf: str, args: argparse.Namespace, log_root: Path) -> subprocess.Popen:
    cmd = [
        sys.executable, "-m", "sb3_cher.cli", "train", "--algo", algo, "--env", args.env,
        "--conf-file", str(REPO / conf), "--seed", str(args.seed), "-f", str(log_root),
        "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
        "--eval-env-kwargs", "distance_threshold:0.05", "--num-threads", "1", "-n", str(args.max_steps),
    ]  # fmt: skip
    log = open(log_root / f"{algo}.log", "w")
    print(f"[{name}] {' '.join(cmd)}")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)


def run_dir(log_root: Path, algo: str, env_id: str) -> Path:
    return log_root / algo / f"{env_id}_1"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="SpaceRobotDualArm-v0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", type=float, default=0.9)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=300_000)
    parser.add_argument("--budget-minutes", type=float, default=60.0)
    parser.add_argument("--log-root", default="logs/time_to_solve")
    parser.add_argument("--output", default="benchmarks/results")
    args = parser.parse_args()

    log_root = (REPO / args.log_root).resolve()
    log_root.mkdir(parents=True, exist_ok=True)
    output = (REPO / args.output).resolve()
    output.mkdir(parents=True, exist_ok=True)
    start = time.time()
    procs = {name: launch(name, algo, conf, args, log_root) for name, (algo, conf) in RUNS.items()}
    solved: dict[str, tuple[float, float] | None] = dict.fromkeys(RUNS)
    while any(p.poll() is None for p in procs.values()):
        time.sleep(10)
        for name, (algo, _) in RUNS.items():
            if procs[name].poll() is not None or solved[name]:
                continue
            try:
                hit = read_run(run_dir(log_root, algo, args.env)).first_reaching(args.target)
            except (FileNotFoundError, KeyError, ValueError):
                continue
            if hit:
                solved[name] = hit
                print(f"[{name}] reached {args.target:.0%} at {hit[0]:.0f} steps, {hit[1] / 60:.1f} min")
                procs[name].terminate()
        if time.time() - start > args.budget_minutes * 60:
            print(f"budget of {args.budget_minutes} min spent: stopping the runs still going")
            for p in procs.values():
                if p.poll() is None:
                    p.terminate()
        elapsed = (time.time() - start) / 60
        print(
            f"  {elapsed:5.1f} min: "
            + ", ".join(f"{n}: {'solved' if solved[n] else 'running'}" for n in RUNS)
        )
    for p in procs.values():
        p.wait()

    curves = {name: read_run(run_dir(log_root, algo, args.env)) for name, (algo, _) in RUNS.items()}
    with open(output / "time_to_solve.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["run", "eval_env_steps", "wall_s", "success_rate"])
        for name, c in curves.items():
            for steps, wall, success in zip(c.eval_steps, c.wall_time_at(c.eval_steps), c.eval_success):
                writer.writerow([name, int(steps), f"{wall:.1f}", f"{success:.3f}"])
    plot_learning_curves(curves, output / "time_to_solve.png", title="SpaceRobotDualArm-v0: time to solve")

    lines = [
        f"# Time to solve SpaceRobotDualArm-v0 (eval success >= {args.target:.0%} at 0.05 m)",
        "",
        f"Command: `python benchmarks/time_to_solve.py {' '.join(sys.argv[1:])}`  ",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
        f"machine: {platform.machine()}, {os.cpu_count()} cores (shared), "
        "both runs at the same time, one torch thread each.",
        "",
        "| run | env steps to target | wall-clock to target | last eval success |",
        "|---|---|---|---|",
    ]
    for name, c in curves.items():
        hit = c.first_reaching(args.target)
        last = f"{c.eval_success[-1]:.2f}" if len(c.eval_success) else "n/a"
        cells = (f"{hit[0]:.0f}", f"{hit[1] / 60:.1f} min") if hit else ("not reached", "not reached")
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {last} |")
    cher, base = (curves[n].first_reaching(args.target) for n in RUNS)
    if cher and base:
        lines += [
            "",
            f"Wall-clock ratio CHER-P / TD3+HER: **{cher[1] / base[1]:.2f}**; "
            f"env-step ratio {cher[0] / base[0]:.2f}.",
        ]
    elif cher:
        lines += [
            "",
            f"TD3+HER did not reach the target within the budget; CHER-P did in {cher[1] / 60:.1f} min.",
        ]
    lines += ["", "Curves: `time_to_solve.png`; raw numbers: `time_to_solve.csv`."]
    (output / "time_to_solve.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
