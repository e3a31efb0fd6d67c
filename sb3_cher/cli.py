"""The ``sb3-cher`` command line: ``sb3-cher --help`` lists the sub-commands, ``sb3-cher CMD --help``
describes one.

Every sub-command checks its input before doing any work; :func:`main` turns a refused input
(:data:`USER_ERRORS`) into one line naming the problem and exit status 2, instead of a traceback.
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

import sb3_cher  # registers the envs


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


def check_env_kwargs(env_id: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse env options the env's constructor does not take, naming the ones it does.

    Checked before any env is built, so a misspelt ``--env-kwargs`` key is one line, not a ``TypeError``
    from deep inside ``gym.make``. The values themselves are checked by the env.
    """
    import inspect

    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)
    creator = spec.entry_point if callable(spec.entry_point) else load_env_creator(spec.entry_point)
    params = inspect.signature(creator).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return  # the env takes any option: nothing to check here
    # gym.make's own keywords are accepted for every env
    valid = set(params) | {"max_episode_steps", "disable_env_checker", "autoreset", "apply_api_compatibility"}
    unknown = sorted(set(env_kwargs) - valid)
    if unknown:
        raise ValueError(
            f"env {env_id!r} takes no option(s) {unknown}; its options: {sorted(set(params) - {'self'})}"
        )


def check_output_path(path: str | None, option: str) -> None:
    """Refuse an output file whose folder does not exist, before hours of work are done for it."""
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{option} {path!r}: folder {folder!r} does not exist")
    if os.path.isdir(path):
        raise ValueError(f"{option} {path!r} is a folder, not a file name")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option} {path!r}: folder {folder!r} is not writable")


def _option_value(argv: Sequence[str], names: tuple[str, ...]) -> tuple[int, int] | None:
    """``(start, stop)`` of the last occurrence of an option among ``names`` in ``argv`` (with its value)."""
    found = None
    for i, arg in enumerate(argv):
        if arg in names:
            found = (i, i + 2)
        elif any(arg.startswith(name + "=") for name in names):
            found = (i, i + 1)
    return found


def _store_dict_option(argv: Sequence[str], names: tuple[str, ...]) -> dict[str, Any]:
    """The ``key:value`` items of an rl_zoo3 dict option (``--hyperparams``, ``--env-kwargs``), evaluated
    as rl_zoo3's ``StoreDict`` will (Python expressions in the namespace of ``rl_zoo3.utils``), so a bad
    value is refused here, naming it, rather than as a ``NameError`` inside rl_zoo3's parser."""
    import rl_zoo3.utils

    values: dict[str, Any] = {}
    i = 0
    while i < len(argv):
        if argv[i] not in names:
            i += 1
            continue
        option, i = argv[i], i + 1
        while i < len(argv) and not argv[i].startswith("-"):
            key, colon, raw = argv[i].partition(":")
            if not colon:
                raise ValueError(f"{option} item {argv[i]!r} is not of the form key:value")
            try:
                values[key] = eval(raw, dict(vars(rl_zoo3.utils)))  # what rl_zoo3 does with it next
            except Exception as err:
                raise ValueError(
                    f"{option} {argv[i]!r}: rl_zoo3 cannot evaluate the value {raw!r} "
                    f"({type(err).__name__}: {err}); strings need quotes, e.g. key:\"'text'\""
                ) from None
            i += 1
    return values


def resolve_conf_file(conf_file: str | None, algo: str) -> str | None:
    """Return the config file ``sb3-cher train`` uses.

    :param conf_file: ``--conf-file`` as given: a path; or, when there is no such file, the name of a
        shipped config (``cher.yml``, ``zoo_configs/cher.yml``), so the commands of the docs and of the
        model records work from a wheel install; or a Python module holding a ``hyperparams`` dict
        (rl_zoo3's other format); ``None``: the shipped ``<algo>.yml`` when there is one (rl_zoo3's
        own default, its ``hyperparams/<algo>.yml``, otherwise).
    :raises ValueError: when neither a file nor a shipped config of that name exists.
    """
    from sb3_cher.zoo_configs import CONFIG_DIR, config_path, shipped_configs

    if conf_file is None:
        shipped = CONFIG_DIR / f"{algo}.yml"
        return str(shipped) if shipped.is_file() else None
    if os.path.isfile(conf_file):
        return conf_file
    if not conf_file.endswith((".yml", ".yaml")):
        # rl_zoo3 also reads hyperparameters from a Python module (its ``hyperparams`` dict)
        import importlib.util

        try:
            found = importlib.util.find_spec(conf_file) is not None
        except (ImportError, ValueError):
            found = False
        if found:
            return conf_file
    try:
        return str(config_path(conf_file))
    except FileNotFoundError:
        raise ValueError(
            f"config file {conf_file!r} does not exist (neither a file nor a shipped config; shipped: "
            f"{shipped_configs()})"
        ) from None


