"""State costs for constrained goal environments.

A :class:`StateCost` reads one entry of a goal environment's observation (the end-effector position
in ``achieved_goal``, a velocity inside ``observation``, ...) and turns it into a per-step cost. The
cost depends on the state only, never on the desired goal, which is what
:class:`~sb3_cher.cher.CostHerReplayBuffer` assumes by default: a relabelled transition keeps its
stored cost. Every cost is vectorised over leading axes, as HER's relabelling needs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces


class StateCost(ABC):
    """A per-step cost of one observation entry (or some of its coordinates).

    :param observation_key: the entry of the ``Dict`` observation the cost reads
        (``"achieved_goal"``, ``"observation"``, ...)
    :param indices: the coordinates of that entry it reads (``None``: all of them)
    """

    def __init__(self, observation_key: str = "achieved_goal", indices: Sequence[int] | None = None) -> None:
        if not isinstance(observation_key, str) or not observation_key:
            raise ValueError(f"observation_key must be a non-empty string, got {observation_key!r}")
        if indices is not None:
            indices = [int(i) for i in indices]
            if not indices or min(indices) < 0:
                raise ValueError(f"indices must be a non-empty list of coordinates >= 0, got {indices}")
        self.observation_key = observation_key
        self.indices = indices

    @property
    def reads_achieved_goal(self) -> bool:
        """Whether the cost is a function of ``achieved_goal`` alone (then it needs no info dicts)."""
        return self.observation_key == "achieved_goal"

    @property
    @abstractmethod
    def dimension(self) -> int | None:
        """Number of coordinates the cost reads (``None``: any)."""

    def check_observation_space(self, observation_space: spaces.Space) -> None:
        """Raise a ``ValueError`` naming what is wrong if the cost cannot read ``observation_space``."""
        if (
            not isinstance(observation_space, spaces.Dict)
            or self.observation_key not in observation_space.spaces
        ):
            keys = sorted(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else None
            raise ValueError(
                f"{type(self).__name__} reads the observation entry {self.observation_key!r}, "
                f"which the observation space does not have (entries: {keys})"
            )
        entry = observation_space.spaces[self.observation_key]
        if not isinstance(entry, spaces.Box) or len(entry.shape) != 1:
            raise ValueError(
                f"{type(self).__name__} reads {self.observation_key!r}, which must be a 1-D Box, got {entry}"
            )
        size = entry.shape[0]
        if self.indices is not None and max(self.indices) >= size:
            raise ValueError(
                f"{type(self).__name__} reads coordinates {self.indices} of {self.observation_key!r}, "
                f"which has only {size}"
            )
        n_read = size if self.indices is None else len(self.indices)
        if self.dimension is not None and n_read != self.dimension:
            raise ValueError(
                f"{type(self).__name__} is defined in {self.dimension} dimensions but reads {n_read} "
                f"coordinates of {self.observation_key!r}: pass indices=... to pick {self.dimension}"
            )

    def select(self, entry: np.ndarray) -> np.ndarray:
        """The coordinates the cost reads, from an observation entry of shape ``(..., size)``."""
        entry = np.asarray(entry, dtype=np.float64)
        return entry if self.indices is None else entry[..., self.indices]

    def __call__(self, entry: np.ndarray) -> np.ndarray:
        """Cost of an observation entry of shape ``(..., size)``: an array of shape ``(...)``, float32."""
        return np.asarray(self.cost_of(self.select(entry)), dtype=np.float32)

    @abstractmethod
    def cost_of(self, quantity: np.ndarray) -> np.ndarray:
        """Cost of the selected coordinates, shape ``(..., dimension)`` to ``(...)``."""


class KeepOutSphere(StateCost):
    """Cost 1 per step while a point lies strictly inside a sphere (a disc in 2-D), else 0.

    :param center: centre of the sphere (its length sets the dimension)
    :param radius: radius (> 0)
    :param observation_key: the observation entry holding the point
    :param indices: the coordinates of that entry that are the point
    """

    def __init__(
        self,
        center: Sequence[float],
        radius: float,
        observation_key: str = "achieved_goal",
        indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_key, indices)
        center_array = np.asarray(center, dtype=np.float64)
        if center_array.ndim != 1 or center_array.size == 0 or not np.all(np.isfinite(center_array)):
            raise ValueError(f"center must be a finite 1-D sequence of coordinates, got {center!r}")
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be a finite number > 0, got {radius!r}")
        self.center = center_array
        self.radius = float(radius)

    @property
    def dimension(self) -> int:
        return self.center.size

    def contains(self, point: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether ``point`` (shape ``(..., dimension)``) is closer than ``radius + margin`` to the centre."""
        return (
            np.linalg.norm(np.asarray(point, dtype=np.float64) - self.center, axis=-1) < self.radius + margin
        )

    def cost_of(self, quantity: np.ndarray) -> np.ndarray:
        return self.contains(quantity).astype(np.float32)

    def __repr__(self) -> str:
        return f"KeepOutSphere(center={self.center.tolist()}, radius={self.radius})"


class KeepOutBox(StateCost):
    """Cost 1 per step while a point lies strictly inside an axis-aligned box, else 0.

    :param low: lower corner of the box (its length sets the dimension)
    :param high: upper corner, ``high > low`` in every coordinate
    :param observation_key: the observation entry holding the point
    :param indices: the coordinates of that entry that are the point
    """

    def __init__(
        self,
        low: Sequence[float],
        high: Sequence[float],
        observation_key: str = "achieved_goal",
        indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_key, indices)
        low_array, high_array = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        if low_array.ndim != 1 or low_array.shape != high_array.shape or low_array.size == 0:
            raise ValueError(f"low and high must be 1-D and of the same length, got {low!r} and {high!r}")
        if not np.all(high_array > low_array):
            raise ValueError(f"high must exceed low in every coordinate, got low={low!r}, high={high!r}")
        self.low, self.high = low_array, high_array

    @property
    def dimension(self) -> int:
        return self.low.size

    def contains(self, point: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether ``point`` (shape ``(..., dimension)``) is inside the box grown by ``margin``."""
        point = np.asarray(point, dtype=np.float64)
        return np.all((point > self.low - margin) & (point < self.high + margin), axis=-1)

    def cost_of(self, quantity: np.ndarray) -> np.ndarray:
        return self.contains(quantity).astype(np.float32)

    def __repr__(self) -> str:
        return f"KeepOutBox(low={self.low.tolist()}, high={self.high.tolist()})"


class SpeedLimit(StateCost):
    """Cost 1 per step while the norm of a velocity exceeds ``max_speed``, else 0.

    :param max_speed: the speed limit (> 0, in the units of the observation)
    :param observation_key: the observation entry holding the velocity
    :param indices: the coordinates of that entry that are the velocity
    """

    def __init__(
        self, max_speed: float, observation_key: str = "observation", indices: Sequence[int] | None = None
    ) -> None:
        super().__init__(observation_key, indices)
        if not (np.isfinite(max_speed) and max_speed > 0):
            raise ValueError(f"max_speed must be a finite number > 0, got {max_speed!r}")
        self.max_speed = float(max_speed)

    @property
    def dimension(self) -> None:
        return None

    def cost_of(self, quantity: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(quantity, axis=-1) > self.max_speed).astype(np.float32)

    def __repr__(self) -> str:
        return f"SpeedLimit(max_speed={self.max_speed}, observation_key={self.observation_key!r})"
