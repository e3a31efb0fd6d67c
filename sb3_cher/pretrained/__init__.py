"""Models shipped inside the package, trained with the package's own commands.

Each shipped policy ``NAME`` is a pair of files in this folder: ``NAME.zip`` (the SB3 model) and
``NAME.json`` (how it was made: command, config, seed, steps, wall time, machine, plus the env ID and
env kwargs it was trained on, which :func:`load_pretrained` needs because a HER model is loaded with
its env).
"""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path
from typing import Any

import gymnasium as gym


def _folder() -> Path:
    return Path(str(files(__name__)))


def _read_metadata(path: Path) -> dict[str, Any]:
    with open(path) as f:
        return json.load(f)


def list_pretrained() -> dict[str, str]:
    """Return the shipped models, ``{name: one line on how it was made}``.

    Policies are listed from their ``.json`` records; the pose estimator appears as ``pose-estimator``
    when its weights are shipped.
    """
    shipped: dict[str, str] = {}
    for meta_path in sorted(_folder().glob("*.json")):
        meta = _read_metadata(meta_path)
        if not (meta_path.with_suffix(".zip")).is_file() and meta.get("kind", "policy") == "policy":
            continue
        shipped[meta_path.stem] = meta.get("summary", "")
    return shipped


def pretrained_metadata(name: str) -> dict[str, Any]:
    """Return the full record of a shipped model.

    :param name: a name from :func:`list_pretrained`.
    :raises KeyError: when no such model is shipped (the message lists the shipped ones).
    """
    meta_path = _folder() / f"{name}.json"
    if not meta_path.is_file():
        raise KeyError(f"no pretrained model named {name!r}; shipped: {sorted(list_pretrained())}")
    return _read_metadata(meta_path)


def pretrained_path(name: str) -> str:
    """Return the path of the ``.zip`` of a shipped policy."""
    pretrained_metadata(name)  # raises with the list of valid names
    path = _folder() / f"{name}.zip"
    if not path.is_file():
        raise KeyError(f"pretrained model {name!r} has a record but no weights file {path.name}")
    return str(path)


def make_pretrained_env(name: str, **env_kwargs: Any) -> gym.Env:
    """Create the environment a shipped policy was trained on (the recorded env kwargs, updated with
    ``env_kwargs``)."""
    meta = pretrained_metadata(name)
    kwargs = dict(meta.get("env_kwargs", {}))
    kwargs.update(env_kwargs)
    return gym.make(meta["env_id"], **kwargs)


def load_pretrained(name: str, env: gym.Env | None = None, **load_kwargs: Any):
    """Load a shipped policy.

    :param name: e.g. ``"cher-p"``; see :func:`list_pretrained`.
    :param env: the env to attach (a HER-trained model needs one); by default the recorded training
        env is created.
    :param load_kwargs: passed to ``CHER.load`` (e.g. ``device="cpu"``).
    :return: the loaded model.
    """
    from sb3_cher.zoo import algorithm_class

    meta = pretrained_metadata(name)
    algo = algorithm_class(meta.get("algo", "cher"))
    if env is None:
        env = make_pretrained_env(name)
    return algo.load(pretrained_path(name), env=env, **load_kwargs)
