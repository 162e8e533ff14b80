"""GenericController: the paper's loop, one call per control period (DESIGN.md, "GenericController").

``step(obs)``: sample K input sequences (SBMPC) -> roll them out with the model -> score them -> the safety
filter keeps the optimum or replaces it by the nearest admissible candidate -> the reciprocal mapping returns
the first input of the chosen candidate -> the sampler mean and the filter's mismatch estimate are updated.
Every call returns the action and a :class:`StepRecord` with the decision and per-stage timings.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from control.mapping import ReciprocalMapping
from control.safety import FilterDecision, Intervention, PendingDecision, select
from control.sbmpc import NO_FINITE_COST, SBMPC

__all__ = ["CUDAGraphRollout", "GenericController", "StepRecord", "StepTimings"]


@dataclass(frozen=True)
class StepTimings:
    """Wall time of each stage of one :meth:`GenericController.step` [ms]."""

    sample_ms: float
    rollout_ms: float
    cost_ms: float
    filter_ms: float
    mapping_ms: float
    update_ms: float
    """Sampler-mean update and the period's one read-back from the device (on CUDA without
    ``synchronize_timings``, the wait for the rollout lands here)."""
    total_ms: float
    """The whole call, input checks included."""


@dataclass(frozen=True)
class StepRecord:
    """What happened in one control period."""

    step: int
    """Control-period index since :meth:`GenericController.reset`."""
    chosen_index: int
    """The candidate whose first input was applied."""
    optimum_index: int
    """``argmin J``."""
    intervened: bool
    """True when the safety filter replaced the optimum."""
    fallback: bool
    """True when no candidate was admissible (the least-unsafe one was applied)."""
    min_h: float
    """``min_j h(x_j)`` along the chosen prediction (NaN without a safe set)."""
    h_now: float
    """``h`` of the observed state (NaN without a safe set)."""
    cost: float
    """Task cost ``J`` of the chosen candidate."""
    optimum_cost: float
    """Task cost ``J`` of the optimum."""
    prediction_error: float
    """``||x_obs - x_pred||`` of the state predicted one period ago (NaN on the first step)."""
    clipped_count: int
    """Candidates the box limits changed."""
    rate_limited_count: int
    """Candidates the rate limits changed."""
    timings: StepTimings
    intervention: Intervention | None
    """The filter's record when it intervened or fell back, else ``None``."""


