"""GenericController: the paper's loop, one call per control period (DESIGN.md, "GenericController").

``step(obs)``: sample K input sequences (SBMPC) -> roll them out with the model -> score them -> the safety
filter keeps the optimum or replaces it by the nearest admissible candidate -> the reciprocal mapping returns
the first input of the chosen candidate -> the sampler mean and the filter's mismatch estimate are updated.
Every call returns the action and a :class:`StepRecord` with the decision and per-stage timings.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from control.dynamics import parameter_tensors, versions_of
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
    fallback_level: int = 0
    """Which rule chose the input: 0 an admissible candidate (or no filter), 1 the nominal fallback, 2 the
    least unsafe candidate (:attr:`control.safety.Intervention.fallback_level`)."""
    degraded: bool = False
    """The filter's monitor flagged this period: a sustained fallback or a model outside its calibration
    (:attr:`control.safety.AdaptiveCBF.degraded`)."""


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
        cuda_graph: on CUDA, capture one period's device work (sample, rollout, cost, filter, mapping,
            update, the read-back's gather) as a CUDA graph and replay it each period
            (docs/controller.md, "One period as a CUDA graph"). Needs an :class:`~control.sbmpc.SBMPC`-like
            sampler with ``update_deferred``, its ``generator`` and the default optimum, and a filter with
            ``decide`` (or none).

    Raises:
        ValueError: if the model, sampler and filter disagree on dimensions or horizon, or ``cuda_graph`` is
            asked for where it cannot run.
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
        cuda_graph: bool = False,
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
        self._host_dtype = torch.empty(0, dtype=sampler.dtype).numpy().dtype  # the sampler's, as numpy's
        self.cuda_graph = bool(cuda_graph)
        self._filter_ahead = _evaluates_ahead(safety_filter)
        self._side_stream = None  # the captured period's second stream, made at the first capture
        if self.cuda_graph:
            _check_capturable(self)
        self._graphs: dict | None = {} if self.cuda_graph else None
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
        self._predicted: np.ndarray | None = None  # predicted_next as float64 values, on the host
        if self._graphs is not None:
            self._graphs.clear()  # settings may change between episodes: each one captures afresh
            # the model's tensors whose versions the graph key reads, listed once an episode
            self._versioned = parameter_tensors(self.model)

    @property
    def predicted_next(self) -> torch.Tensor | None:
        """The chosen candidate's prediction of the next observed state, shape (n,), a CPU tensor of the
        sampler's dtype (``None`` before the first period of an episode)."""
        p = self._predicted
        return None if p is None else torch.from_numpy(p.astype(self._host_dtype))

    def _state(self, obs_state) -> torch.Tensor:
        """The observed state as a CPU tensor of the sampler's dtype, checked (no device round trip)."""
        n = self.model.state_dim
        if isinstance(obs_state, torch.Tensor):
            a = obs_state.detach().to("cpu", torch.float64).numpy()
        else:  # numpy checks a ten-vector several times faster than torch
            a = np.asarray(obs_state, dtype=np.float64)
        if a.shape != (n,):
            raise ValueError(f"obs_state must have shape ({n},), got {tuple(a.shape)}")
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"obs_state[{i}] = {float(a[i])} is not finite")
        return torch.from_numpy(a.astype(self._host_dtype))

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
        prediction_error = math.nan
        if self._predicted is not None:  # both on the host: nothing waits for the device
            if self.safety_filter is not None:  # as numpy arrays: the filter's update checks them faster
                prediction_error = float(self.safety_filter.update(x_host.numpy(), self._predicted))
            else:
                prediction_error = float((x_host - self.predicted_next).norm())

        if self._graphs is not None and self._replayable():
            period, t = self._replay(x_host), time.perf_counter()
            stages = dict.fromkeys(("sample_ms", "rollout_ms", "cost_ms", "filter_ms", "mapping_ms"), math.nan)
            stages["update_ms"] = (t - t_start) * 1e3  # the replay and the read-back, as one
        else:
            # Everything from here to the one read-back is enqueued on the device without waiting for it,
            # so on CUDA the host prepares the cost, filter and update while the rollout runs.
            x0 = x_host.to(self.sampler.device)
            stages = {}
            t_mark = [self._mark(t_start)[0]]

            def mark(name: str) -> None:
                t_mark[0], stages[name] = self._mark(t_mark[0])

            period = self._enqueue(x0, self.step_index, None, mark)
            period.host = period.host.cpu().numpy()
            t, stages["update_ms"] = self._mark(t_mark[0])
        return self._finish(period, prediction_error, stages, t_start, t)

    # ------------------------------------------------------------------------------- CUDA graph replay
    def _graph_key(self) -> tuple:
        """What a captured period depends on beyond its buffers: the sampler's branch on a first input
        without a rate-limit reference, and the model's parameters (captured as they were): the storage and
        in-place version of each parameter and buffer listed at :meth:`reset` (a parameter object replaced
        by another is seen at the next reset)."""
        return (getattr(self.sampler, "previous_action", None) is None, versions_of(self._versioned))

    def _replayable(self) -> bool:
        """Whether this period replays a graph; the first period of each key runs eagerly (it warms up
        every lazy allocation and cache, which a capture must not make) and marks the key for capture."""
        key = self._key = self._graph_key()
        if key in self._graphs:
            return True
        if any(k[1] != key[1] for k in self._graphs):
            self._graphs.clear()  # the model changed: the old captures hold its old parameters
        self._graphs[key] = None
        return False

    def _replay(self, x_host: torch.Tensor) -> _Period:
        key = self._key  # as _replayable just found it
        captured = self._graphs[key]
        if captured is None:
            captured = self._graphs[key] = self._capture()
        # the period's inputs in one pinned buffer, which the graph copies in: state, index, mismatch
        n, inputs = self.model.state_dim, captured.inputs_host.numpy()
        inputs[:n] = x_host.numpy()
        inputs[n] = self.step_index
        inputs[n + 1] = float(self.safety_filter.mismatch) if captured.takes_mismatch else 0.0
        captured.graph.replay()
        period = captured.period
        captured.readback_host.copy_(period.host, non_blocking=True)
        torch.cuda.current_stream(captured.inputs.device).synchronize()
        host = captured.readback_host.numpy().copy()  # the buffers are the next period's too
        return _Period(pending=period.pending, undo=period.undo, host=host, sizes=period.sizes)

    def _capture(self) -> _Captured:
        sampler, device = self.sampler, torch.device(self.sampler.device)
        n = self.model.state_dim
        takes_mismatch = (
            self.safety_filter is not None and "mismatch" in inspect.signature(self.safety_filter.decide).parameters
        )
        # float64 holds the state (of the sampler's dtype), the period index (below 2**53) and the
        # mismatch exactly; the graph converts them as the eager period's host-to-device copies would
        inputs = torch.zeros(n + 2, dtype=torch.float64, device=device)
        inputs_host = torch.zeros(n + 2, dtype=torch.float64, pin_memory=True)
        graph = torch.cuda.CUDAGraph()
        graph.register_generator_state(sampler.generator)
        torch.cuda.synchronize(device)
        if self._side_stream is None:
            self._side_stream = torch.cuda.Stream(device)
        with torch.cuda.graph(graph):
            inputs.copy_(inputs_host, non_blocking=True)  # a copy node: it reads the buffer at each replay
            x0 = inputs[:n].to(sampler.dtype)
            step = inputs[n].to(torch.long)
            mismatch = inputs[n + 1].to(sampler.dtype) if takes_mismatch else None
            period = self._enqueue(x0, step, mismatch, lambda _stage: None, side=self._side_stream)
        readback_host = torch.empty(period.host.shape, dtype=period.host.dtype, pin_memory=True)
        return _Captured(
            graph=graph,
            inputs=inputs,
            inputs_host=inputs_host,
            takes_mismatch=takes_mismatch,
            readback_host=readback_host,
            period=period,
        )

    # ------------------------------------------------------------------------------------------ one period
    def _enqueue(self, x0: torch.Tensor, step, mismatch, mark, side=None) -> _Period:
        """Queue one period's device work (sample .. update) and the tensor of its one read-back.

        ``step`` and ``mismatch`` are an int and ``None`` when run eagerly, 0-d device tensors when captured
        into a CUDA graph; ``mark(stage)`` closes the timing of each stage. ``side``: a second CUDA stream
        (while capturing) for the work that does not wait for the rollout or the cost: the sample counts and
        the filter's bound beside the rollout, the filter's evaluation beside the cost. The kernels are the
        same either way, so are the results (AdaptiveCBF's tests check ``bound`` and ``evaluated`` give the
        one-call ``decide`` to the bit). Without ``side`` each stage's work stays in its own timing.
        """
        sampler, K = self.sampler, self.sampler.samples
        flt = self.safety_filter
        extra = {} if mismatch is None else {"mismatch": mismatch}
        ahead = side is not None and self._filter_ahead
        samples = sampler.sample()
        U = samples.actions
        with _beside(side, x0, samples.clipped, samples.rate_limited, step, mismatch):
            counts = [samples.clipped.sum(), samples.rate_limited.sum()]
            bound = flt.bound(x0, step=step, **extra) if ahead else None
        mark("sample_ms")

        X = self.model.rollout(x0.expand(K, -1), U)
        expected = (K, sampler.horizon, self.model.state_dim)
        if tuple(X.shape) != expected:
            raise ValueError(f"model.rollout returned shape {tuple(X.shape)}, expected {expected}")
        mark("rollout_ms")

        evaluated = None
        if ahead:
            with _beside(side, X, U):
                evaluated = flt.evaluate(x0, X, U, step=step, bound=bound, **extra)
        costs = sampler.evaluate(X, U)
        if getattr(sampler, "optimum", SBMPC.optimum) is SBMPC.optimum:
            opt = torch.argmin(costs)  # SBMPC.optimum without the host round trip
        else:  # a sampler's own choice of optimum is honoured, at the cost of a round trip
            opt = torch.tensor(int(sampler.optimum(costs)), device=costs.device)
        _join(side, *counts, *(evaluated or ()))
        mark("cost_ms")

        decide = flt.decide if _prefers(flt, "decide", "filter") else None
        if flt is None:
            pending = PendingDecision(opt, None, opt.to(torch.float64).reshape(1), _unfiltered)
        elif decide is not None:
            made = {} if evaluated is None else {"evaluated": evaluated}
            pending = decide(x0, X, U, opt, step=step, **extra, **made)
        else:  # a filter with only ``filter``: decided on the host
            decided = flt.filter(x0, X, U, int(opt), step=step)
            index = torch.tensor(decided.index, device=X.device)
            pending = PendingDecision(index, decided.admissible, index.to(torch.float64).reshape(1), lambda _v: decided)
        mark("filter_ms")

        self.mapping.bind(X, U)
        u = self.mapping.first_input_at(pending.index)
        predicted = select(X, pending.index)[0]
        mark("mapping_ms")

        admissible = pending.admissible if self.mean_from_admissible else None
        if _prefers(sampler, "update_deferred", "update"):
            _w, finite, undo = sampler.update_deferred(samples, costs, admissible=admissible, applied_action=u)
        else:
            sampler.update(samples, costs, admissible=admissible, applied_action=u)
            finite, undo = torch.ones((), dtype=torch.bool, device=X.device), None
        host = torch.cat(
            [
                pending.readback,
                torch.stack([opt, finite, *counts]).to(torch.float64),
                torch.stack([select(costs, pending.index), select(costs, opt)]).to(torch.float64),
                u.to(torch.float64),
                predicted.to(torch.float64),
            ]
        )
        return _Period(pending=pending, undo=undo, host=host, sizes=(pending.readback.numel(), u.numel()))

    def _finish(self, period: _Period, prediction_error: float, stages: dict, t_start: float, t_end: float):
        """Decode the period's read-back (``period.host``, on the host now) into the action and the record."""
        host, (r, m) = period.host, period.sizes
        n = self.model.state_dim
        opt_index, ok, clipped_count, rate_limited_count = (int(v) for v in host[r : r + 4])
        if not ok:
            period.undo()
            raise ValueError(NO_FINITE_COST)
        decision = period.pending.finish(host[:r])
        cost, optimum_cost = float(host[r + 4]), float(host[r + 5])
        action = host[r + 6 : r + 6 + m].copy()
        # float64 copies of values of the sampler's dtype: the same numbers the tensor holds
        self._predicted = host[r + 6 + m : r + 6 + m + n].astype(self._host_dtype).astype(np.float64)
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
            timings=StepTimings(**stages, total_ms=(t_end - t_start) * 1e3),
            intervention=decision.intervention,
            fallback_level=decision.fallback_level,
            degraded=decision.degraded,
        )
        self.step_index += 1
        return action, record


