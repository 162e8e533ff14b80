"""Checks for configuration values and per-world parameter arrays.

Every config dataclass validates its fields with these helpers, so a bad value fails at construction
with the field's name, its unit and the allowed range, before anything reaches a kernel.
"""

from __future__ import annotations

import math

import numpy as np


def check_scalar(
    name: str, value, unit: str, *, low: float = -math.inf, high: float = math.inf, low_open: bool = False
) -> float:
    """Return ``value`` as a float if it is finite and in range, else raise ``ValueError``.

    Args:
        name: field name used in the message.
        value: the value to check.
        unit: SI unit shown in the message.
        low, high: allowed range.
        low_open: if true the lower bound itself is excluded (``value > low``).
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number [{unit}], got {value!r}") from None
    lo_ok = v > low if low_open else v >= low
    if not math.isfinite(v) or not lo_ok or v > high:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} = {value!r} {unit} is outside the allowed range {bracket}{low}, {high}] {unit}")
    return v


def check_positive(name: str, value, unit: str) -> float:
    """A finite value strictly greater than zero."""
    return check_scalar(name, value, unit, low=0.0, low_open=True)


def check_nonnegative(name: str, value, unit: str) -> float:
    """A finite value greater than or equal to zero."""
    return check_scalar(name, value, unit, low=0.0)


def per_world(
    name: str,
    value,
    world_count: int,
    trailing: tuple[int, ...] = (),
    *,
    unit: str = "",
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
) -> np.ndarray:
    """Normalise a per-world parameter to shape ``(P, *trailing)`` with ``P`` in ``{1, world_count}``.

    A scalar (or an array of shape ``trailing``) becomes ``P = 1`` and is shared by every world; an array
    with a leading axis of 1 or ``world_count`` is kept. Kernels read entry ``w % P``. Values must be
    finite and inside the range.
    """
    a = np.asarray(value, dtype=np.float64)
    if a.shape == trailing:
        a = a.reshape((1, *trailing))
    if a.ndim != len(trailing) + 1 or a.shape[1:] != trailing or a.shape[0] not in (1, world_count):
        raise ValueError(
            f"{name} must have shape {trailing or '()'}, (1, ...) or ({world_count}, ...) "
            f"for world_count={world_count}; got {a.shape}"
        )
    lo_bad = a <= low if low_open else a < low
    bad = ~np.isfinite(a) | lo_bad | (a > high)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        bracket = "(" if low_open else "["
        raise ValueError(
            f"{name}[{', '.join(map(str, idx))}] = {float(a[idx])!r} {unit} is outside the allowed range "
            f"{bracket}{low}, {high}] {unit}"
        )
    return a
