"""Checks and repairs of saved CostTD3 / CHER models (see ``stable_baselines3`` ``save_util``)."""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
from typing import Any

from gymnasium import spaces
from stable_baselines3.common.save_util import json_to_data, load_from_zip_file, open_path


def check_saved_model(path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """Refuse a file that is not a complete model saved by ``save``, naming what is wrong.

    A saved model is a zip archive with a ``data`` entry (JSON: hyperparameters and spaces) and the
    policy's weights (``policy.pth``); without this check a garbage file, a zip without weights or a
    broken ``data`` entry fail deep inside Stable-Baselines3 with ``BadZipFile``, ``KeyError`` or
    ``JSONDecodeError``. A path without ``.zip`` is also tried with it, as ``load`` does.

    :raises ValueError: naming the file and the problem.
    :raises FileNotFoundError: when there is no such file.
    """
    if isinstance(path, io.BufferedIOBase):
        start = path.tell()
        try:
            _check_model_archive(path, "the model stream")
        finally:
            path.seek(start)
        return
    name = str(path)
    if not os.path.isfile(name) and os.path.isfile(name + ".zip"):
        name += ".zip"
    if not os.path.isfile(name):
        raise FileNotFoundError(f"no model file {name}")
    with open(name, "rb") as stream:
        _check_model_archive(stream, name)


def _check_model_archive(stream: Any, name: str) -> None:
    try:
        with zipfile.ZipFile(stream) as archive:
            entries = set(archive.namelist())
            missing = [entry for entry in ("data", "policy.pth") if entry not in entries]
            if missing:
                raise ValueError(
                    f"{name} is not a complete saved model: it lacks {missing} (it has {sorted(entries)})"
                )
            text = archive.read("data")
    except zipfile.BadZipFile:
        raise ValueError(f"{name} is not a saved model (not a zip archive)") from None
    try:
        data = json.loads(text.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{name}: its 'data' entry is not valid JSON ({err})") from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise ValueError(f"{name}: its 'data' entry is not a saved model's (no 'policy_class')")


def _space_shapes(space: spaces.Space) -> Any:
    if isinstance(space, spaces.Dict):
        return {key: sub.shape for key, sub in space.spaces.items()}
    return space.shape


def space_mismatch(
    found: tuple[spaces.Space, spaces.Space], expected: tuple[spaces.Space, spaces.Space]
) -> str:
    """Describe how the shapes of (observation, action) spaces differ; empty when they agree."""
    problems = []
    for what, have, want in zip(("observations", "actions"), found, expected):
        if _space_shapes(have) != _space_shapes(want):
            problems.append(f"{what} {_space_shapes(have)}, the model's {_space_shapes(want)}")
    return "; ".join(problems)


def with_critic_layout(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None
) -> dict[str, Any] | None:
    """``custom_objects`` with the file's ``policy_kwargs`` (see :func:`saved_policy_kwargs`) if absent."""
    if custom_objects and "policy_kwargs" in custom_objects:
        return custom_objects
    return {**(custom_objects or {}), "policy_kwargs": saved_policy_kwargs(path, custom_objects)}


def saved_data(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The saved hyperparameters (the archive's ``data`` entry) without reading the weights; a
    stream is left where it was."""
    start = path.tell() if isinstance(path, io.BufferedIOBase) else None
    stream = path if start is not None else open_path(path, "r", verbose=0, suffix="zip")
    try:
        with zipfile.ZipFile(stream) as archive:  # type: ignore[arg-type]
            return json_to_data(archive.read("data").decode(), custom_objects=custom_objects)
    finally:
        if start is None:
            stream.close()  # type: ignore[union-attr]
        else:
            path.seek(start)  # type: ignore[union-attr]


def with_defaults_of_the_time(
    path: str | pathlib.Path | io.BufferedIOBase,
    load_kwargs: dict[str, Any],
    defaults_of_the_time: dict[str, Any],
    custom_objects: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``load_kwargs`` completed, for each attribute the file lacks, with the value the algorithm
    had before that attribute existed (a new default must not change how an old model trains on);
    the caller's own keyword arguments win."""
    data = saved_data(path, custom_objects)
    missing = {key: value for key, value in defaults_of_the_time.items() if key not in data}
    return {**missing, **load_kwargs}


def saved_policy_kwargs(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The ``policy_kwargs`` a saved model loads with.

    Files saved before the critic layout was recorded lack ``share_cost_trunk``: it is read from the
    saved critic. Its last layer has one output per member with separate cost networks and two
    (reward and cost) with cost heads on the reward trunks.
    """
    # the small "data" entry first: the weights are read only for files that lack the layout
    data = saved_data(path, custom_objects)
    start = path.tell() if isinstance(path, io.BufferedIOBase) else None
    policy_kwargs = dict(data.get("policy_kwargs") or {})
    if "share_cost_trunk" in policy_kwargs:
        return policy_kwargs
    _, params, _ = load_from_zip_file(path, device="cpu", custom_objects=custom_objects)
    if start is not None:
        path.seek(start)  # type: ignore[union-attr]
    policy_state = (params or {}).get("policy", {})
    last_weights = sorted(
        (key for key in policy_state if key.startswith("critic.layers.") and key.endswith(".weight")),
        key=lambda key: int(key.split(".")[2]),
    )
    if last_weights:
        policy_kwargs["share_cost_trunk"] = policy_state[last_weights[-1]].shape[-1] == 2
    return policy_kwargs
