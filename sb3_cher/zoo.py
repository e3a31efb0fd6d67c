"""Integration with rl-baselines3-zoo (``rl_zoo3``).

rl_zoo3 accepts only the algorithms in its ``ALGOS`` table and evaluates ``replay_buffer_class``
strings in the namespace of ``rl_zoo3.exp_manager`` (where only ``HerReplayBuffer`` is imported).
:func:`register_with_zoo` adds CHER to both. With ``--save-replay-buffer`` it also replaces rl_zoo3's
checkpoint callback by one that writes the replay buffer next to each checkpoint, so
``--trained-agent`` resumes an interrupted run with its data (rl_zoo3 loads ``replay_buffer.pkl`` from
the folder of the trained agent); without the option checkpoints hold the model only (a 1M-transition
buffer of the dual-arm env is about half a gigabyte).

``python -m rl_zoo3.train --algo cher`` cannot see CHER: rl_zoo3 fixes its ``--algo`` choices when
its parser is built and offers no plugin hook for algorithms, so ``sb3-cher train`` (which registers
CHER first, then runs rl_zoo3's ``train``) is the route. ``--gym-packages sb3_cher`` gives rl_zoo3
the environments, for the algorithms it already has.
"""

from __future__ import annotations

import ast
import inspect
import os
import sys
import types
import typing
from typing import Any

import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

#: Keys of an rl-zoo hyperparameter entry that rl_zoo3 consumes itself (not algorithm arguments).
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "policy",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
        "frame_stack",
        "env_kwargs",
        "monitor_kwargs",
        "normalize_kwargs",
        "noise_type",
        "noise_std",
    }
)


#: Keys every zoo entry must have (rl_zoo3 reads them unconditionally).
REQUIRED_KEYS = ("n_timesteps", "policy")

#: Zoo names of the algorithms found without importing rl_zoo3 (whose import costs seconds).
SB3_ALGORITHMS = ("a2c", "ddpg", "dqn", "ppo", "sac", "td3")


def algorithm_table() -> dict[str, type[BaseAlgorithm]]:
    """Return rl_zoo3's algorithm table with CHER registered in it."""
    register_with_zoo()
    from rl_zoo3.utils import ALGOS

    return ALGOS


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """Return the algorithm class for a zoo name (``"cher"``, ``"td3"``, ``"sac"``, ...).

    CHER and Stable-Baselines3's own algorithms are found directly; other names (sb3-contrib's) are
    looked up in rl_zoo3's table.

    :raises ValueError: naming the valid choices when ``name`` is unknown.
    """
    if name == "cher":
        from sb3_cher.cher import CHER

        return CHER
    if name in SB3_ALGORITHMS:
        import stable_baselines3

        return getattr(stable_baselines3, name.upper())
    table = algorithm_table()
    if name not in table:
        raise ValueError(f"unknown algorithm {name!r}; valid choices: {sorted(table)}")
    return table[name]


class ReplayBufferCheckpointCallback(CheckpointCallback):
    """A :class:`CheckpointCallback` that also saves the replay buffer as ``replay_buffer.pkl``.

    The buffer is written to a temporary file and renamed, so an interruption during the write never
    leaves a truncated buffer next to a newer model.
    """

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            model_path = self._checkpoint_path(extension="zip")
            self.model.save(model_path)
            if hasattr(self.model, "save_replay_buffer") and self.model.replay_buffer is not None:
                final_path = os.path.join(self.save_path, "replay_buffer.pkl")
                tmp_path = final_path + ".tmp"
                self.model.save_replay_buffer(tmp_path)
                os.replace(tmp_path, final_path)
            if self.verbose >= 1:
                print(f"Saving checkpoint (model and replay buffer) to {model_path}")
        return True


_REGISTERED = False


