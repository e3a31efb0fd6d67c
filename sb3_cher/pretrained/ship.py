"""Copy a trained policy into the package with the record of how it was made.

Usage (after ``sb3-cher train``)::

    python -m sb3_cher.pretrained.ship --run logs/cher/SpaceRobotDualArm-v0_1 --name cher-p \
        --algo cher --env SpaceRobotDualArm-v0 --config zoo_configs/cher.yml --seed 0 \
        --command "sb3-cher train --algo cher ..."

The record (``NAME.json``) holds the command, config (and its SHA-256), seed, env steps and wall time
(read from the run's ``0.monitor.csv``), machine and date; ``sb3-cher eval`` results can be added
with ``--eval-json``.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import sys
from pathlib import Path

from sb3_cher.runs import read_run

FOLDER = Path(__file__).resolve().parent


def save_for_inference(algo: str, env_id: str, source: Path, destination: Path) -> None:
    """Save a copy of a model without its optimisers' moment estimates.

    Adam's two moment buffers per parameter are a third of a model file and are only needed to
    continue training exactly where it stopped (a run's own checkpoints keep them). The shipped copy
    keeps every network, target network, normaliser statistic and learned multiplier, so it predicts
    identically and can still be trained further (Adam then restarts its moment estimates).
    """
    import gymnasium as gym
    import torch as th

    from sb3_cher.zoo import algorithm_class

    env = gym.make(env_id)
    model = algorithm_class(algo).load(source, env=env, device="cpu")
    state_dicts, _ = model._get_torch_save_params()
    for name in state_dicts:
        obj = model
        for part in name.split("."):
            obj = getattr(obj, part)
        if isinstance(obj, th.optim.Optimizer):
            obj.state.clear()
    model.save(destination)
    env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", required=True, help="run folder of sb3-cher train (holds 0.monitor.csv)")
    parser.add_argument("--model", default=None, help="model .zip inside the run (default: <env>.zip)")
    parser.add_argument("--name", required=True)
    parser.add_argument("--algo", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--command", required=True, help="the exact training command")
    default_machine = f"{platform.machine()}, {os.cpu_count()} CPU cores (shared), no GPU"
    parser.add_argument("--machine", default=default_machine)
    parser.add_argument("--eval-json", default=None, help="output of sb3-cher eval --json to include")
    parser.add_argument("--notes", default="")
    parser.add_argument(
        "--continues", default=None, help="record (.json) of the run this one continued (--trained-agent)"
    )
    args = parser.parse_args(argv)

    run = Path(args.run)
    model = Path(args.model) if args.model else run / f"{args.env}.zip"
    if not model.is_file():
        raise SystemExit(f"no model file {model}")
    curves = read_run(run)
    steps = int(curves.episode_steps[-1]) if len(curves.episode_steps) else 0
    wall_min = float(curves.episode_wall_s[-1]) / 60 if len(curves.episode_wall_s) else float("nan")
    config_text = Path(args.config).read_bytes()
    record = {
        "kind": "policy",
        "name": args.name,
        "algo": args.algo,
        "env_id": args.env,
        "env_kwargs": {},
        "config": args.config,
        "config_sha256": hashlib.sha256(config_text).hexdigest(),
        "seed": args.seed,
        "command": args.command,
        "env_steps": steps,
        "wall_time_min": round(wall_min, 1),
        "machine": args.machine,
        "date": f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d}",
        "notes": args.notes,
        "summary": (
            f"{args.algo} on {args.env}, `{args.command}` ({steps} env steps, {wall_min:.0f} min on "
            f"{args.machine})"
        ),
    }
    if args.continues:
        with open(args.continues) as f:
            previous = json.load(f)
        previous.pop("evaluation", None)
        earlier = previous.pop("stages", [previous])
        record["stages"] = [
            *earlier,
            {k: record[k] for k in ("config", "seed", "command", "env_steps", "wall_time_min")},
        ]
        record["env_steps"] = sum(stage["env_steps"] for stage in record["stages"])
        record["wall_time_min"] = round(sum(stage["wall_time_min"] for stage in record["stages"]), 1)
        record["summary"] = (
            f"{args.algo} on {args.env} in {len(record['stages'])} stages ({record['env_steps']} env steps, "
            f"{record['wall_time_min']:.0f} min on {args.machine}); commands in the record"
        )
    if args.eval_json:
        with open(args.eval_json) as f:
            record["evaluation"] = json.load(f)["stats"]
    save_for_inference(args.algo, args.env, model, FOLDER / f"{args.name}.zip")
    (FOLDER / f"{args.name}.json").write_text(json.dumps(record, indent=2) + "\n")
    size_mb = (FOLDER / f"{args.name}.zip").stat().st_size / 2**20
    print(f"shipped {args.name}: {size_mb:.1f} MB, {steps} steps, {wall_min:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
