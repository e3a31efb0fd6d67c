"""Models shipped inside the package, trained with the package's own commands.

Each shipped policy ``NAME`` is a pair of files in this folder: ``NAME.zip`` (the SB3 model) and
``NAME.json`` (how it was made: command, config, seed, steps, wall time, machine, plus the env ID and
env kwargs it was trained on, which :func:`load_pretrained` needs because a HER model is loaded with
its env).

:func:`load_pretrained` loads a policy for inference by default, in well under a second: no rl_zoo3
import to find the class, a replay buffer of two episodes instead of the recorded million transitions
(half a gigabyte, used only by training), and :class:`InferenceOptimizer` in place of the Adam
optimisers (building the first torch optimiser of a process imports ``torch._dynamo``, seconds that
prediction does not need). Pass ``for_training=True`` to continue training.
``predict`` on one observation at a time is fastest on one torch thread (``torch.set_num_threads(1)``;
``sb3-cher eval`` and :func:`sb3_cher.evaluation.evaluate` do this): more threads only contend for
matrices this small, and much more so on a busy machine.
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


class InferenceOptimizer:
    """Stands in for the optimisers of a policy loaded for inference only.

    It holds the optimiser state read from the file unchanged (so ``model.save`` writes it back as it
    was, loadable with the real optimiser) and refuses to take a step.
    """

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        self.param_groups = [{"params": list(params), "lr": lr, **kwargs}]
        self._state: dict[str, Any] = {}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True) -> None:
        self._state = state_dict

    def state_dict(self) -> dict[str, Any]:
        return self._state

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for param in group["params"]:
                param.grad = None

    def step(self, closure: Any = None) -> None:
        raise RuntimeError(
            "this model was loaded for inference (load_pretrained(name)); to train it, load it with "
            "load_pretrained(name, for_training=True)"
        )


#: ``kind`` of the records of policies (the pose estimator's record has ``"pose_estimator"``).
POLICY_KIND = "policy"


def list_pretrained(kind: str | None = None) -> dict[str, str]:
    """Return the shipped models, ``{name: one line on how it was made}``.

    Policies are listed from their ``.json`` records; the pose estimator appears as ``pose-estimator``
    when its weights are shipped.

    :param kind: only the models of this kind (``"policy"``, ``"pose_estimator"``); all by default.
    """
    shipped: dict[str, str] = {}
    for meta_path in sorted(_folder().glob("*.json")):
        meta = _read_metadata(meta_path)
        meta_kind = meta.get("kind", POLICY_KIND)
        if meta_kind == POLICY_KIND and not (meta_path.with_suffix(".zip")).is_file():
            continue
        if kind is None or meta_kind == kind:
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


def load_pretrained(name: str, env: gym.Env | None = None, for_training: bool = False, **load_kwargs: Any):
    """Load a shipped policy.

    :param name: e.g. ``"cher-p"``; see :func:`list_pretrained`.
    :param env: the env to attach (a HER-trained model needs one); by default the recorded training
        env is created.
    :param for_training: load for further training: the replay buffer the model was trained with (a
        million transitions for ``cher-p``) and its Adam optimisers; by default the buffer holds two
        episodes and the optimisers are :class:`InferenceOptimizer` (all ``predict`` needs).
    :param load_kwargs: passed to the algorithm's ``load`` (e.g. ``device="cpu"``).
    :return: the loaded model.
    :raises KeyError: when no such model is shipped (the message lists the shipped ones).
    :raises ValueError: when ``name`` is a shipped model that is not a policy (the pose estimator).
    """
    from sb3_cher.zoo import algorithm_class

    meta = pretrained_metadata(name)
    if meta.get("kind", POLICY_KIND) != POLICY_KIND:
        raise ValueError(
            f"{name!r} is a shipped {meta.get('kind')}, not a policy; shipped policies: "
            f"{sorted(list_pretrained(kind=POLICY_KIND))}"
        )
    algo = algorithm_class(meta.get("algo", "cher"))
    path = pretrained_path(name)
    if env is None:
        env = make_pretrained_env(name)
    # the record's TensorBoard folder is one on the machine that trained it
    load_kwargs.setdefault("tensorboard_log", None)
    if for_training:
        return algo.load(path, env=env, **load_kwargs)
    from sb3_cher.cher.cher import saved_policy_kwargs

    load_kwargs.setdefault("buffer_size", _inference_buffer_size(env))
    custom_objects = dict(load_kwargs.pop("custom_objects", None) or {})
    saved = custom_objects.get("policy_kwargs") or saved_policy_kwargs(path, custom_objects)
    custom_objects["policy_kwargs"] = {**saved, "optimizer_class": InferenceOptimizer}
    model = algo.load(path, env=env, custom_objects=custom_objects, **load_kwargs)
    model.policy_kwargs = dict(saved)  # what model.save records: the file's own optimiser
    return model


def _inference_buffer_size(env: gym.Env) -> int:
    """Two episodes of transitions: a few kilobytes, and a hindsight buffer can still sample from it
    (so that training such a model stops at :class:`InferenceOptimizer`'s message)."""
    spec = getattr(env, "spec", None)
    steps = getattr(spec, "max_episode_steps", None) or getattr(env.unwrapped, "max_episode_steps", None)
    return 2 * int(steps) if steps else 1_000