def register_with_zoo() -> None:
    """Register CHER in rl_zoo3 (idempotent)."""
    global _REGISTERED
    if _REGISTERED:
        return
    import rl_zoo3.exp_manager as exp_manager
    import rl_zoo3.train
    import rl_zoo3.utils

    from sb3_cher.cher import CHER, CostHerReplayBuffer

    for table in (rl_zoo3.utils.ALGOS, rl_zoo3.train.ALGOS, exp_manager.ALGOS):
        table["cher"] = CHER
    # rl_zoo3 eval()s replay_buffer_class strings in this module's namespace.
    exp_manager.CostHerReplayBuffer = CostHerReplayBuffer
    # evaluations log the episodic cost as well (eval/ep_cost_mean), as the training rollouts do
    from sb3_cher.experiments.callbacks import CostEvalCallback

    exp_manager.EvalCallback = CostEvalCallback
    # -optimize: rl_zoo3 looks the sampler up by algorithm name (exp_manager holds the same dicts)
    try:
        import rl_zoo3.hyperparams_opt as hyperparams_opt
    except ImportError:  # optuna missing: rl_zoo3 says so itself when -optimize is asked for
        hyperparams_opt = None
    if hyperparams_opt is not None:
        hyperparams_opt.HYPERPARAMS_SAMPLER["cher"] = sample_cher_params
        hyperparams_opt.HYPERPARAMS_CONVERTER["cher"] = convert_cher_params

    original_create_callbacks = exp_manager.ExperimentManager.create_callbacks

    def create_callbacks(self: Any) -> None:
        original_create_callbacks(self)
        if self.save_replay_buffer:  # --save-replay-buffer: the buffer goes with every checkpoint
            self.callbacks = [_with_replay_buffer(cb) for cb in self.callbacks]

    exp_manager.ExperimentManager.create_callbacks = create_callbacks
    _REGISTERED = True


#: Network sizes the CHER sampler chooses from (rl_zoo3's names; "large" is the paper's).
CHER_NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "large": [256, 256, 256]}


def sample_cher_params(
    trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """rl_zoo3's ``-optimize`` sampler for CHER (``HYPERPARAMS_SAMPLER["cher"]``).

    Samples TD3's learning parameters, the update schedule (episodes per rollout and gradient steps),
    OpenAI HER's exploration and action penalty, the number of relabelled goals, and the parameters of
    both cost methods: ``penalty_coef`` (used by ``cost_method: penalty``) and the Lagrange multiplier's
    step and initial value (used by ``cost_method: lagrangian``). The sampler does not see the config's
    ``cost_method`` (rl_zoo3 passes it only the HER buffer's settings), so the other method's values are
    sampled and ignored; the config's ``cost_method`` and ``cost_limit`` are kept.

    :param trial: the optuna trial
    :param n_actions: action size (unused: CHER builds its Gaussian noise from ``noise_std``)
    :param n_envs: number of envs (unused)
    :param additional_args: rl_zoo3's extra arguments (unused: CHER's buffer is its own)
    :return: CHER keyword arguments (see :func:`convert_cher_params`)
    """
    sampled = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.005, 0.05, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 6, 9),
        "tau": trial.suggest_float("tau", 0.005, 0.1, log=True),
        "train_episodes": trial.suggest_categorical("train_episodes", [1, 2, 4]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [10, 20, 40]),
        "net_arch": trial.suggest_categorical("net_arch", list(CHER_NET_ARCHS)),
        "action_l2": trial.suggest_float("action_l2", 0.0, 1.0),
        "random_exploration": trial.suggest_float("random_exploration", 0.0, 0.5),
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.5),
        "n_sampled_goal": trial.suggest_int("n_sampled_goal", 1, 8),
        "penalty_coef": trial.suggest_float("penalty_coef", 0.05, 4.0, log=True),
        "lagrangian_learning_rate": trial.suggest_float("lagrangian_learning_rate", 1e-3, 0.1, log=True),
        "lagrangian_initial_value": trial.suggest_float("lagrangian_initial_value", 0.0, 2.0),
    }
    return convert_cher_params(sampled)


