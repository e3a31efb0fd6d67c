"""How the policies of CostTD3 / CHER turn an observation into network inputs.

An observation (a ``Box`` or a ``Dict`` of entries, as SB3's HER accepts them) is split by the kind
of each entry:

- *vector* entries, 1-D float ``Box``: normalised with running statistics (OpenAI HER's
  normaliser, :class:`~sb3_cher.common.normalization.DictObservationNormalizer`);
- *flat* entries, ``MultiBinary``, ``Discrete``, ``MultiDiscrete`` and other non-image ``Box``:
  preprocessed as SB3 does (one-hot, cast to float) and flattened, not normalised (their scale is
  already fixed);
- *image* entries (SB3's :func:`~stable_baselines3.common.preprocessing.is_image_space`): scaled
  to [0, 1] here, then encoded by a :class:`~stable_baselines3.common.torch_layers.CombinedExtractor`
  (NatureCNN) inside each actor and critic, trained with that network as in SB3's TD3.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import CombinedExtractor
from torch import nn

#: The key a ``Box`` observation is stored under when it is handled as a one-entry ``Dict``.
BOX_KEY = "observation"


class EncodedObservation(NamedTuple):
    """Network input of an observation with image entries.

    :param flat: normalised vector entries and flattened discrete entries, ``(batch, flat_dim)``
    :param images: image entries scaled to [0, 1], by key (encoded by each network's extractor)
    """

    flat: th.Tensor
    images: dict[str, th.Tensor]


def as_dict_space(observation_space: spaces.Space) -> spaces.Dict:
    """A ``Dict`` space as is, any other space as a one-entry ``Dict`` under :data:`BOX_KEY`."""
    if isinstance(observation_space, spaces.Dict):
        return observation_space
    return spaces.Dict({BOX_KEY: observation_space})


def is_float_vector_space(space: spaces.Space) -> bool:
    """A 1-D ``Box`` of floats: the entries that are normalised with running statistics."""
    return isinstance(space, spaces.Box) and len(space.shape) == 1 and np.issubdtype(space.dtype, np.floating)


def split_observation_keys(observation_space: spaces.Dict) -> tuple[list[str], list[str], list[str]]:
    """The keys of vector, flat and image entries (each sorted, as SB3's ``CombinedExtractor``).

    :raises ValueError: for an entry no network here can read (a nested ``Dict``, a ``Tuple``, ...).
    """
    vector, flat, image = [], [], []
    for key in sorted(observation_space.spaces):
        space = observation_space.spaces[key]
        if is_float_vector_space(space):
            vector.append(key)
        elif isinstance(space, spaces.Box) and is_image_space(space, check_channels=False):
            image.append(key)
        elif isinstance(space, (spaces.Box, spaces.MultiBinary, spaces.Discrete, spaces.MultiDiscrete)):
            flat.append(key)
        else:
            raise ValueError(
                f"observation entry {key!r} is a {type(space).__name__}, which CostTD3/CHER policies "
                "cannot read: use Box, MultiBinary, Discrete or MultiDiscrete entries"
            )
    return vector, flat, image


def flat_dim(space: spaces.Space) -> int:
    """Size of a flat entry once preprocessed (one-hot for ``Discrete`` / ``MultiDiscrete``)."""
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    return int(np.prod(space.shape))


def preprocess_entry(value: th.Tensor, space: spaces.Space) -> th.Tensor:
    """SB3's preprocessing of one entry (images to [0, 1], one-hot, float), batch first."""
    processed = preprocess_obs(value, space, normalize_images=True)
    assert isinstance(processed, th.Tensor)
    return processed.float()


def make_image_extractor(observation_space: spaces.Dict, image_keys: list[str]) -> CombinedExtractor | None:
    """A ``CombinedExtractor`` (one NatureCNN per image entry) or ``None`` without images."""
    if not image_keys:
        return None
    image_space = spaces.Dict({key: observation_space.spaces[key] for key in image_keys})
    # the images reach it already scaled to [0, 1] (see preprocess_entry)
    return CombinedExtractor(image_space, normalized_image=True)


def network_input(
    features: th.Tensor | EncodedObservation, extractor: nn.Module | None, no_grad: bool = False
) -> th.Tensor:
    """The flat input of an actor or critic: the features, with the encoded images appended.

    :param no_grad: encode the images without gradients (the actor loss differentiates the critic
        with respect to the action only, on which the image features do not depend)
    """
    if isinstance(features, th.Tensor):
        return features
    assert extractor is not None, "an observation with images needs a network with an image extractor"
    with th.set_grad_enabled(th.is_grad_enabled() and not no_grad):
        encoded = extractor(features.images)
    return th.cat([features.flat, encoded], dim=1)
