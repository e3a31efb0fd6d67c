"""The rl-zoo hyperparameter files of sb3-cher (installed as ``sb3_cher.zoo_configs``).

The YAML files live in the repository's top-level ``zoo_configs/`` folder, the one users read and
edit, and are installed inside the package (as rl-baselines3-zoo ships its ``hyperparams/``), so a
wheel install trains with them without the repository. This module finds them in either case.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: Folder holding the shipped configs (``zoo_configs/`` in a checkout, inside the package when installed).
CONFIG_DIR = Path(str(files(__name__)))


def shipped_configs() -> list[str]:
    """Return the shipped config files, as paths relative to :data:`CONFIG_DIR` (``"cher.yml"``, ...)."""
    return sorted(p.relative_to(CONFIG_DIR).as_posix() for p in CONFIG_DIR.rglob("*.yml"))


def config_path(name: str) -> Path:
    """Return the path of a shipped config file.

    :param name: a path relative to the config folder (``"cher.yml"``,
        ``"ablations/shared_cost_trunk/cher.yml"``); a leading ``zoo_configs/`` (how the docs and the
        model records spell them) is accepted.
    :raises FileNotFoundError: naming the shipped files when there is no such file.
    """
    relative = name.removeprefix("zoo_configs/")
    path = CONFIG_DIR / relative
    if not path.is_file():
        raise FileNotFoundError(f"no shipped zoo config named {name!r}; shipped: {shipped_configs()}")
    return path