class GenericController:
    """Sampling-based MPC with a safety filter and a reciprocal mapping.

    Args:
        model: the :class:`control.dynamics.DynamicsModel` whose ``rollout`` predicts the candidates.
        sampler: an :class:`control.sbmpc.SBMPC` (anything with ``samples``, ``horizon``, ``state_dim``,
            ``action_dim``, ``device``, ``dtype``, ``reset``, ``sample``, ``evaluate``, ``optimum`` and
            ``update``; ``update_deferred``, where present, is used instead of ``update``, and the default
            ``SBMPC.optimum`` is taken on the device: docs/controller.md, "One read-back per period").
        safety_filter: an :class:`control.safety.AdaptiveCBF`, a pass-through filter, or ``None`` (no
            filter: the optimum is always applied); anything with ``reset``, ``update`` and ``filter``, and
            ``decide`` to be resolved with the period's one read-back.
        mapping: a :class:`control.mapping.ReciprocalMapping`; default a new one.
        synchronize_timings: on CUDA, synchronise at each stage boundary so the timings are the stages'
            own (costs a few microseconds per stage).
        mean_from_admissible: let only admissible candidates move the sampler mean when there are any.

    Raises:
        ValueError: if the model, sampler and filter disagree on dimensions or horizon.
    """

    def __init__(
        self,
        model,
        sampler,
        safety_filter=None,
        mapping: ReciprocalMapping | None = None,
        *,
        synchronize_timings: bool = True,
        mean_from_admissible: bool = True,
    ):
        for attr in ("state_dim", "action_dim", "rollout"):
            if not hasattr(model, attr):
                raise ValueError(f"model must implement DynamicsModel (missing {attr!r})")
        if (sampler.state_dim, sampler.action_dim) != (model.state_dim, model.action_dim):
            raise ValueError(
                f"sampler dims (n={sampler.state_dim}, m={sampler.action_dim}) differ from the model's "
                f"(n={model.state_dim}, m={model.action_dim})"
            )
        if safety_filter is not None and getattr(safety_filter, "horizon", sampler.horizon) != sampler.horizon:
            raise ValueError(f"safety_filter horizon {safety_filter.horizon} != sampler horizon {sampler.horizon}")
        self.model = model
        self.sampler = sampler
        self.safety_filter = safety_filter
        self.mapping = ReciprocalMapping() if mapping is None else mapping
        self.synchronize_timings = bool(synchronize_timings)
        self.mean_from_admissible = bool(mean_from_admissible)
        self._cuda = torch.device(sampler.device).type == "cuda"
        self.reset(None)

    def reset(self, seed: int | None, *, initial_action=None) -> None:
        """Start a new episode: reseed the sampler's generator, restore its mean, clear the filter.

        Args:
            seed: integer seed of the sampler's generator (``None`` keeps its current state).
            initial_action: ``(m,)`` the input applied before the first period (rate-limit reference).
        """
        self.sampler.reset(seed, initial_action=initial_action)
        if self.safety_filter is not None:
            self.safety_filter.reset()
        self.step_index = 0
        self.predicted_next: torch.Tensor | None = None
        """The chosen candidate's prediction of the next observed state, shape (n,)."""

    def _state(self, obs_state) -> torch.Tensor:
        """The observed state as a CPU tensor of the sampler's dtype, checked (no device round trip)."""
        n = self.model.state_dim
        x = torch.as_tensor(obs_state).detach().to("cpu", self.sampler.dtype)
        if x.shape != (n,):
            raise ValueError(f"obs_state must have shape ({n},), got {tuple(x.shape)}")
        finite = torch.isfinite(x)
        if not bool(finite.all()):
            i = int(torch.nonzero(~finite)[0])
            raise ValueError(f"obs_state[{i}] = {float(x[i])} is not finite")
        return x

    def _mark(self, t_prev: float) -> tuple[float, float]:
        if self._cuda and self.synchronize_timings:
            torch.cuda.synchronize(self.sampler.device)
        now = time.perf_counter()
        return now, (now - t_prev) * 1e3

    @torch.inference_mode()
    def step(self, obs_state) -> tuple[np.ndarray, StepRecord]:
        """One control period.

        Args:
            obs_state: ``(n,)`` the observed state (numpy or torch), finite.

        Returns:
            ``(action, record)``: the input to apply, a float64 ``(m,)`` numpy array, and its
            :class:`StepRecord`.

        Raises:
            ValueError: on a state of the wrong shape or with non-finite entries, or model output of the
                wrong shape.
        """
        t_start = time.perf_counter()
        x_host = self._state(obs_state)
        sampler, K = self.sampler, self.sampler.samples
        prediction_error = math.nan
        if self.predicted_next is not None:  # both on the host: nothing waits for the device
            if self.safety_filter is not None:
                prediction_error = float(self.safety_filter.update(x_host, self.predicted_next))
            else:
                prediction_error = float((x_host - self.predicted_next).norm())
        x0 = x_host.to(sampler.device)

        # Everything from here to the one read-back below is enqueued on the device without waiting for
        # it, so on CUDA the host prepares the cost, filter and update while the rollout runs.
        t, _ = self._mark(t_start)
        samples = sampler.sample()
        U = samples.actions
        t, sample_ms = self._mark(t)

        X = self.model.rollout(x0.expand(K, -1), U)
        expected = (K, sampler.horizon, self.model.state_dim)
        if tuple(X.shape) != expected:
            raise ValueError(f"model.rollout returned shape {tuple(X.shape)}, expected {expected}")
        t, rollout_ms = self._mark(t)

        costs = sampler.evaluate(X, U)
        if getattr(sampler, "optimum", SBMPC.optimum) is SBMPC.optimum:
            opt = torch.argmin(costs)  # SBMPC.optimum without the host round trip
        else:  # a sampler's own choice of optimum is honoured, at the cost of a round trip
            opt = torch.tensor(int(sampler.optimum(costs)), device=costs.device)
        t, cost_ms = self._mark(t)

        decide = self.safety_filter.decide if _prefers(self.safety_filter, "decide", "filter") else None
        if self.safety_filter is None:
            pending = PendingDecision(opt, None, opt.to(torch.float64).reshape(1), _unfiltered)
        elif decide is not None:
            pending = decide(x0, X, U, opt, step=self.step_index)
        else:  # a filter with only ``filter``: decided on the host
            decided = self.safety_filter.filter(x0, X, U, int(opt), step=self.step_index)
            index = torch.tensor(decided.index, device=X.device)
            pending = PendingDecision(index, decided.admissible, index.to(torch.float64).reshape(1), lambda _v: decided)
        t, filter_ms = self._mark(t)

        self.mapping.bind(X, U)
        u = self.mapping.first_input_at(pending.index)
        predicted = select(X, pending.index)[0]
        t, mapping_ms = self._mark(t)

        admissible = pending.admissible if self.mean_from_admissible else None
        if _prefers(sampler, "update_deferred", "update"):
            _w, finite, undo = sampler.update_deferred(samples, costs, admissible=admissible, applied_action=u)
        else:
            sampler.update(samples, costs, admissible=admissible, applied_action=u)
            finite, undo = torch.ones((), dtype=torch.bool, device=X.device), None
        m, n, r = u.numel(), predicted.numel(), pending.readback.numel()
        host = (
            torch.cat(
                [
                    pending.readback,
                    torch.stack([opt, finite, samples.clipped.sum(), samples.rate_limited.sum()]).to(torch.float64),
                    torch.stack([select(costs, pending.index), select(costs, opt)]).to(torch.float64),
                    u.to(torch.float64),
                    predicted.to(torch.float64),
                ]
            )
            .cpu()
            .numpy()
        )
        opt_index, ok, clipped_count, rate_limited_count = (int(v) for v in host[r : r + 4])
        if not ok:
            undo()
            raise ValueError(NO_FINITE_COST)
        decision = pending.finish(host[:r])
        cost, optimum_cost = float(host[r + 4]), float(host[r + 5])
        action = host[r + 6 : r + 6 + m].copy()
        self.predicted_next = torch.as_tensor(host[r + 6 + m : r + 6 + m + n]).to(sampler.dtype)
        t_end, update_ms = self._mark(t)

        record = StepRecord(
            step=self.step_index,
            chosen_index=decision.index,
            optimum_index=opt_index,
            intervened=decision.intervened,
            fallback=decision.fallback,
            min_h=decision.min_h,
            h_now=decision.h_now,
            cost=cost,
            optimum_cost=optimum_cost,
            prediction_error=prediction_error,
            clipped_count=clipped_count,
            rate_limited_count=rate_limited_count,
            timings=StepTimings(
                sample_ms=sample_ms,
                rollout_ms=rollout_ms,
                cost_ms=cost_ms,
                filter_ms=filter_ms,
                mapping_ms=mapping_ms,
                update_ms=update_ms,
                total_ms=(t_end - t_start) * 1e3,
            ),
            intervention=decision.intervention,
        )
        self.step_index += 1
        return action, record


