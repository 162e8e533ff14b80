"""State estimation between a sensor and a learned model: an alpha-beta observer whose process model is the
dynamics model, with an offset-free disturbance estimate and a known sensor latency.

A camera (or a motion-capture system) measures some positions of the robot; velocities would be its
finite differences, which multiply the sensor's noise by ``sqrt(2) / dt``. :class:`AlphaBetaObserver`
blends the controller's own prediction of the current state (the chosen candidate's first predicted state)
with the measurement instead, as a steady-state Kalman (alpha-beta) filter: with the innovation
``r = z - p_pred``, ``p = p_pred + alpha r`` and ``v = v_pred + (beta / dt) r``. State components measured
directly (e.g. stepper angles) are taken as they are. :class:`OffsetEstimate` integrates the same
innovation into the model's one-step bias ``d`` on this robot, which a rollout adds after every step
(``x_(k+1) = f(x_k, u_k) + d``: the standard offset-free MPC augmentation).

With a sensor ``delay`` of ``d`` periods, the measurement taken now shows the robot ``d`` periods ago: the
innovation compares it with the prediction made for that period, and corrects the current prediction
(made with the inputs already sent since): a delayed measurement update carried forward by the model.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch

from softsim.params import check_positive, check_scalar

__all__ = ["AlphaBetaObserver", "OffsetEstimate"]


def _indices(name: str, value, state_dim: int) -> np.ndarray:
    idx = np.asarray(value, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= state_dim or len(set(idx.tolist())) != idx.size):
        raise ValueError(f"{name} = {np.asarray(value).tolist()} must be distinct indices in [0, {state_dim})")
    return idx


class OffsetEstimate:
    """The model's one-step bias ``d`` (n,) on one robot, integrated from the position innovation.

    ``d_p <- d_p + gain r`` on the position components and ``d_v = d_p / dt`` on their velocities (a
    constant position bias per step is a velocity bias of ``d_p / dt``).

    Args:
        state_dim: n.
        position, velocity: indices of the measured positions and of their velocities (same length, or no
            velocities).
        gain: integration gain per period, in [0, 1] (0: ``d`` stays zero).
        dt: control period [s].
    """

    def __init__(self, *, state_dim: int, position, velocity=(), gain: float, dt: float):
        self.position = _indices("position", position, state_dim)
        self.velocity = _indices("velocity", velocity, state_dim)
        if self.velocity.size not in (0, self.position.size):
            raise ValueError("velocity must name one component per position, or none")
        self.gain = check_scalar("gain", gain, "1", low=0.0, high=1.0)
        self.dt = check_positive("dt", dt, "s")
        self.offset = torch.zeros(int(state_dim), dtype=torch.float64)
        """``d`` [state units], shape (n,): added to every predicted step."""

    def update(self, innovation) -> None:
        """Integrate one innovation ``r`` (one entry per position component)."""
        self.offset[self.position] += torch.as_tensor(self.gain * np.asarray(innovation, dtype=np.float64))
        if self.velocity.size:
            self.offset[self.velocity] = self.offset[self.position] / self.dt


class AlphaBetaObserver:
    """State estimate of one robot from a position sensor, directly measured components and the model's
    prediction of the current state.

    Args:
        state_dim: n, the model's state dimension.
        position: indices of the measured position components (the sensor's ``z``, in this order).
        velocity: indices of their velocities (same length), or none.
        direct: indices of components measured directly and taken as they are (e.g. actuator angles).
        position_gain: alpha in (0, 1] (1: the measurement as it is).
        velocity_gain: beta in [0, 2).
        dt: control period [s].
        delay: the sensor's latency in whole control periods, >= 0 (0: the measurement is of now).
        offset_gain: integration gain of :class:`OffsetEstimate` per period, in [0, 1] (0: no offset).

    Components that are neither measured nor directly given keep the model's prediction (zero at the start).
    """

    def __init__(
        self,
        *,
        state_dim: int,
        position,
        velocity=(),
        direct=(),
        position_gain: float,
        velocity_gain: float,
        dt: float,
        delay: int = 0,
        offset_gain: float = 0.0,
    ):
        if isinstance(state_dim, bool) or not isinstance(state_dim, int | np.integer) or state_dim < 1:
            raise ValueError(f"state_dim = {state_dim!r} must be an integer >= 1")
        self.state_dim = int(state_dim)
        self.position = _indices("position", position, state_dim)
        self.velocity = _indices("velocity", velocity, state_dim)
        self.direct = _indices("direct", direct, state_dim)
        if self.position.size == 0:
            raise ValueError("position must name at least one measured component")
        if self.velocity.size not in (0, self.position.size):
            raise ValueError("velocity must name one component per position, or none")
        used = np.concatenate([self.position, self.velocity, self.direct])
        if len(set(used.tolist())) != used.size:
            raise ValueError("position, velocity and direct components must not overlap")
        self.position_gain = check_scalar("position_gain", position_gain, "1", low=0.0, high=1.0, low_open=True)
        self.velocity_gain = check_scalar("velocity_gain", velocity_gain, "1", low=0.0, high=math.nextafter(2.0, 0.0))
        self.dt = check_positive("dt", dt, "s")
        if isinstance(delay, bool) or not isinstance(delay, int | np.integer) or delay < 0:
            raise ValueError(f"delay = {delay!r} must be an integer >= 0 (control periods)")
        self.delay = int(delay)
        self.disturbance = OffsetEstimate(
            state_dim=state_dim, position=self.position, velocity=self.velocity, gain=offset_gain, dt=dt
        )
        self._predicted: deque = deque(maxlen=self.delay + 1)  # the predicted positions of the last d + 1 periods
        p = self.position.size
        self.compensated = np.full(p, math.nan)
        """The measurement carried forward to now by the model (the measurement itself when ``delay = 0``)."""
        self.innovation = np.full(p, math.nan)
        """The last innovation ``z - p_pred`` (NaN before the first prediction)."""

    @property
    def offset(self) -> torch.Tensor:
        """The disturbance estimate ``d`` (n,) (:class:`OffsetEstimate`)."""
        return self.disturbance.offset

    @property
    def offset_gain(self) -> float:
        return self.disturbance.gain

    def __call__(self, measured, direct=None, predicted=None) -> np.ndarray:
        """The state estimate (n,).

        Args:
            measured: the sensor's positions, one per :attr:`position` component.
            direct: the directly measured components, one per :attr:`direct` component.
            predicted: the prediction (n,) of the current state made one period ago, or ``None`` at the start
                (the robot is at rest: velocities zero).
        """
        z = np.asarray(measured, dtype=np.float64).reshape(-1)
        if z.shape != self.position.shape:
            raise ValueError(f"measured has {z.size} entries, the observer measures {self.position.size}")
        if not np.isfinite(z).all():
            raise ValueError("the measurement must be finite")
        state = np.zeros(self.state_dim)
        if self.direct.size:
            state[self.direct] = np.asarray(direct, dtype=np.float64).reshape(-1)
        if predicted is None:
            state[self.position] = z
            self.compensated = z
            return state
        pred = torch.as_tensor(predicted).detach().to("cpu", torch.float64).numpy().reshape(-1)
        rest = np.setdiff1d(np.arange(self.state_dim), self.direct)
        state[rest] = pred[rest]
        self._predicted.append(pred[self.position].copy())
        if len(self._predicted) <= self.delay:  # no prediction of the measurement's period yet: nothing to correct
            self.compensated = z
            self.innovation = np.zeros(self.position.size)
            return state
        then = self._predicted[0]  # the prediction for the measurement's period, as believed now
        r = z - then
        self.innovation = r
        self.compensated = z if self.delay == 0 else z + (pred[self.position] - then)
        state[self.position] = pred[self.position] + self.position_gain * r
        if self.velocity.size:
            state[self.velocity] = pred[self.velocity] + (self.velocity_gain / self.dt) * r
        if self.delay:  # the kept predictions were made before this correction: shift them by it, so that a
            # later measurement is compared with what is believed now and no correction is applied twice
            for kept in self._predicted:
                kept += self.position_gain * r
        self.disturbance.update(r)
        return state
