"""Checks of configuration values, shared by the config dataclasses (one wording for all).

Each raises :class:`~cbf_safety.core.errors.ConfigError` naming the value and what it must be.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError


def shown(value: Any) -> str:
    """Return a value as a user reads it: numbers with :g, arrays and lists as [a, b, c]."""
    if isinstance(value, (np.ndarray, list, tuple)):
        try:
            items = np.asarray(value, dtype=float).ravel()
        except (TypeError, ValueError):
            return repr(value)
        return '[' + ', '.join(f'{x:g}' for x in items) + ']'
    if isinstance(value, (float, np.floating)):
        return f'{float(value):g}'
    return repr(value)


def all_finite(x: np.ndarray) -> bool:
    """Tell whether every entry of a small float array is finite, without a numpy warning.

    Python's ``math.isfinite`` over the entries: no ``RuntimeWarning`` for an Inf or NaN (a
    bad sample is refused with its own log line, not a stray numpy message), and faster
    than ``np.isfinite(x).all()`` on the few numbers of a sample or a joint vector
    (0.7 µs for 6 against 1.8 µs for the ``x·(x − x)`` trick, measured).
    """
    return all(map(math.isfinite, x.reshape(-1).tolist()))


def positive(name: str, value: Any) -> float:
    """Return ``value`` as a float if it is finite and > 0, else raise ConfigError."""
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        raise ConfigError(f'{name} must be a finite number > 0, got {shown(value)}')
    return number


def nonnegative(name: str, value: Any) -> float:
    """Return ``value`` as a float if it is finite and >= 0, else raise ConfigError."""
    number = float(value)
    if not math.isfinite(number) or number < 0.0:
        raise ConfigError(f'{name} must be a finite number >= 0, got {shown(value)}')
    return number


def fields_positive(config: Any, names: Iterable[str]) -> None:
    """Check that each named attribute of ``config`` is finite and > 0."""
    for name in names:
        positive(name, getattr(config, name))


def fields_nonnegative(config: Any, names: Iterable[str]) -> None:
    """Check that each named attribute of ``config`` is finite and >= 0."""
    for name in names:
        nonnegative(name, getattr(config, name))


def finite_vector(name: str, value: ArrayLike, size: int, unit: str = '') -> np.ndarray:
    """Return ``value`` as a float array of ``size`` finite numbers, else raise ConfigError.

    Args:
        name: the value's name, for the message.
        value: the value.
        size: how many numbers it must have.
        unit: what they are, for the message, e.g. ``'x, y, z in m'``.
    """
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.isfinite(array).all():
        what = f' ({unit})' if unit else ''
        raise ConfigError(f'{name} must be {size} finite numbers{what}, got {shown(value)}')
    return array