def _prefers(obj, deferred: str, plain: str) -> bool:
    """Whether ``obj.<deferred>`` (the one-read-back form) stands for ``obj.<plain>``: true when, in the class
    of the object the method is bound to, the most derived class defining either defines ``deferred``. So a
    subclass that overrides only ``plain`` (``filter``, ``update``) is asked through it."""
    method = getattr(obj, deferred, None)
    if method is None:
        return False
    owner = getattr(method, "__self__", obj)  # through wrappers that forward attributes
    for klass in type(owner).__mro__:
        names = vars(klass)
        if deferred in names or plain in names:
            return deferred in names
    return False


def _unfiltered(values) -> FilterDecision:
    return FilterDecision(int(values[0]), False, False, math.nan, math.nan, None, None)


class CUDAGraphRollout:
    """A :class:`control.dynamics.DynamicsModel` that replays ``model.rollout`` as one captured CUDA graph.

    A Neural ODE rollout over H steps launches hundreds of small kernels (H x RK stages x layers); replaying
    them as one graph removes the per-launch CPU cost. Shapes are fixed at construction.

    Args:
        model: the model to capture (its ``rollout`` must be graph-safe: no host syncs, no CPU tensors).
        samples: K.
        horizon: H.
        device: a CUDA device.
        dtype: floating dtype of the inputs.
        warmup: eager calls on a side stream before capture (lets lazy initialisation happen outside).

    Note:
        The returned predictions live in a static buffer that the next :meth:`rollout` overwrites; the
        controller uses them within one period only.
    """

    def __init__(self, model, *, samples: int, horizon: int, device, dtype=torch.float32, warmup: int = 3):
        device = torch.device(device)
        if device.type != "cuda":
            raise ValueError(f"CUDAGraphRollout needs a CUDA device, got {device}")
        self.model = model
        self.state_dim, self.action_dim = int(model.state_dim), int(model.action_dim)
        self.dt = model.dt
        self.samples, self.horizon = int(samples), int(horizon)
        with torch.inference_mode():
            self._x0 = torch.zeros((self.samples, self.state_dim), device=device, dtype=dtype)
            self._U = torch.zeros((self.samples, self.horizon, self.action_dim), device=device, dtype=dtype)
            side = torch.cuda.Stream(device)
            side.wait_stream(torch.cuda.current_stream(device))
            with torch.cuda.stream(side):
                for _ in range(max(1, int(warmup))):
                    model.rollout(self._x0, self._U)
            torch.cuda.current_stream(device).wait_stream(side)
            self._graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self._graph):
                self._X = model.rollout(self._x0, self._U)

    def rollout(self, x0: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Copy the inputs into the captured buffers, replay, return the static output (K, H, n)."""
        if tuple(x0.shape) != tuple(self._x0.shape) or tuple(U.shape) != tuple(self._U.shape):
            raise ValueError(
                f"CUDAGraphRollout was captured for x0 {tuple(self._x0.shape)} and U {tuple(self._U.shape)}, "
                f"got {tuple(x0.shape)} and {tuple(U.shape)}"
            )
        with torch.inference_mode():  # the static buffers are inference tensors
            self._x0.copy_(x0)
            self._U.copy_(U)
            self._graph.replay()
        return self._X
