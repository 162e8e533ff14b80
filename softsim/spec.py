"""The one small type that describes observations and actions across softsim, control and bridges."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softsim.tensors import is_tensor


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

        Returns the values as a float64 array; a torch tensor is checked where it lives (on CUDA only
        the verdict is read back) and returned as a float64 tensor on its device. Nothing is clamped: a
        component out of range raises.

        Raises:
            ValueError: naming the first offending component, its value and its allowed range.
        """
        if is_tensor(values):
            return self._check_tensor(values, what)
        a = np.asarray(values, dtype=np.float64)
        if a.ndim == 0 or a.shape[-1] != self.dim:
            raise ValueError(f"{what} must have last axis {self.dim} ({', '.join(self.names)}), got shape {a.shape}")
        flat = a.reshape(-1, self.dim)
        bad = ~np.isfinite(flat)
        bad |= flat < self.low_array
        bad |= flat > self.high_array
        if bad.any():
            row, col = np.argwhere(bad)[0]
            self._raise_outside(what, col, float(flat[row, col]))
        return a

    def _check_tensor(self, values, what: str):
        import torch

        a = values.detach().to(torch.float64)
        if a.ndim == 0 or a.shape[-1] != self.dim:
            raise ValueError(
                f"{what} must have last axis {self.dim} ({', '.join(self.names)}), got shape {tuple(a.shape)}"
            )
        flat = a.reshape(-1, self.dim)
        bad = ~torch.isfinite(flat)
        for col, (low, high) in enumerate(zip(self.low, self.high, strict=True)):  # scalar bounds: no upload
            bad[:, col] |= (flat[:, col] < low) | (flat[:, col] > high)
        if bool(bad.any()):
            row, col = (int(i) for i in torch.nonzero(bad)[0])
            self._raise_outside(what, col, float(flat[row, col]))
        return a

    def _raise_outside(self, what: str, col: int, value: float):
        raise ValueError(
            f"{what} {self.names[col]} = {value!r} {self.units[col]} is outside the allowed "
            f"range [{self.low[col]}, {self.high[col]}] {self.units[col]}"
        )