def train_main(argv: Sequence[str]) -> int:
    """Validate the algorithm, env ID, config file and keys, then hand over to ``rl_zoo3.train``."""
    from sb3_cher.zoo import algorithm_class, register_with_zoo, validate_zoo_config

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", default="cher")
    pre.add_argument("--env", default="SpaceRobotDualArm-v0")
    pre.add_argument("-conf", "--conf-file", default=None)
    pre.add_argument("-i", "--trained-agent", default="")
    pre.add_argument("-h", "--help", action="store_true")
    known, _ = pre.parse_known_args(argv)
    register_with_zoo()
    argv = list(argv)
    if known.help:
        import rl_zoo3.train

        sys.argv = ["sb3-cher train", *argv]
        rl_zoo3.train.train()  # prints rl_zoo3's option list and exits
        return 0
    algorithm_class(known.algo)
    check_env_id(known.env)
    if known.trained_agent and not (
        known.trained_agent.endswith(".zip") and os.path.isfile(known.trained_agent)
    ):
        raise ValueError(f"--trained-agent {known.trained_agent!r} is not a model .zip file")
    overrides = _store_dict_option(argv, ("-params", "--hyperparams"))
    check_env_kwargs(known.env, _store_dict_option(argv, ("--env-kwargs",)))
    check_env_kwargs(known.env, _store_dict_option(argv, ("--eval-env-kwargs",)))
    conf_file = resolve_conf_file(known.conf_file, known.algo)
    if conf_file is not None:
        if conf_file.endswith((".yml", ".yaml")):
            validate_zoo_config(conf_file, known.algo, known.env, overrides=overrides)
        span = _option_value(argv, ("-conf", "--conf-file"))
        if span is not None:
            del argv[span[0] : span[1]]
        argv += ["--conf-file", conf_file]
    if "--algo" not in argv:
        argv = ["--algo", known.algo, *argv]
    if "--env" not in argv:
        argv = ["--env", known.env, *argv]
    import rl_zoo3.train

    sys.argv = ["sb3-cher train", *argv]
    rl_zoo3.train.train()
    return 0


def load_policy(model: str, algo: str, env_id: str, env_kwargs: dict[str, Any]):
    """Return a ``predict``-able policy for a model path, a shipped model name or a controller name.

    :raises ValueError: naming what ``model`` is not, or what is wrong with the model file.
    """
    from sb3_cher.cher.cher import check_saved_model
    from sb3_cher.controllers import CONTROLLERS
    from sb3_cher.pretrained import list_pretrained, load_pretrained, pretrained_metadata
    from sb3_cher.zoo import algorithm_class

    check_env_kwargs(env_id, env_kwargs)
    if model in CONTROLLERS:
        return CONTROLLERS[model](gym.make(env_id, **env_kwargs))
    policies = list_pretrained(kind="policy")
    if model in policies:
        return load_pretrained(model, env=gym.make(env_id, **env_kwargs))
    if model in list_pretrained():
        raise ValueError(
            f"--model {model!r} is a shipped model but not a policy (its kind: "
            f"{pretrained_metadata(model).get('kind')!r}); shipped policies: {sorted(policies)}"
        )
    path = model if os.path.isfile(model) else model + ".zip"
    if os.path.isfile(path):
        algo_cls = algorithm_class(algo)
        check_saved_model(path)  # a garbage or truncated file is refused here, whatever the algorithm
        return algo_cls.load(path, env=gym.make(env_id, **env_kwargs))
    raise ValueError(
        f"--model {model!r} is neither a model file, a shipped policy {sorted(policies)} "
        f"nor a controller {sorted(CONTROLLERS)}"
    )


