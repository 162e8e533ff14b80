"""Baselines the generic controller is compared with, and an exact linear model to verify it on.

- :class:`PID`: a decoupled PID per action component with input saturation and anti-windup.
- :class:`PassThroughFilter`: the generic controller without the CBF (it reports ``h`` but never
  intervenes); ``GenericController(model, sampler, safety_filter=None)`` is the same without the reports.
- :class:`LinearModel`: ``x_(k+1) = A x_k + B u_k``, an exact :class:`control.dynamics.DynamicsModel` (double
  and single integrators as closed forms), the analytic test system of the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from control.innovation import InnovationAverage
from control.safety import FilterDecision, PendingDecision, SafeSet, select
from softsim.params import check_positive

__all__ = ["LinearModel", "PID", "PIDRecord", "PassThroughFilter"]


class LinearModel:
    """Discrete-time linear dynamics ``x_(k+1) = A x_k + B u_k`` with a zero-order hold over ``dt``.

    Args:
        A: ``(n, n)`` state matrix of one control period.
        B: ``(n, m)`` input matrix of one control period.
        dt: control period [s], > 0.
        device, dtype: where and in which precision the rollout runs.
    """

    def __init__(self, A, B, *, dt: float, device="cpu", dtype=torch.float32):
        A = np.asarray(A, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ValueError(f"A must be (n, n) and B (n, m), got {A.shape} and {B.shape}")
        if not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise ValueError("A and B must be finite")
        self.state_dim, self.action_dim = B.shape
        self.dt = check_positive("dt", dt, "s")
        self.A = A
        self.B = B
        self._At = torch.as_tensor(A.T, dtype=dtype, device=device)
        self._Bt = torch.as_tensor(B.T, dtype=dtype, device=device)

    @classmethod
    def double_integrator(cls, dim: int, *, dt: float, **kw) -> LinearModel:
        """Point mass in ``dim`` axes, state ``(p, v)``, input acceleration ``a`` [m/s^2].

        Exact zero-order-hold discretisation: ``p' = p + dt v + dt^2/2 a``, ``v' = v + dt a``.
        """
        eye, zero = np.eye(dim), np.zeros((dim, dim))
        A = np.block([[eye, dt * eye], [zero, eye]])
        B = np.vstack([0.5 * dt * dt * eye, dt * eye])
        return cls(A, B, dt=dt, **kw)

    @classmethod
    def single_integrator(cls, dim: int, *, dt: float, **kw) -> LinearModel:
        """Kinematic point, state ``p`` [m], input velocity ``v`` [m/s]: ``p' = p + dt v`` (exact)."""
        return cls(np.eye(dim), dt * np.eye(dim), dt=dt, **kw)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One period: ``(..., n), (..., m) -> (..., n)``."""
        return x @ self._At.to(x) + u @ self._Bt.to(x)

    def rollout(self, x0: torch.Tensor, U: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
        """``(K, n), (K, H, m) -> (K, H, n)``; ``X[:, k]`` is the state after ``U[:, k]``.

        An optional ``offset`` ``(K, n)`` is added after every step: ``x_(k+1) = A x_k + B u_k + d``.
        """
        K, H, m = U.shape
        if x0.shape != (K, self.state_dim) or m != self.action_dim:
            raise ValueError(
                f"rollout expects x0 ({K}, {self.state_dim}) and U ({K}, H, {self.action_dim}), "
                f"got {tuple(x0.shape)} and {tuple(U.shape)}"
            )
        if offset is not None and offset.shape != (K, self.state_dim):
            raise ValueError(f"offset must have shape ({K}, {self.state_dim}), got {tuple(offset.shape)}")
        At, Bt = self._At.to(U), self._Bt.to(U)
        BU = U @ Bt  # (K, H, n): the input's contribution of every step in one matmul
        if offset is not None:
            BU = BU + offset.to(BU)[:, None]
        X = torch.empty((K, H, self.state_dim), dtype=U.dtype, device=U.device)
        x = x0
        for k in range(H):
            x = torch.addmm(BU[:, k], x, At)
            X[:, k] = x
        return X


class PassThroughFilter:
    """The controller without the CBF: always keeps the cost optimum.

    With a ``safe_set`` it still reports ``h`` of the observed state and ``min_j h(x_j)`` of the optimum,
    so runs with and without the filter give the same metrics; ``error_components`` and ``error_smoothing``
    as :class:`control.safety.AdaptiveCBF`'s, so that it reports the same one-step error.
    """

    def __init__(self, safe_set: SafeSet | None = None, *, error_components=None, error_smoothing: float = 1.0):
        self.safe_set = safe_set
        self.innovation = InnovationAverage(error_components, error_smoothing)
        """What the reported one-step error is measured on, as :class:`control.safety.AdaptiveCBF`'s."""
        self.last_error = math.nan

    def reset(self) -> None:
        """Forget the innovation average."""
        self.innovation.reset()
        self.last_error = math.nan

    def update(self, observed_state, predicted_state) -> float:
        """Return (and keep) the one-step prediction error (on :attr:`innovation`'s terms); nothing adapts."""
        observed_state, predicted_state = self.innovation(observed_state, predicted_state)
        xo = torch.as_tensor(observed_state, dtype=torch.float64).reshape(-1)
        xp = torch.as_tensor(predicted_state, dtype=torch.float64).reshape(-1)
        self.last_error = self.innovation.error(xo - xp)
        return self.last_error

    @torch.inference_mode()
    def filter(self, x0, X, U, optimum_index: int, *, step: int = 0) -> FilterDecision:
        """Return the optimum; report ``h`` when a safe set is given."""
        return self.decide(x0, X, U, optimum_index, step=step).resolve()

    @torch.inference_mode()
    def decide(self, x0, X, U, optimum_index, *, step: int = 0) -> PendingDecision:
        """:meth:`filter` as a :class:`control.safety.PendingDecision` (no host round trip)."""
        opt = torch.as_tensor(optimum_index, device=X.device).long().reshape(())
        values = [opt.to(torch.float64)]
        if self.safe_set is not None:
            steps = step + 1 + torch.arange(X.shape[1], device=X.device)
            values.append(self.safe_set.h(select(X, opt), step=steps).amin().to(torch.float64))
            values.append(torch.as_tensor(self.safe_set.h(x0, step=step), device=X.device).to(torch.float64))
        readback = torch.stack(values)

        def finish(v) -> FilterDecision:
            min_h, h_now = (float(v[1]), float(v[2])) if self.safe_set is not None else (math.nan, math.nan)
            return FilterDecision(int(v[0]), False, False, min_h, h_now, None, None)

        return PendingDecision(index=opt, admissible=None, readback=readback, finish=finish)


