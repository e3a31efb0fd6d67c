"""The ``sb3-cher`` command line.

Sub-commands:

- ``train``: rl-zoo training (``rl_zoo3.train``) with CHER registered; all rl_zoo3 options work.
- ``eval``: the paper's Table 1 columns for a model file, a shipped model or a controller.
- ``train-pose``: train the PointNet pose estimator.
- ``experiment``: the paper's experiments.
- ``demo``: the main job, the capture scenario with the shipped models.
- ``list-pretrained``: what the package ships and how each model was made.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym

import sb3_cher  # noqa: F401  (registers the envs)


def parse_env_kwargs(items: Sequence[str] | None) -> dict[str, Any]:
    """Parse ``key:value`` pairs (values as Python literals, else strings), as rl_zoo3's ``--env-kwargs``."""
    kwargs: dict[str, Any] = {}
    for item in items or []:
        if ":" not in item:
            raise ValueError(f"env kwarg {item!r} is not of the form key:value")
        key, raw = item.split(":", 1)
        try:
            kwargs[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            kwargs[key] = raw
    return kwargs


def check_env_id(env_id: str) -> None:
    """Raise a ``ValueError`` naming the close matches when ``env_id`` is not registered."""
    if env_id not in gym.registry:
        import difflib

        close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
        ours = sorted(e for e in gym.registry if e.startswith(("SpaceRobot", "ConstrainedPoint")))
        raise ValueError(f"unknown env ID {env_id!r}; close matches: {close}; sb3-cher envs: {ours}")


def train_main(argv: Sequence[str]) -> int:
    """Validate the algorithm, env ID and config keys, then hand over to ``rl_zoo3.train``."""
    from sb3_cher.zoo import algorithm_class, register_with_zoo, validate_zoo_config

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", default="cher")
    pre.add_argument("--env", default="SpaceRobotDualArm-v0")
    pre.add_argument("-conf", "--conf-file", default=None)
    known, _ = pre.parse_known_args(argv)
    register_with_zoo()
    algorithm_class(known.algo)
    check_env_id(known.env)
    if known.conf_file is not None:
        if not os.path.isfile(known.conf_file):
            raise ValueError(f"config file {known.conf_file!r} does not exist")
        validate_zoo_config(known.conf_file, known.algo, known.env)
    argv = list(argv)
    if "--algo" not in argv:
        argv = ["--algo", known.algo, *argv]
    if "--env" not in argv:
        argv = ["--env", known.env, *argv]
    import rl_zoo3.train

    sys.argv = ["sb3-cher train", *argv]
    rl_zoo3.train.train()
    return 0


def load_policy(model: str, algo: str, env_id: str, env_kwargs: dict[str, Any]):
    """Return a ``predict``-able policy for a model path, a shipped model name or a controller name."""
    from sb3_cher.pretrained import list_pretrained, load_pretrained
    from sb3_cher.zoo import algorithm_class

    if model in CONTROLLERS:
        return CONTROLLERS[model](gym.make(env_id, **env_kwargs))
    env = gym.make(env_id, **env_kwargs)
    if model in list_pretrained():
        return load_pretrained(model, env=env)
    if os.path.isfile(model) or os.path.isfile(model + ".zip"):
        return algorithm_class(algo).load(model, env=env)
    raise ValueError(
        f"--model {model!r} is neither a model file, a shipped model {sorted(list_pretrained())} "
        f"nor a controller {sorted(CONTROLLERS)}"
    )


def _jacobian_controller(env: gym.Env):
    from sb3_cher.controllers import JacobianController

    return JacobianController(env)


#: Model-based controllers accepted in place of a model by ``eval`` and the experiments.
CONTROLLERS: dict[str, Callable[[gym.Env], Any]] = {"jacobian": _jacobian_controller}


def eval_main(argv: Sequence[str]) -> int:
    from sb3_cher.evaluation import evaluate

    parser = argparse.ArgumentParser(prog="sb3-cher eval", description=__doc__)
    parser.add_argument("--model", required=True, help="model .zip, shipped model name or controller name")
    parser.add_argument("--algo", default="cher", help="algorithm of a model file (zoo name)")
    parser.add_argument("--env", default="SpaceRobotDualArm-v0")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10_000, help="seed of the first test episode")
    parser.add_argument("--env-kwargs", nargs="*", default=None, help="key:value env options")
    parser.add_argument("--json", default=None, help="write per-episode results and stats as JSON")
    parser.add_argument("--csv", default=None, help="write per-episode results as CSV")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    check_env_id(args.env)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    policy = load_policy(args.model, args.algo, args.env, env_kwargs)
    summary = evaluate(
        policy,
        args.env,
        n_episodes=args.episodes,
        seed=args.seed,
        env_kwargs=env_kwargs,
        progress=not args.no_progress,
    )
    print(summary.table())
    print(json.dumps(summary.stats(), indent=2))
    if args.json:
        summary.write_json(args.json)
    if args.csv:
        summary.write_csv(args.csv)
    return 0


def list_main(argv: Sequence[str]) -> int:
    from sb3_cher.pretrained import list_pretrained

    argparse.ArgumentParser(prog="sb3-cher list-pretrained").parse_args(argv)
    shipped = list_pretrained()
    if not shipped:
        print("no pretrained models are shipped in this build")
    for name, summary in shipped.items():
        print(f"{name}: {summary}")
    return 0


def _delegate(module: str, function: str) -> Callable[[Sequence[str]], int]:
    def run(argv: Sequence[str]) -> int:
        return int(getattr(importlib.import_module(module), function)(list(argv)) or 0)

    return run


COMMANDS: dict[str, Callable[[Sequence[str]], int]] = {
    "train": train_main,
    "eval": eval_main,
    "list-pretrained": list_main,
    "train-pose": _delegate("sb3_cher.perception.train", "train_pose_main"),
    "experiment": _delegate("sb3_cher.experiments", "experiment_main"),
    "demo": _delegate("sb3_cher.demo", "demo_main"),
}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print("usage: sb3-cher {" + ",".join(COMMANDS) + "} [options]")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(
            f"sb3-cher: unknown command {command!r}; valid commands: {', '.join(COMMANDS)}", file=sys.stderr
        )
        return 2
    try:
        return COMMANDS[command](rest)
    except ValueError as err:
        print(f"sb3-cher {command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
