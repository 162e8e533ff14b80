"""The task costs SBMPC minimises: the :class:`Cost` protocol (``J = sum_k running(x_k, u_k) + terminal(x_H)``
per candidate), :class:`FunctionCost` from plain functions and the diagonal :class:`QuadraticCost` tracking a
reference. Sets a cost penalises on top are :mod:`control.soft_sets`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import torch

__all__ = ["Cost", "FunctionCost", "QuadraticCost"]


@runtime_checkable
class Cost(Protocol):
    """The task cost SBMPC minimises: ``J = sum_k running(x_k, u_k) + terminal(x_H)``."""

    def running(self, X: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Stage costs ``(K, H)`` of predictions ``X`` (K, H, n) under inputs ``U`` (K, H, m)."""
        ...

    def terminal(self, x_last: torch.Tensor) -> torch.Tensor:
        """Terminal cost ``(K,)`` of the last predicted states ``(K, n)``."""
        ...


class FunctionCost:
    """A :class:`Cost` from plain functions.

    Args:
        running: ``running(X, U) -> (K, H)`` stage costs.
        terminal: ``terminal(x_last) -> (K,)``; ``None`` means no terminal cost.
    """

    def __init__(self, running: Callable, terminal: Callable | None = None):
        if not callable(running) or (terminal is not None and not callable(terminal)):
            raise ValueError("FunctionCost needs callable running (and terminal, when given)")
        self._running = running
        self._terminal = terminal

    def running(self, X, U):
        return self._running(X, U)

    def terminal(self, x_last):
        if self._terminal is None:
            return x_last.new_zeros(x_last.shape[0])
        return self._terminal(x_last)


def _weight_vector(name: str, value, length: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(length, float(a))
    if a.shape != (length,):
        raise ValueError(f"{name} must be a scalar or have shape ({length},), got {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"{name} must be finite and >= 0 (allowed range [0, inf)), got {a.tolist()}")
    return a


class QuadraticCost:
    """Diagonal quadratic tracking cost.

    ``l(x_k, u_k) = sum_i q_i (x_k,i - r_k,i)^2 + sum_j w_j u_k,j^2`` and
    ``terminal(x_H) = sum_i qf_i (x_H,i - r_H,i)^2``.

    Args:
        state_weight: ``q``, scalar or ``(n,)``, >= 0, in [1/state unit^2].
        action_weight: ``w``, scalar or ``(m,)``, >= 0, in [1/action unit^2].
        reference: ``r``, ``(n,)`` (a fixed goal) or ``(H, n)`` (a reference per horizon step).
        terminal_weight: ``qf``, scalar or ``(n,)``, >= 0; default 0 (no terminal cost).

    Raises:
        ValueError: on negative or non-finite weights or a reference with NaN or a bad shape.
    """

    def __init__(self, *, state_weight, action_weight, reference, terminal_weight=0.0):
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim not in (1, 2) or ref.shape[-1] == 0:
            raise ValueError(f"reference must have shape (n,) or (H, n), got {ref.shape}")
        self.state_dim = ref.shape[-1]
        self._q = _weight_vector("state_weight", state_weight, self.state_dim)
        self._qf = _weight_vector("terminal_weight", terminal_weight, self.state_dim)
        w = np.asarray(action_weight, dtype=np.float64)
        self._w_scalar = w.ndim == 0
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(f"action_weight must be finite and >= 0 (allowed range [0, inf)), got {w.tolist()}")
        self._w = w
        self._cache: dict = {}
        self.set_reference(ref)

    def set_reference(self, reference) -> None:
        """Replace the reference: ``(n,)`` or ``(H, n)``, finite."""
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim not in (1, 2) or ref.shape[-1] != self.state_dim:
            raise ValueError(f"reference must have shape ({self.state_dim},) or (H, {self.state_dim}), got {ref.shape}")
        if not np.isfinite(ref).all():
            raise ValueError("reference must be finite")
        same_shape = getattr(self, "_ref", None) is not None and self._ref.shape == ref.shape
        self._ref = ref
        if same_shape:  # in place: a controller replaying its period as a CUDA graph reads it there
            with torch.inference_mode():  # the cached tensors are made inside evaluate's inference mode
                for _q, _qf, _w, r in self._cache.values():
                    r.copy_(torch.as_tensor(ref, dtype=r.dtype))
        else:
            self._cache = {}

    def _tensors(self, like: torch.Tensor):
        key = (like.device, like.dtype)
        if key not in self._cache:

            def t(a):
                return torch.as_tensor(a, dtype=like.dtype, device=like.device)

            self._cache[key] = (t(self._q), t(self._qf), t(self._w), t(self._ref))
        return self._cache[key]

    def running(self, X, U):
        q, _, w, ref = self._tensors(X)
        if ref.ndim == 2 and ref.shape[0] != X.shape[1]:
            raise ValueError(f"reference has {ref.shape[0]} steps, the horizon has {X.shape[1]}")
        if not self._w_scalar and w.shape[0] != U.shape[-1]:
            raise ValueError(f"action_weight has {w.shape[0]} entries, actions have {U.shape[-1]}")
        d = X - ref
        d = d * d if d.requires_grad else d.square_()  # in place unless autograd needs d
        stage = d @ q  # one matrix-vector product instead of a multiply and a reduction over (K, H, n)
        if self._w_scalar:
            return stage + w * (U * U).sum(-1) if float(self._w) != 0.0 else stage
        return stage + (U * U) @ w

    def terminal(self, x_last):
        _, qf, _, ref = self._tensors(x_last)
        r = ref[-1] if ref.ndim == 2 else ref
        d = x_last - r
        return (d * d) @ qf
