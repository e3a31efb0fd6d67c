"""Argument checks shared by the environments: each refuses bad input with a message naming it.

``float("400")`` is 400.0 and ``bool("no")`` is True, so the environments never coerce an argument they
have not checked: a string where a number belongs, a non-integral pixel count, a flag that is not a
bool or a misspelt ``reset`` option is a ``ValueError`` that names the argument and the value.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from sb3_cher.common.so3 import validate_real


def _describe(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


#: A finite real number (not a bool, a string or an array) as a float, else a ``ValueError`` naming it:
#: the package's one such check (:func:`sb3_cher.common.so3.validate_real`).
real_number = validate_real


def positive_number(value: Any, name: str, unit: str = "") -> float:
    """A finite real number > 0 (see :func:`real_number`)."""
    number = real_number(value, name, unit)
    if number <= 0:
        raise ValueError(f"{name} must be a positive number{unit}, got {value!r}")
    return number


def non_negative_number(value: Any, name: str, unit: str = "") -> float:
    """A finite real number >= 0 (see :func:`real_number`)."""
    number = real_number(value, name, unit)
    if number < 0:
        raise ValueError(f"{name} must be a non-negative number{unit}, got {value!r}")
    return number


def number_in_range(value: Any, name: str, low: float, high: float, unit: str = "") -> float:
    """A finite real number in ``[low, high]`` (see :func:`real_number`)."""
    number = real_number(value, name, unit)
    if not low <= number <= high:
        raise ValueError(f"{name} must lie in [{low}, {high}]{unit}, got {value!r}")
    return number


def integer(value: Any, name: str, minimum: int | None = None) -> int:
    """``value`` as an int if it is an integer (or an integral float such as ``100.0``) >= ``minimum``.

    :raises ValueError: for bools, strings, non-integral numbers (``1.5`` pixels) and values below
        ``minimum``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be an integer, got {_describe(value)}")
    if not (np.isfinite(float(value)) and float(value) == int(value)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    result = int(value)
    if minimum is not None and result < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return result


def flag(value: Any, name: str) -> bool:
    """``value`` if it is a bool (``True``/``False`` or a numpy bool).

    :raises ValueError: for anything else: ``bool("no")`` is True, so a string is never read as a flag.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {_describe(value)}")
    return bool(value)


def reset_options(options: Any, allowed: Iterable[str], env_name: str) -> dict[str, Any]:
    """The ``reset(options=...)`` mapping as a dict, if every key is one of ``allowed``.

    :raises ValueError: if ``options`` is neither ``None`` nor a mapping, or has a key this env does not
        read (a misspelt key would otherwise be ignored without a word).
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"{env_name}.reset options must be a dict or None, got {_describe(options)}")
    allowed = tuple(allowed)
    unknown = sorted(str(key) for key in options if key not in allowed)
    if unknown:
        accepted = f"the accepted keys are {list(allowed)}" if allowed else "it accepts none"
        raise ValueError(f"unknown {env_name}.reset option(s) {unknown}; {accepted}")
    return dict(options)


def real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers (no complex, strings or objects).

    :raises ValueError: otherwise (``np.asarray(complex, dtype=float)`` would drop the imaginary part).
    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nested sequences
        raise ValueError(f"{name} must be an array of real numbers, got {value!r}") from error
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}: {value!r}")
    return array.astype(np.float64, copy=False)


def goal_pair(achieved_goal: Any, desired_goal: Any, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate a batch of goals for ``compute_reward``: real, finite, last dimension ``size``, and the
    same shape (or one of them a single ``(size,)`` goal, broadcast over the other's batch).

    A ``(5, 6)`` batch against a ``(5, 1, 6)`` one would broadcast to a ``(5, 5)`` reward without a word,
    and a NaN goal would be scored as a failure: both are refused.

    :raises ValueError: naming what is wrong.
    """
    achieved = real_array(achieved_goal, "achieved_goal")
    desired = real_array(desired_goal, "desired_goal")
    if achieved.shape[-1:] != (size,) or desired.shape[-1:] != (size,):
        raise ValueError(
            f"goals must have a last dimension of {size}, got achieved_goal {achieved.shape} and "
            f"desired_goal {desired.shape}"
        )
    if achieved.shape != desired.shape and (size,) not in (achieved.shape, desired.shape):
        raise ValueError(
            f"achieved_goal and desired_goal must have the same shape (or one be a single ({size},) "
            f"goal), got {achieved.shape} and {desired.shape}"
        )
    if not (np.isfinite(achieved).all() and np.isfinite(desired).all()):
        raise ValueError("achieved_goal and desired_goal must be finite (they contain NaN or inf)")
    return achieved, desired