@dataclass(frozen=True)
class PIDRecord:
    """What one :meth:`PID.step` did."""

    error: np.ndarray
    """``reference - measurement`` per action component."""
    unsaturated: np.ndarray
    """The PID output before saturation."""
    saturated: np.ndarray
    """Bool per component: the output hit a limit."""
    integral: np.ndarray
    """The integral state after the step [error unit * s]."""


def _gain(name: str, value, m: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    a = np.full(m, float(a)) if a.ndim == 0 else a
    if a.shape != (m,) or not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"{name} must be finite and >= 0 (allowed [0, inf)), scalar or ({m},); got {value!r}")
    return a


class PID:
    """Decoupled PID with input saturation and conditional-integration anti-windup.

    For each action component ``i``: ``e_i = r_i - x[measured_indices[i]]`` and
    ``u_i = sat(kp_i e_i + ki_i I_i + kd_i D_i)`` with the derivative taken on the measurement,
    ``D_i = -(y_i - y_i,prev)/dt`` (no derivative kick on reference steps; 0 on the first step). With
    ``anti_windup`` the integral does not grow while the output is saturated and the error pushes further
    into the limit (conditional integration, Astrom & Hagglund, "Advanced PID Control", 2006, §3.5).

    Args:
        kp, ki, kd: gains, scalar or ``(m,)``, >= 0 [action unit per error unit, per error unit s, per error
            unit/s].
        dt: control period [s], > 0.
        action_low, action_high: saturation limits [action unit], scalar or ``(m,)``, ``low <= high``.
        measured_indices: ``(m,)`` state components each action component regulates.
        reference: ``(m,)`` set-points [state units].
        anti_windup: enable conditional integration.
    """

    def __init__(self, *, kp, ki, kd, dt, action_low, action_high, measured_indices, reference, anti_windup=True):
        idx = np.atleast_1d(np.asarray(measured_indices))
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer) or (idx < 0).any():
            raise ValueError(f"measured_indices must be a 1-D array of integers >= 0, got {measured_indices!r}")
        m = idx.size
        self.measured_indices = idx.astype(np.int64)
        self.kp, self.ki, self.kd = _gain("kp", kp, m), _gain("ki", ki, m), _gain("kd", kd, m)
        self.dt = check_positive("dt", dt, "s")
        lo = np.asarray(action_low, dtype=np.float64) * np.ones(m)
        hi = np.asarray(action_high, dtype=np.float64) * np.ones(m)
        if lo.shape != (m,) or hi.shape != (m,) or np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
            raise ValueError(f"action limits must satisfy low <= high without NaN: low={lo}, high={hi}")
        self.action_low, self.action_high = lo, hi
        self.anti_windup = bool(anti_windup)
        self.set_reference(reference)
        self.reset()

    def set_reference(self, reference) -> None:
        """Replace the set-points ``(m,)``."""
        r = np.asarray(reference, dtype=np.float64).reshape(-1)
        if r.shape != self.measured_indices.shape or not np.isfinite(r).all():
            raise ValueError(f"reference must be finite with shape {self.measured_indices.shape}, got {r.shape}")
        self.reference = r

    def reset(self, seed: int | None = None) -> None:
        """Clear the integral and derivative memory (``seed`` is accepted for interface parity; PID draws nothing)."""
        self.integral = np.zeros_like(self.reference)
        self._y_prev = None

    def step(self, obs_state) -> tuple[np.ndarray, PIDRecord]:
        """One period: ``(n,)`` observed state -> ``(m,)`` saturated input and a :class:`PIDRecord`.

        Raises:
            ValueError: on a non-finite state or one too short for ``measured_indices``.
        """
        x = np.asarray(obs_state, dtype=np.float64).reshape(-1)
        if x.size <= self.measured_indices.max():
            raise ValueError(
                f"obs_state has {x.size} entries, measured_indices needs {self.measured_indices.max() + 1}"
            )
        if not np.isfinite(x).all():
            raise ValueError(f"obs_state[{int(np.argmin(np.isfinite(x)))}] is not finite")
        y = x[self.measured_indices]
        e = self.reference - y
        d = np.zeros_like(y) if self._y_prev is None else -(y - self._y_prev) / self.dt
        self._y_prev = y
        trial = self.integral + e * self.dt
        raw = self.kp * e + self.ki * trial + self.kd * d
        if self.anti_windup:
            winding = ((raw > self.action_high) & (e > 0)) | ((raw < self.action_low) & (e < 0))
            trial = np.where(winding, self.integral, trial)
            raw = self.kp * e + self.ki * trial + self.kd * d
        self.integral = trial
        u = np.clip(raw, self.action_low, self.action_high)
        return u, PIDRecord(e, raw, (raw > self.action_high) | (raw < self.action_low), trial.copy())
