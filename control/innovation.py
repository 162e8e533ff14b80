"""Which one-step error a safety filter adapts to: chosen state components, averaged over periods, and
measured by the sensor rather than by the state estimate.

A filter's mismatch estimate (:class:`control.safety.AdaptiveCBF`'s ``delta_hat``) is fed the one-step
prediction error ``||x_obs - x_pred||``. Two refinements matter on a real sensor:

* **Components.** A safe set that reads some components only (a tube on the tip's (x, y)) needs a bound on
  the error of those components, not on the whole state's norm (which mixes metres, metres per second and
  radians).
* **Averaging.** Sensor noise enters each one-step error twice (in the state the prediction starts from
  and in the measurement it is compared with), which would keep a running maximum near the noise's upper
  tail although noise is not a model mismatch. An exponential average (weight ``smoothing`` per period) of
  the innovation ``z - x_pred`` lets a persistent mismatch through and averages zero-mean noise out.

The measurement compared with the prediction is :attr:`InnovationAverage.measurement` when the caller sets
it for the period (the raw sensor reading, or one carried forward over a known latency, see
:class:`control.observer.AlphaBetaObserver`), else the observed state's components.
"""

from __future__ import annotations

import numpy as np
import torch

from softsim.params import check_scalar

__all__ = ["InnovationAverage"]


class InnovationAverage:
    """The observed state a filter adapts to, from chosen components' averaged innovation.

    Args:
        components: indices of the state components the error is measured on; ``None``: all of them. A
            sequence of index sequences makes groups (e.g. the (x, y) of several tracked points): the error
            is then the largest group's norm (:meth:`error`), the one a bound per point covers.
        smoothing: weight of the newest innovation in the average, in (0, 1] (1: the raw error).

    With ``components=None`` and ``smoothing=1`` and no :attr:`measurement`, the states pass unchanged.
    """

    def __init__(self, components=None, smoothing: float = 1.0):
        self.groups = None
        if components is not None:
            grouped = len(components) > 0 and all(np.ndim(c) == 1 for c in components)
            if grouped:
                self.groups = [np.asarray(c, dtype=np.int64) for c in components]
                if any(g.size == 0 for g in self.groups):
                    raise ValueError(f"error components = {components!r}: every group must name a component")
            idx = np.concatenate(self.groups) if grouped else np.asarray(components, dtype=np.int64).reshape(-1)
            if idx.size == 0 or idx.min() < 0 or len(set(idx.tolist())) != idx.size:
                raise ValueError(f"error components = {components!r} must be distinct indices >= 0")
            if grouped:  # positions of each group's components in the state
                self.groups = [torch.as_tensor(g) for g in self.groups]
            components = idx
        self.components = components
        self.smoothing = check_scalar("error smoothing", smoothing, "1", low=0.0, high=1.0, low_open=True)
        self.measurement = None
        """The sensor's values of the components this period (set by the caller), or ``None``."""
        self._average = None

    @property
    def active(self) -> bool:
        """Whether the states are changed at all."""
        return self.components is not None or self.smoothing != 1.0 or self.measurement is not None

    def reset(self) -> None:
        """Forget the average."""
        self._average = None

    def error(self, difference) -> float:
        """The one-step error of ``x_obs - x_pred`` (a float64 tensor or array over the state): its norm, or
        with groups the largest group norm."""
        d = torch.as_tensor(difference, dtype=torch.float64).reshape(-1)
        if self.groups is None:
            return float(d.norm())
        return max(float(d[g].norm()) for g in self.groups)

    def __call__(self, observed_state, predicted_state):
        """``(observed, predicted)``: the predicted state with its components replaced by the prediction plus
        the averaged innovation, and the predicted state (float64 tensors); the inputs unchanged if not
        :attr:`active`."""
        if not self.active:
            return observed_state, predicted_state
        predicted = torch.as_tensor(predicted_state, dtype=torch.float64).reshape(-1)
        idx = slice(None) if self.components is None else torch.as_tensor(self.components)
        source = observed_state if self.measurement is None else self.measurement
        measured = torch.as_tensor(source, dtype=torch.float64).reshape(-1)
        if self.measurement is None:
            measured = measured[idx]
        xp = predicted[idx]
        if measured.shape != xp.shape:
            raise ValueError(f"the measurement has {measured.numel()} entries, the error components {xp.numel()}")
        r = measured - xp
        if self._average is None:
            self._average = r
        else:
            self._average = self._average + self.smoothing * (r - self._average)
        observed = predicted.clone()
        observed[idx] = xp + self._average
        return observed, predicted