def convert_cher_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """CHER keyword arguments from the values :func:`sample_cher_params` draws (or a stored trial's)."""
    return {
        "gamma": 1.0 - sampled["one_minus_gamma"],
        "learning_rate": sampled["learning_rate"],
        "batch_size": 2 ** sampled["batch_size_pow"],
        "tau": sampled["tau"],
        "train_freq": (sampled["train_episodes"], "episode"),
        "gradient_steps": sampled["gradient_steps"],
        "policy_kwargs": dict(net_arch=CHER_NET_ARCHS[sampled["net_arch"]]),
        "action_l2": sampled["action_l2"],
        "random_exploration": sampled["random_exploration"],
        "noise_std": sampled["noise_std"],
        "replay_buffer_kwargs": dict(n_sampled_goal=sampled["n_sampled_goal"]),
        "penalty_coef": sampled["penalty_coef"],
        "lagrangian_kwargs": dict(
            learning_rate=sampled["lagrangian_learning_rate"],
            initial_value=sampled["lagrangian_initial_value"],
        ),
    }


def _with_replay_buffer(callback: BaseCallback) -> BaseCallback:
    if type(callback) is CheckpointCallback:
        return ReplayBufferCheckpointCallback(
            save_freq=callback.save_freq,
            save_path=callback.save_path,
            name_prefix=callback.name_prefix,
            verbose=callback.verbose,
        )
    return callback


def load_zoo_config(conf_file: str, env_id: str) -> dict[str, Any]:
    """Read the hyperparameters of ``env_id`` from an rl-zoo YAML file.

    :raises ValueError: when the file is not valid YAML (naming the line), is not a mapping of env IDs
        to mappings, or has no entry for ``env_id`` (naming the entries it has).
    """
    with open(conf_file) as f:
        try:
            # rl_zoo3 reads the files with yaml.UnsafeLoader (for tags such as !!python/tuple)
            config = yaml.load(f, Loader=yaml.UnsafeLoader) or {}
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            problem = " ".join(str(getattr(err, "problem", None) or err).split())
            raise ValueError(f"{conf_file} is not valid YAML{at}: {problem}") from None
    if not isinstance(config, dict):
        raise ValueError(f"{conf_file} must map env IDs to hyperparameters, got a {type(config).__name__}")
    key = env_id if env_id in config else "default" if "default" in config else None
    if key is None:
        raise ValueError(f"{conf_file} has no hyperparameters for {env_id!r}; it has: {sorted(config)}")
    entry = config[key]
    if not isinstance(entry, dict):
        raise ValueError(
            f"{conf_file} [{key}] must be a mapping of hyperparameters, got {type(entry).__name__} {entry!r}"
        )
    return dict(entry)


def _constructor_parameters(cls: type) -> dict[str, tuple[inspect.Parameter, Any]]:
    """Keyword parameters a class accepts and their resolved annotations, along its MRO.

    A constructor without ``**kwargs`` closes the list: its bases' extra names are not accepted.
    """
    accepted: dict[str, tuple[inspect.Parameter, Any]] = {}
    for klass in cls.__mro__:
        if klass is object or "__init__" not in klass.__dict__:
            continue
        init = klass.__dict__["__init__"]
        params = inspect.signature(init).parameters
        namespace = vars(sys.modules[init.__module__])
        for name, param in params.items():
            if param.kind not in (inspect.Parameter.VAR_KEYWORD, inspect.Parameter.VAR_POSITIONAL):
                accepted.setdefault(name, (param, _resolve_annotation(param.annotation, namespace)))
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            break
    accepted.pop("self", None)
    return accepted


def _resolve_annotation(annotation: Any, namespace: dict[str, Any]) -> Any:
    """An annotation as an object (modules with ``from __future__ import annotations`` store strings);
    ``inspect.Parameter.empty`` when it names something that exists only for type checkers."""
    if not isinstance(annotation, str):
        return annotation
    try:
        return eval(annotation, dict(namespace))  # the module's own annotation, in its own namespace
    except Exception:
        return inspect.Parameter.empty


def _simple_types(annotation: Any) -> tuple[type, ...] | None:
    """The value types a plain ``int`` / ``float`` / ``bool`` / ``str`` annotation (or a union of them,
    ``None`` included) allows; ``None`` for any other annotation (not checked)."""
    simple = {int: (int,), float: (int, float), bool: (bool,), str: (str,), type(None): (type(None),)}
    if annotation in simple:
        return simple[annotation]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        allowed: tuple[type, ...] = ()
        for member in typing.get_args(annotation):
            if member not in simple:
                return None
            allowed += simple[member]
        return allowed
    return None