@dataclass
class _Period:
    """One period's queued device work: the filter's pending choice, the sampler's undo and the read-back."""

    pending: PendingDecision
    undo: Callable[[], None] | None
    host: torch.Tensor | np.ndarray
    """The read-back tensor on the device; its host copy once read."""
    sizes: tuple[int, int]
    """``(len(pending.readback), m)``: where the fields of :attr:`host` start."""


@dataclass
class _Captured:
    """One captured period: the graph, the buffers it reads and the pinned host buffers around it."""

    graph: torch.cuda.CUDAGraph
    inputs: torch.Tensor
    """``(n + 2,)`` float64 on the device: the observed state, the period index and ``delta_hat``."""
    inputs_host: torch.Tensor
    """Their pinned host copy, written each period; the graph's first node copies it in."""
    takes_mismatch: bool
    readback_host: torch.Tensor
    """Pinned host buffer the period's read-back is copied into."""
    period: _Period


def _check_capturable(ctrl: GenericController) -> None:
    """Refuse ``cuda_graph=True`` where a captured period could not stand for the eager one."""
    sampler, flt = ctrl.sampler, ctrl.safety_filter
    problems = []
    if not ctrl._cuda:
        problems.append(f"the sampler is on {sampler.device}, not a CUDA device")
    if not hasattr(torch.cuda.CUDAGraph, "register_generator_state"):
        problems.append(f"torch {torch.__version__} cannot replay a graph with its own generator")
    if not isinstance(getattr(sampler, "generator", None), torch.Generator):
        problems.append("the sampler has no torch.Generator 'generator'")
    if not _prefers(sampler, "update_deferred", "update"):
        problems.append("the sampler has no update_deferred (its update reads values back)")
    if getattr(sampler, "optimum", SBMPC.optimum) is not SBMPC.optimum:
        problems.append("the sampler's own optimum() is decided on the host")
    if flt is not None and not _prefers(flt, "decide", "filter"):
        problems.append("the safety filter has no decide (its filter reads values back)")
    if problems:
        raise ValueError("cuda_graph=True cannot run here: " + "; ".join(problems))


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


