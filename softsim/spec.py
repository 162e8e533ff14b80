"""The one small type that describes observations and actions across softsim, control and bridges."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Spec:
    """Names, units and bounds of a flat vector of observations or actions.

    Attributes:
        names: One name per component, e.g. ``("tip_x", "tip_y", "tip_z")``.
        units: One SI unit per component, e.g. ``("m", "m", "m")``.
        low: Lower bound per component (``-inf`` where unbounded).
        high: Upper bound per component (``+inf`` where unbounded).
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self):
        n = len(self.names)
        for field in ("units", "low", "high"):
            if len(getattr(self, field)) != n:
                raise ValueError(f"Spec.{field} has {len(getattr(self, field))} entries, names has {n}")
        lo, hi = np.asarray(self.low, float), np.asarray(self.high, float)
        if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
            raise ValueError(f"Spec bounds must satisfy low <= high without NaN: low={self.low}, high={self.high}")

    @property
    def dim(self) -> int:
        """Number of components."""
        return len(self.names)

    @property
    def low_array(self) -> np.ndarray:
        return np.asarray(self.low, dtype=np.float64)

    @property
    def high_array(self) -> np.ndarray:
        return np.asarray(self.high, dtype=np.float64)

    def check(self, values, what: str = "value") -> np.ndarray:
        """Validate a ``(..., dim)`` array: right last axis, finite, inside ``[low, high]``.

        Returns the values as a float64 array. Nothing is clamped: a component out of range raises.

        Raises:
            ValueError: naming the first offending component, its value and its allowed range.
        """
        a = np.asarray(values, dtype=np.float64)
        if a.ndim == 0 or a.shape[-1] != self.dim:
            raise ValueError(f"{what} must have last axis {self.dim} ({', '.join(self.names)}), got shape {a.shape}")
        flat = a.reshape(-1, self.dim)
        bad = ~np.isfinite(flat)
        bad |= flat < self.low_array
        bad |= flat > self.high_array
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ValueError(
                f"{what} {self.names[col]} = {float(flat[row, col])!r} {self.units[col]} is outside the allowed "
                f"range [{self.low[col]}, {self.high[col]}] {self.units[col]}"
            )
        return a