def _int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


EVAL_DESCRIPTION = """\
Test a policy on fresh episodes and print the paper's Table 1 columns: the final distance of each
end-effector to its target (e1, e2 in metres, mean and standard deviation), the episodic cost and the
success rate (both arms within 0.05 m). Episode i uses seed SEED + i and a deterministic policy.
--model is a model .zip (of --algo), a shipped policy (sb3-cher list-pretrained) or a model-based
controller. Inference runs on one torch thread (fastest for one observation at a time)."""


def eval_main(argv: Sequence[str]) -> int:
    from sb3_cher.evaluation import evaluate

    parser = argparse.ArgumentParser(prog="sb3-cher eval", description=EVAL_DESCRIPTION)
    parser.add_argument(
        "--model", required=True, help="model .zip, shipped policy name (e.g. cher-p) or controller name"
    )
    parser.add_argument("--algo", default="cher", help="algorithm of a model file (zoo name)")
    parser.add_argument("--env", default="SpaceRobotDualArm-v0", help="env ID of the test episodes")
    parser.add_argument("--episodes", type=_int_at_least(1), default=100, help="number of test episodes")
    parser.add_argument(
        "--seed", type=_int_at_least(0), default=10_000, help="seed of the first test episode"
    )
    parser.add_argument("--env-kwargs", nargs="*", default=None, help="key:value env options")
    parser.add_argument("--json", default=None, help="write per-episode results and stats as JSON")
    parser.add_argument("--csv", default=None, help="write per-episode results as CSV")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_env_id(args.env)
    check_output_path(args.json, "--json")
    check_output_path(args.csv, "--csv")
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

    argparse.ArgumentParser(
        prog="sb3-cher list-pretrained", description="List the shipped models and how each was made."
    ).parse_args(argv)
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


#: The sub-commands: name -> (function of the remaining arguments, one line for ``sb3-cher --help``).
COMMANDS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    "train": (train_main, "train with rl-zoo YAML files (rl_zoo3's train, CHER registered; its options)"),
    "eval": (eval_main, "test a model, shipped policy or controller: the paper's Table 1 columns"),
    "list-pretrained": (list_main, "list the shipped models and how each was made"),
    "train-pose": (
        _delegate("sb3_cher.perception.train", "train_pose_main"),
        "train the point-cloud pose estimator",
    ),
    "experiment": (
        _delegate("sb3_cher.experiments", "experiment_main"),
        "run the paper's experiments (table1, fig3, fig4, penalty_sweep, tracking)",
    ),
    "demo": (_delegate("sb3_cher.demo", "demo_main"), "the capture scenario with the shipped models"),
}

#: Exceptions that mean "this input is refused": printed as one line naming the problem, exit status 2.
#: Anything else is a bug and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError, FileNotFoundError)


def top_level_parser() -> argparse.ArgumentParser:
    """The parser behind ``sb3-cher --help`` and ``--version`` (each sub-command parses its own options)."""
    parser = argparse.ArgumentParser(
        prog="sb3-cher",
        description="Constrained Hindsight Experience Replay (CHER) and the free-floating dual-arm "
        "space robot: training, evaluation, experiments and the demo.",
        epilog="sb3-cher COMMAND --help describes a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"sb3-cher {sb3_cher.__version__}")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name, (_, summary) in COMMANDS.items():
        commands.add_parser(name, help=summary, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = top_level_parser()
    if not argv or argv[0].startswith("-"):
        try:
            parser.parse_args(argv or ["--help"])
        except SystemExit as exit_:  # --help and --version print and exit 0; a bad option exits 2
            return int(exit_.code or 0)
        parser.print_help()
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(
            f"sb3-cher: unknown command {command!r}; valid commands: {', '.join(COMMANDS)}", file=sys.stderr
        )
        return 2
    run, _ = COMMANDS[command]
    try:
        return run(rest)
    except USER_ERRORS as err:
        print(f"sb3-cher {command}: error: {err}", file=sys.stderr)
        return 2
    except SystemExit as exit_:  # a sub-command's argparse: --help (0) or a refused option (2)
        if isinstance(exit_.code, str):
            print(exit_.code, file=sys.stderr)
            return 1
        return int(exit_.code or 0)


if __name__ == "__main__":
    sys.exit(main())