def _check_value_type(name: str, value: Any, annotation: Any, where: str) -> None:
    allowed = _simple_types(annotation)
    if allowed is None:
        return
    # bool is an int subclass: True is no batch size
    ok = isinstance(value, allowed) and not (isinstance(value, bool) and bool not in allowed)
    if not ok:
        names = " or ".join(sorted({t.__name__ if t is not type(None) else "null" for t in allowed}))
        raise ValueError(f"{where}: {name} must be {names}, got {type(value).__name__} {value!r}")


def _policy_kwargs(value: Any, where: str) -> dict[str, Any] | None:
    """The ``policy_kwargs`` entry as rl_zoo3 will see it, or None when it cannot be read here."""
    if isinstance(value, dict):
        return value
    if not isinstance(value, str):
        raise ValueError(f'{where}: policy_kwargs must be a dict or a string like "dict(...)", got {value!r}')
    try:
        tree = ast.parse(value, mode="eval")
    except SyntaxError as err:
        raise ValueError(f"{where}: policy_kwargs {value!r} is not a Python expression: {err.msg}") from None
    body = tree.body
    if isinstance(body, ast.Call) and isinstance(body.func, ast.Name) and body.func.id == "dict":
        if any(kw.arg is None for kw in body.keywords):
            return None  # dict(**something): keys known only when rl_zoo3 evaluates it
        return {kw.arg: None for kw in body.keywords}
    if isinstance(body, ast.Dict) and all(isinstance(k, ast.Constant) for k in body.keys):
        return {k.value: None for k in body.keys}  # type: ignore[union-attr]
    return None  # another expression: rl_zoo3 evaluates it, its errors are its own


def validate_zoo_config(
    conf_file: str, algo: str, env_id: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Check every key of a zoo entry before rl_zoo3 turns a typo into a deep ``TypeError``.

    Checked: the keys (each an rl_zoo3 key or a constructor argument of the algorithm), the keys rl_zoo3
    needs, the types of the plainly annotated arguments (``int``, ``float``, ``bool``, ``str``) and the
    keys of ``policy_kwargs``.

    :param overrides: values that replace the file's (``sb3-cher train --hyperparams``).
    :return: the entry's hyperparameters (with the overrides).
    :raises ValueError: naming the file, the entry and the problem (an unknown key with the valid ones).
    """
    hyperparams = {**load_zoo_config(conf_file, env_id), **(overrides or {})}
    algo_cls = algorithm_class(algo)
    where = f"{conf_file} [{env_id}]"
    accepted = _constructor_parameters(algo_cls)
    accepted.pop("env", None)
    valid = set(ZOO_KEYS) | set(accepted)
    unknown = sorted(set(hyperparams) - valid)
    if unknown:
        raise ValueError(
            f"unknown key(s) {unknown} for algorithm {algo!r} in {where}; valid keys: {sorted(valid)}"
        )
    missing = [key for key in REQUIRED_KEYS if key not in hyperparams]
    if missing:
        raise ValueError(f"{where} lacks the key(s) {missing}, which rl_zoo3 needs")
    for name, value in hyperparams.items():
        if name in accepted and name not in ZOO_KEYS:
            _check_value_type(name, value, accepted[name][1], where)
    if "policy_kwargs" in hyperparams:
        _check_policy_kwargs(hyperparams, algo_cls, where)
    return hyperparams


def _check_policy_kwargs(hyperparams: dict[str, Any], algo_cls: type[BaseAlgorithm], where: str) -> None:
    """Refuse a ``policy_kwargs`` key the policy's constructor does not take, naming the ones it does."""
    kwargs = _policy_kwargs(hyperparams["policy_kwargs"], where)
    policy = hyperparams.get("policy")
    policy_cls = getattr(algo_cls, "policy_aliases", {}).get(policy) if isinstance(policy, str) else policy
    if kwargs is None or not isinstance(policy_cls, type):
        return
    accepted = set(_constructor_parameters(policy_cls))
    accepted -= {"observation_space", "action_space", "lr_schedule"}  # given by the algorithm
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise ValueError(
            f"{where}: unknown policy_kwargs key(s) {unknown} for {policy_cls.__name__}; "
            f"valid keys: {sorted(accepted)}"
        )
