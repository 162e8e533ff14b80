"""Many controllers' candidates through one model call per control period.

A scene runs one :class:`control.controller.GenericController` per trial, each with its own sampler,
filter and history; their candidate rollouts are what costs. :class:`SharedRollout` rolls the candidates of
every trial out in one batched call of the model and hands each controller its slice, through a view that
looks like a model to the controller (``state_dim``, ``action_dim``, ``dt``, ``rollout``).
:class:`DrawnSampler` lets the caller draw each controller's batch before ``GenericController.step`` asks
for it, so that the batch can go into the shared call first. The controllers' results are those of each
rolling out alone (tests/control/test_shared_rollout.py).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from control.sbmpc import SBMPC

__all__ = ["DrawnSampler", "SharedRollout"]


class DrawnSampler:
    """An :class:`control.sbmpc.SBMPC` whose next batch is drawn before ``GenericController.step`` asks.

    :meth:`draw` samples the batch (from the sampler's own generator, as ``sample`` would); ``sample``
    then hands that batch out. Everything else is the wrapped sampler's.
    """

    def __init__(self, sampler: SBMPC):
        self._sampler = sampler
        self._drawn = None

    def __getattr__(self, name):
        return getattr(self._sampler, name)

    def draw(self):
        self._drawn = self._sampler.sample()
        return self._drawn

    def sample(self):
        drawn, self._drawn = self._drawn, None
        return drawn if drawn is not None else self._sampler.sample()


class SharedRollout:
    """One model call for the candidates of many controllers (a :class:`control.dynamics.DynamicsModel` each).

    :meth:`view` gives each controller its own model. Per period, :meth:`run` takes every controller's
    state and drawn inputs, rolls them all out in one batched pass (``model.rollout``, with each view's
    offset when given), and stores each slice in its view; the controller's own ``rollout`` call
    then returns that slice. A call with other inputs than the stored ones (never, when the caller draws
    through :class:`DrawnSampler`) is rolled out on its own and counted in :attr:`misses`.

    Args:
        model: the batched model (e.g. :class:`control.node.NeuralODE`), whose ``rollout(x0, U, offset=d)``
            takes an optional per-candidate offset added after every step.
        action_map: optional ``(m_model, m)`` matrix ``D``: the views take inputs ``v`` (m,) and the model
            gets ``u = D v + action_offset`` (e.g. a low-dimensional command mapped to the actuators).
        action_offset: ``(m_model,)`` constant part of the model's inputs (with ``action_map``).
    """

    def __init__(self, model, action_map=None, action_offset=None):
        self.model = model
        self.misses = 0
        self.action_map = None if action_map is None else np.asarray(action_map, dtype=np.float64)
        m_model = int(model.action_dim)
        self.action_offset = np.zeros(m_model) if action_offset is None else np.asarray(action_offset, float)
        self._map_t = None

    def to_model_inputs(self, V: torch.Tensor) -> torch.Tensor:
        """Model inputs ``(..., m_model)`` of view inputs ``V (..., m)``."""
        if self.action_map is None:
            return V
        if self._map_t is None or self._map_t[0].dtype != V.dtype or self._map_t[0].device != V.device:
            self._map_t = tuple(
                torch.as_tensor(a, dtype=V.dtype, device=V.device) for a in (self.action_map.T, self.action_offset)
            )
        return V @ self._map_t[0] + self._map_t[1]

    def view(self) -> _SharedView:
        """A new controller's model: ``state_dim``, ``action_dim``, ``dt`` and ``rollout`` of this batch."""
        return _SharedView(self)

    @torch.inference_mode()
    def run(self, views, states, inputs, offsets=None) -> float:
        """Roll out ``inputs[i]`` (K_i, H, m) from ``states[i]`` (n,) for each view; returns the wall time [s].

        With ``offsets`` (one (n,) tensor per view), each predicted step adds its view's offset:
        ``x_(k+1) = f(x_k, u_k) + d`` (the model's one-step bias on this trial,
        :class:`control.observer.OffsetEstimate`).
        """
        start = time.perf_counter()
        counts = [U.shape[0] for U in inputs]
        x = torch.cat([x.expand(k, -1) for x, k in zip(states, counts, strict=True)])
        U = self.to_model_inputs(torch.cat(inputs))
        if offsets is None:
            X = self.model.rollout(x, U)
        else:
            d = torch.cat([o.to(x).expand(k, -1) for o, k in zip(offsets, counts, strict=True)])
            X = self.model.rollout(x, U, offset=d)
        for view, x0, Ui, part in zip(views, states, inputs, torch.split(X, counts), strict=True):
            view.prepared = (x0, Ui, part)
        return time.perf_counter() - start


class _SharedView:
    """One controller's :class:`control.dynamics.DynamicsModel` face of a :class:`SharedRollout`."""

    def __init__(self, owner: SharedRollout):
        self.owner = owner
        self.state_dim = int(owner.model.state_dim)
        self.action_dim = int(owner.model.action_dim if owner.action_map is None else owner.action_map.shape[1])
        self.dt = float(owner.model.dt)
        self.prepared = None

    def rollout(self, x0, U):
        prepared, self.prepared = self.prepared, None
        if prepared is not None:
            x, U_prepared, X = prepared
            if U is U_prepared and torch.equal(x0[0], x):
                return X
        self.owner.misses += 1
        return self.owner.model.rollout(x0, self.owner.to_model_inputs(U))
