"""Integration with rl-baselines3-zoo (``rl_zoo3``).

rl_zoo3 accepts only the algorithms in its ``ALGOS`` table and evaluates ``replay_buffer_class``
strings in the namespace of ``rl_zoo3.exp_manager`` (where only ``HerReplayBuffer`` is imported).
:func:`register_with_zoo` adds CHER to both, and replaces rl_zoo3's checkpoint callback by one that
also writes the replay buffer next to the model, so ``--trained-agent`` resumes an interrupted run
with its data (rl_zoo3 loads ``replay_buffer.pkl`` from the folder of the trained agent).
"""

from __future__ import annotations

import inspect
import os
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


def algorithm_table() -> dict[str, type[BaseAlgorithm]]:
    """Return rl_zoo3's algorithm table with CHER registered in it."""
    register_with_zoo()
    from rl_zoo3.utils import ALGOS

    return ALGOS


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """Return the algorithm class for a zoo name (``"cher"``, ``"td3"``, ``"sac"``, ...).

    :raises ValueError: naming the valid choices when ``name`` is unknown.
    """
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

    original_create_callbacks = exp_manager.ExperimentManager.create_callbacks

    def create_callbacks(self: Any) -> None:
        original_create_callbacks(self)
        self.callbacks = [_with_replay_buffer(cb) for cb in self.callbacks]

    exp_manager.ExperimentManager.create_callbacks = create_callbacks
    _REGISTERED = True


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

    :raises ValueError: when the file has no entry for ``env_id`` (naming the entries it has).
    """
    with open(conf_file) as f:
        config = yaml.safe_load(f) or {}
    if env_id in config:
        return dict(config[env_id])
    if "default" in config:
        return dict(config["default"])
    raise ValueError(f"{conf_file} has no hyperparameters for {env_id!r}; it has: {sorted(config)}")


def validate_zoo_config(conf_file: str, algo: str, env_id: str) -> dict[str, Any]:
    """Check every key of a zoo entry before rl_zoo3 turns a typo into a deep ``TypeError``.

    :return: the entry's hyperparameters.
    :raises ValueError: naming an unknown key and the valid ones.
    """
    hyperparams = load_zoo_config(conf_file, env_id)
    algo_cls = algorithm_class(algo)
    valid = set(ZOO_KEYS)
    for cls in algo_cls.__mro__:
        if cls is object or "__init__" not in cls.__dict__:
            continue
        params = inspect.signature(cls.__init__).parameters
        valid.update(name for name, p in params.items() if p.kind is not inspect.Parameter.VAR_KEYWORD)
        # A constructor without **kwargs closes the list: its bases' extra names are not accepted.
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            break
    valid -= {"self", "env"}
    unknown = sorted(set(hyperparams) - valid)
    if unknown:
        raise ValueError(
            f"unknown key(s) {unknown} for algorithm {algo!r} in {conf_file} [{env_id}]; "
            f"valid keys: {sorted(valid)}"
        )
    return hyperparams
