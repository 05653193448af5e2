"""
The checks of user-given parameters: each raises a ``ValueError`` that names the parameter and the accepted
range, before any model is built or any training starts.
"""

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np


def check_positive_int(value: Any, name: str) -> int:
    """``value`` as an ``int``, if it is an integer >= 1."""
    if isinstance(value, (bool, np.bool_)) or not _is_integer(value) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_non_negative_int(value: Any, name: str) -> int:
    """``value`` as an ``int``, if it is an integer >= 0."""
    if isinstance(value, (bool, np.bool_)) or not _is_integer(value) or value < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def check_positive(value: Any, name: str) -> float:
    """``value`` as a ``float``, if it is a number > 0."""
    if not _is_number(value) or not value > 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return float(value)


def check_non_negative(value: Any, name: str) -> float:
    """``value`` as a ``float``, if it is a number >= 0."""
    if not _is_number(value) or not value >= 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return float(value)


def check_probability(value: Any, name: str, meaning: str = "a probability") -> float:
    """``value`` as a ``float``, if it lies in [0, 1]."""
    if not _is_number(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1] ({meaning}), got {value!r}")
    return float(value)


def check_open_unit(value: Any, name: str) -> float:
    """``value`` as a ``float``, if it lies in the open interval (0, 1)."""
    if not _is_number(value) or not 0.0 < value < 1.0:
        raise ValueError(f"{name} must be in the open interval (0, 1), got {value!r}")
    return float(value)


def check_rate(value: Any, name: str) -> float:
    """``value`` as a ``float``, if it lies in the half-open interval (0, 1] (a rate that is never zero)."""
    if not _is_number(value) or not 0.0 < value <= 1.0:
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")
    return float(value)


def check_above_half(value: Any, name: str) -> float:
    """``value`` as a ``float``, if it lies in the open interval (0.5, 1) (a confidence threshold)."""
    if not _is_number(value) or not 0.5 < value < 1.0:
        raise ValueError(f"{name} must be in the open interval (0.5, 1), got {value!r}")
    return float(value)


def check_at_least(value: Any, name: str, minimum: float) -> float:
    """``value`` as a ``float``, if it is a number >= ``minimum``."""
    if not _is_number(value) or not value >= minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return float(value)


def check_choice(value: Any, name: str, choices: Iterable[str]) -> str:
    """``value``, if it is one of ``choices``."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(repr(choice) for choice in choices)}, got {value!r}")
    return value


def check_consistency(value: Any, name: str = "consistency") -> float:
    """A consistency C (or a teacher's correctness P) as a ``float``, if it lies in [0, 1]."""
    return check_probability(value, name, "the probability that a label is right")


def check_consistency_prior(value: Any, name: str = "consistency_prior") -> float:
    """A prior consistency (of a better-than-chance trainer) as a ``float``, if it lies in [0.5, 1)."""
    if not _is_number(value) or not 0.5 <= value < 1.0:
        raise ValueError(f"{name} must be in [0.5, 1), got {value!r}")
    return float(value)


def check_attenuation(value: Any, name: str = "attenuation") -> float:
    """An attenuation alpha as a ``float``, if it lies in the open interval (0, 1)."""
    return check_open_unit(value, name)


def check_bool(value: Any, name: str) -> bool:
    """``value`` as a ``bool``, if it is ``True`` or ``False``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_layer_sizes(sizes: Iterable[int] | None, name: str) -> list[int] | None:
    """``sizes`` as a list of ``int`` (``None`` stays ``None``), if every size is an integer >= 1."""
    if sizes is None:
        return None
    if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Iterable):
        raise ValueError(f"{name} must be a list of layer sizes >= 1, got {sizes!r}")
    sizes = list(sizes)
    if any(isinstance(size, (bool, np.bool_)) or not _is_integer(size) or size < 1 for size in sizes):
        raise ValueError(f"{name} must be a list of layer sizes >= 1, got {sizes!r}")
    return [int(size) for size in sizes]


def check_copy_seeds(seeds: Sequence[Any], n_copies: int, name: str = "seeds") -> list[Any]:
    """``seeds`` as a list, if it holds one seed per copy of a batched env: an integer >= 0 or None each."""
    seeds = list(seeds)
    if len(seeds) != n_copies:
        raise ValueError(f"{name} must hold one seed per copy ({n_copies}), got {len(seeds)}")
    for seed in seeds:
        if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"{name} must be integers >= 0 or None, got {seed!r}")
    return seeds


def check_copy_actions(actions: Any, n_copies: int, n_actions: int, name: str = "actions") -> np.ndarray:
    """``actions`` as an array, if it holds one integer action in ``[0, n_actions - 1]`` per copy of a batched env."""
    actions = np.asarray(actions)
    if actions.shape != (n_copies,) or actions.dtype.kind not in "iu":
        raise ValueError(
            f"{name} must be {n_copies} integers in [0, {n_actions - 1}], one per copy, "
            f"got shape {actions.shape} and dtype {actions.dtype}"
        )
    if actions.min() < 0 or actions.max() >= n_actions:
        raise ValueError(f"{name} must be in [0, {n_actions - 1}], got {actions}")
    return actions


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _is_integer(value: Any) -> bool:
    return _is_number(value) and float(value).is_integer()