def _evaluates_ahead(flt) -> bool:
    """Whether the filter takes its evaluation made ahead: ``bound``, ``evaluate(bound=)`` and
    ``decide(evaluated=)`` (an :class:`~control.safety.AdaptiveCBF`), asked through ``decide``."""
    if flt is None or not _prefers(flt, "decide", "filter") or not callable(getattr(flt, "bound", None)):
        return False
    try:
        return (
            "bound" in inspect.signature(flt.evaluate).parameters
            and "evaluated" in inspect.signature(flt.decide).parameters
        )
    except (AttributeError, TypeError, ValueError):
        return False


@contextlib.contextmanager
def _beside(side, *inputs):
    """Run the block on CUDA stream ``side`` after the current stream's work so far (``None``: in place).

    ``inputs``: the tensors (others are skipped) the block reads that the current stream made; they are
    marked as used on ``side`` so that the allocator keeps their memory until that work is done.
    """
    if side is None:
        yield
        return
    side.wait_stream(torch.cuda.current_stream(side.device))
    for t in inputs:
        if isinstance(t, torch.Tensor):
            t.record_stream(side)
    with torch.cuda.stream(side):
        yield


def _join(side, *outputs) -> None:
    """Make the current stream wait for ``side`` (``None``: nothing to do) and mark what it made for use here."""
    if side is None:
        return
    main = torch.cuda.current_stream(side.device)
    main.wait_stream(side)
    for t in outputs:
        if isinstance(t, torch.Tensor):
            t.record_stream(main)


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
