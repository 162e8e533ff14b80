"""Safe sets ``C = {x : h(x) >= 0}`` and the adaptive discrete-time CBF safety filter over sampled candidates.

Safe sets evaluate ``h`` batched over any leading shape, e.g. the SBMPC predictions (K, H, n), and give
``dh/dx`` analytically (checked against autograd in the tests). Every primitive ``h`` is a signed distance
in the selected coordinates, so it is 1-Lipschitz in the Euclidean norm of the full state; compositions
take the minimum (intersection of safe sets).

:class:`AdaptiveCBF` implements the robust discrete-time CBF of research/models.md §4.2 along whole
predicted trajectories, with an online estimate of the model mismatch; docs/controller.md gives the exact
condition, the selection rule and how they map to the paper's Phi, Pi and theta-hat.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from softsim.params import check_nonnegative, check_positive, check_scalar

__all__ = [
    "AdaptiveCBF",
    "FilterDecision",
    "InputBox",
    "Intersection",
    "Intervention",
    "OutsideCircles",
    "OutsideCylinders",
    "OutsideSpheres",
    "PendingDecision",
    "SafeSet",
    "StateBox",
    "select",
    "Tube",
]


def select(t: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``t[index]`` for a 0-d integer device tensor, without the host round trip ``t[index]`` makes."""
    return t.index_select(0, index.reshape(1)).squeeze(0)


def _array(name: str, value, shape_hint: str, ndim: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name} must have shape {shape_hint}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _indices(name: str, indices, dim: int | None = None) -> tuple[int, ...]:
    idx = tuple(int(i) for i in np.atleast_1d(np.asarray(indices)))
    if not idx or any(i < 0 for i in idx) or len(set(idx)) != len(idx):
        raise ValueError(f"{name} must be distinct integers >= 0, got {indices!r}")
    if dim is not None and len(idx) != dim:
        raise ValueError(f"{name} must select {dim} coordinates, got {len(idx)}")
    return idx


def _select(x: torch.Tensor, indices: tuple[int, ...]) -> torch.Tensor:
    """``x[..., indices]``, as a view (no copy) when the indices are one ascending run."""
    first = indices[0]
    if indices == tuple(range(first, first + len(indices))):
        return x[..., first : first + len(indices)]
    return x[..., list(indices)]


class SafeSet:
    """Base of every safe set ``C = {h >= 0}``.

    Subclasses implement :meth:`h` and, for speed, :meth:`h_and_grad`; the base gives the autograd gradient.

    Attributes:
        domain: ``"state"`` (h of predicted states) or ``"input"`` (h of inputs).
        lipschitz: ``L_h`` in the Euclidean norm of the vector h reads.
        min_dim: the smallest vector length this set can read (largest selected index + 1).
    """

    domain: str = "state"
    lipschitz: float = 1.0
    min_dim: int = 1

    def __init__(self):
        self._cache: dict = {}

    def _t(self, name: str, like: torch.Tensor) -> torch.Tensor:
        key = (name, like.device, like.dtype)
        if key not in self._cache:
            self._cache[key] = torch.as_tensor(getattr(self, name), dtype=like.dtype, device=like.device)
        return self._cache[key]

    def _check(self, x: torch.Tensor):
        if x.ndim < 1 or x.shape[-1] < self.min_dim:
            raise ValueError(
                f"{type(self).__name__} reads vectors of length >= {self.min_dim}, got shape {tuple(x.shape)}"
            )

    def h(self, x: torch.Tensor, *, step=None) -> torch.Tensor:
        """Barrier values.

        Args:
            x: ``(..., n)`` states (or inputs, for ``domain == "input"``).
            step: control-period index of each vector, an int or an integer tensor broadcastable to
                ``x.shape[:-1]``; only time-indexed sets read it.

        Returns:
            ``(...)``: ``h(x)``, >= 0 inside the safe set.
        """
        raise NotImplementedError

    def h_and_grad(self, x: torch.Tensor, *, step=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``h(x)`` and ``dh/dx`` (``(...)`` and ``(..., n)``); this default uses torch autograd."""
        return self.autograd_h_and_grad(x, step=step)

    def autograd_h_and_grad(self, x: torch.Tensor, *, step=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``h`` and its gradient by torch autograd (works inside ``torch.inference_mode`` too)."""
        with torch.inference_mode(False), torch.enable_grad():
            xg = x.detach().clone().requires_grad_(True)
            hv = self.h(xg, step=step)
            (g,) = torch.autograd.grad(hv.sum(), xg)
        return hv.detach(), g

    def __and__(self, other: SafeSet) -> Intersection:
        return Intersection(self, other)


class Intersection(SafeSet):
    """``h = min_i h_i``: the intersection of the sets; ``L_h = max_i L_i``.

    Raises:
        ValueError: if the sets mix state and input domains or fewer than one set is given.
    """

    def __init__(self, *sets: SafeSet):
        super().__init__()
        flat: list[SafeSet] = []
        for s in sets:
            if not isinstance(s, SafeSet):
                raise ValueError(f"Intersection takes SafeSet objects, got {type(s).__name__}")
            flat.extend(s.sets if isinstance(s, Intersection) else [s])
        if not flat:
            raise ValueError("Intersection needs at least one set")
        domains = {s.domain for s in flat}
        if len(domains) != 1:
            raise ValueError(f"Intersection cannot mix domains {sorted(domains)}; pass input sets separately")
        self.sets = tuple(flat)
        self.domain = flat[0].domain
        self.lipschitz = max(s.lipschitz for s in flat)
        self.min_dim = max(s.min_dim for s in flat)

    def h(self, x, *, step=None):
        out = self.sets[0].h(x, step=step)
        for s in self.sets[1:]:
            out = torch.minimum(out, s.h(x, step=step))
        return out

    def h_and_grad(self, x, *, step=None):
        hs, gs = zip(*(s.h_and_grad(x, step=step) for s in self.sets), strict=True)
        H = torch.stack(hs, -1)
        hv, arg = H.min(-1)
        G = torch.stack(gs, -2)  # (..., S, n)
        g = torch.gather(G, -2, arg[..., None, None].expand(*arg.shape, 1, G.shape[-1])).squeeze(-2)
        return hv, g


class OutsideSpheres(SafeSet):
    """Keep the selected point outside every ball: ``h = min_s (||p - c_s|| - r_s)``.

    Args:
        centers: ``(S, d)`` ball centres [m].
        radii: ``(S,)`` or scalar radii [m], > 0.
        indices: the ``d`` state components that form the point ``p``.
    """

    def __init__(self, centers, radii, *, indices):
        super().__init__()
        self.centers = _array("centers", centers, "(S, d)", 2)
        S, d = self.centers.shape
        r = np.asarray(radii, dtype=np.float64)
        self.radii = np.full(S, float(r)) if r.ndim == 0 else r
        if self.radii.shape != (S,) or not np.isfinite(self.radii).all() or (self.radii <= 0).any():
            raise ValueError(f"radii must be finite, > 0 and of shape ({S},), got {np.asarray(radii).tolist()}")
        self.indices = _indices("indices", indices, d)
        self.min_dim = max(self.indices) + 1

    def _offsets(self, x):
        self._check(x)
        p = _select(x, self.indices)
        return p[..., None, :] - self._t("centers", x)  # (..., S, d)

    def h(self, x, *, step=None):
        return (self._offsets(x).norm(dim=-1) - self._t("radii", x)).amin(-1)

    def h_and_grad(self, x, *, step=None):
        off = self._offsets(x)
        dist = off.norm(dim=-1)
        hv, arg = (dist - self._t("radii", x)).min(-1)
        d = off.shape[-1]
        o = torch.gather(off, -2, arg[..., None, None].expand(*arg.shape, 1, d)).squeeze(-2)
        n = torch.gather(dist, -1, arg[..., None])
        # At a centre the gradient is undefined; report zero there rather than NaN.
        gp = torch.where(n > 0, o / n.clamp_min(torch.finfo(x.dtype).tiny), torch.zeros_like(o))
        g = torch.zeros_like(x)
        g[..., list(self.indices)] = gp
        return hv, g


class OutsideCircles(OutsideSpheres):
    """:class:`OutsideSpheres` in the plane: ``centers`` ``(S, 2)`` [m], ``indices`` two components (x, y)."""

    def __init__(self, centers, radii, *, indices):
        c = np.asarray(centers, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != 2:
            raise ValueError(f"OutsideCircles centers must have shape (S, 2), got {c.shape}")
        super().__init__(c, radii, indices=indices)


class OutsideCylinders(SafeSet):
    """Keep a 3-D point outside infinite cylinders: ``h = min_s (||(p - a_s) x u_s|| - r_s)``.

    Args:
        points: ``(S, 3)`` a point on each axis [m].
        axes: ``(S, 3)`` axis directions (normalised here; must be non-zero).
        radii: ``(S,)`` or scalar radii [m], > 0.
        indices: the 3 state components of the point ``p``.
    """

    def __init__(self, points, axes, radii, *, indices):
        super().__init__()
        self.points = _array("points", points, "(S, 3)", 2)
        axes = _array("axes", axes, "(S, 3)", 2)
        if self.points.shape[1] != 3 or axes.shape != self.points.shape:
            raise ValueError(f"points and axes must both have shape (S, 3), got {self.points.shape}, {axes.shape}")
        norm = np.linalg.norm(axes, axis=1, keepdims=True)
        if (norm == 0).any():
            raise ValueError("axes must be non-zero vectors")
        self.axes = axes / norm
        S = self.points.shape[0]
        r = np.asarray(radii, dtype=np.float64)
        self.radii = np.full(S, float(r)) if r.ndim == 0 else r
        if self.radii.shape != (S,) or not np.isfinite(self.radii).all() or (self.radii <= 0).any():
            raise ValueError(f"radii must be finite, > 0 and of shape ({S},), got {np.asarray(radii).tolist()}")
        self.indices = _indices("indices", indices, 3)
        self.min_dim = max(self.indices) + 1

    def _radial(self, x):
        self._check(x)
        p = _select(x, self.indices)
        rel = p[..., None, :] - self._t("points", x)  # (..., S, 3)
        u = self._t("axes", x)
        return rel - (rel * u).sum(-1, keepdim=True) * u  # component perpendicular to the axis

    def h(self, x, *, step=None):
        return (self._radial(x).norm(dim=-1) - self._t("radii", x)).amin(-1)

    def h_and_grad(self, x, *, step=None):
        rad = self._radial(x)
        dist = rad.norm(dim=-1)
        hv, arg = (dist - self._t("radii", x)).min(-1)
        o = torch.gather(rad, -2, arg[..., None, None].expand(*arg.shape, 1, 3)).squeeze(-2)
        n = torch.gather(dist, -1, arg[..., None])
        gp = torch.where(n > 0, o / n.clamp_min(torch.finfo(x.dtype).tiny), torch.zeros_like(o))
        g = torch.zeros_like(x)
        g[..., list(self.indices)] = gp
        return hv, g


class StateBox(SafeSet):
    """Box limits: ``h = min_i min(x_i - low_i, high_i - x_i)`` over the finite bounds.

    Args:
        low, high: ``(d,)`` bounds [state units]; ``-inf``/``inf`` where unbounded, at least one finite,
            ``low < high``.
        indices: the ``d`` components bounded; default ``0..d-1``.
    """

    domain = "state"

    def __init__(self, low, high, *, indices=None):
        super().__init__()
        lo = np.atleast_1d(np.asarray(low, dtype=np.float64))
        hi = np.atleast_1d(np.asarray(high, dtype=np.float64))
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError(f"low and high must be 1-D of the same length, got {lo.shape} and {hi.shape}")
        if np.isnan(lo).any() or np.isnan(hi).any() or (lo >= hi).any():
            raise ValueError(f"box bounds must satisfy low < high without NaN: low={lo.tolist()}, high={hi.tolist()}")
        if not (np.isfinite(lo).any() or np.isfinite(hi).any()):
            raise ValueError("a box needs at least one finite bound")
        self.low, self.high = lo, hi
        self._bounded = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
        if self._bounded:
            self.centre, self.half_width = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.indices = _indices("indices", range(lo.size) if indices is None else indices, lo.size)
        self.min_dim = max(self.indices) + 1

    def _margins(self, x):
        self._check(x)
        v = _select(x, self.indices)
        return torch.cat([v - self._t("low", x), self._t("high", x) - v], -1)  # inf where unbounded

    def h(self, x, *, step=None):
        if self._bounded:
            # min(v - low, high - v) = half_width - |v - centre|: two passes over x instead of four.
            self._check(x)
            v = _select(x, self.indices)
            # min(v - low, high - v) = -max(|v - centre| - half_width), in place on one buffer unless autograd
            # needs the intermediates.
            d = v - self._t("centre", x)
            hw = self._t("half_width", x)
            d = d.abs() - hw if d.requires_grad else d.abs_().sub_(hw)
            return -d.amax(-1)
        return self._margins(x).amin(-1)

    def h_and_grad(self, x, *, step=None):
        hv, arg = self._margins(x).min(-1)
        d = len(self.indices)
        sign = torch.where(arg < d, 1.0, -1.0).to(x.dtype)
        gp = torch.nn.functional.one_hot(arg % d, d).to(x.dtype) * sign[..., None]
        g = torch.zeros_like(x)
        g[..., list(self.indices)] = gp
        return hv, g


class InputBox(StateBox):
    """Box limits on inputs (``domain == "input"``): ``h(u) = min_i min(u_i - low_i, high_i - u_i)``.

    Pass it to :class:`AdaptiveCBF` as ``input_set``; the model error does not enter input constraints.
    """

    domain = "input"


class Tube(SafeSet):
    """A tube of radius ``r`` around a reference path: ``h = r - dist(p, path)``.

    Args:
        path: ``(P, d)`` polyline vertices [m] (``P >= 2``, consecutive vertices distinct), or, with
            ``time_indexed``, one reference point per control period (``P >= 1``).
        radius: tube radius [m], > 0.
        indices: the ``d`` state components of the point ``p``.
        time_indexed: if true, ``h = r - ||p - path[step]||`` (a ball that moves along the reference,
            holding the last point after the end); ``step`` is then required.
    """

    def __init__(self, path, radius, *, indices, time_indexed: bool = False):
        super().__init__()
        self.path = _array("path", path, "(P, d)", 2)
        self.radius = check_positive("radius", radius, "m")
        self.time_indexed = bool(time_indexed)
        P, d = self.path.shape
        if P < (1 if self.time_indexed else 2):
            raise ValueError(f"path needs at least {1 if self.time_indexed else 2} points, got {P}")
        if not self.time_indexed:
            seg = np.diff(self.path, axis=0)
            if (np.linalg.norm(seg, axis=1) == 0).any():
                raise ValueError("consecutive path vertices must be distinct")
            self.seg_start, self.seg_vec = self.path[:-1], seg
            self.seg_len2 = (seg**2).sum(1)
        self.indices = _indices("indices", indices, d)
        self.min_dim = max(self.indices) + 1

    def _offset(self, x, step):
        """``p - closest point of the reference``, shape (..., d)."""
        self._check(x)
        p = _select(x, self.indices)
        if self.time_indexed:
            if step is None:
                raise ValueError("a time-indexed Tube needs step (the control-period index of each state)")
            s = torch.as_tensor(step, device=x.device).long().clamp(0, self.path.shape[0] - 1)
            ref = self._t("path", x)[s]  # (..., d) broadcast against p
            return p - ref
        a, v, l2 = self._t("seg_start", x), self._t("seg_vec", x), self._t("seg_len2", x)
        rel = p[..., None, :] - a  # (..., S, d)
        t = ((rel * v).sum(-1) / l2).clamp(0.0, 1.0)
        off = rel - t[..., None] * v
        dist2 = (off**2).sum(-1)
        arg = dist2.argmin(-1)
        return torch.gather(off, -2, arg[..., None, None].expand(*arg.shape, 1, off.shape[-1])).squeeze(-2)

    def h(self, x, *, step=None):
        return self.radius - self._offset(x, step).norm(dim=-1)

    def h_and_grad(self, x, *, step=None):
        off = self._offset(x, step)
        n = off.norm(dim=-1, keepdim=True)
        gp = torch.where(n > 0, -off / n.clamp_min(torch.finfo(x.dtype).tiny), torch.zeros_like(off))
        g = torch.zeros_like(x)
        g[..., list(self.indices)] = gp
        return self.radius - n.squeeze(-1), g


# ------------------------------------------------------------------------------------------------ filter
@dataclass(frozen=True)
class Intervention:
    """One period in which the filter did not keep the cost-optimal candidate."""

    step: int
    """Control-period index."""
    optimum_index: int
    """``argmin J``, the candidate SBMPC wanted."""
    chosen_index: int
    """The candidate the filter returned."""
    fallback: bool
    """True when no candidate was admissible and the least-unsafe one was returned."""
    admissible_count: int
    """How many of the K candidates met the condition."""
    optimum_slack: float
    """``min_j s_j`` of the optimum (< 0: by how much it failed the condition) [h units]."""
    optimum_min_h: float
    """``min_j h(x_j)`` along the optimum's prediction [h units]."""
    chosen_min_h: float
    """``min_j h(x_j)`` along the chosen prediction [h units]."""
    distance: float
    """``||W (X_chosen - X_opt)||_F``, the distance between the two predicted trajectories [state units]."""
    mismatch: float
    """The online one-step mismatch estimate ``delta_hat`` in force [state units]."""


@dataclass(frozen=True)
class FilterDecision:
    """What the filter returned for one period."""

    index: int
    """The chosen candidate."""
    intervened: bool
    """True when ``index`` is not the optimum."""
    fallback: bool
    """True when nothing was admissible."""
    min_h: float
    """``min_j h(x_j)`` along the chosen prediction (NaN when the filter has no safe set)."""
    h_now: float
    """``h(x_0)`` of the observed state (NaN when the filter has no safe set)."""
    admissible: torch.Tensor | None
    """``(K,)`` bool mask, or ``None`` for a pass-through filter."""
    intervention: Intervention | None
    """The record of this intervention, or ``None``."""


@dataclass(frozen=True)
class PendingDecision:
    """A filter's choice enqueued on the device, before any value has come back to the host.

    A controller gathers :attr:`readback` with its own values into one transfer, then calls
    :attr:`finish` with the host copy of :attr:`readback` to get the :class:`FilterDecision` (and to log the
    intervention), so one period needs one host round trip.
    """

    index: torch.Tensor
    """The chosen candidate, a 0-d long tensor on the predictions' device."""
    admissible: torch.Tensor | None
    """``(K,)`` bool mask, or ``None`` for a pass-through filter."""
    readback: torch.Tensor
    """1-D float64 device tensor of what :attr:`finish` needs."""
    finish: Callable[[np.ndarray], FilterDecision]
    """``finish(readback.cpu().numpy())`` -> :class:`FilterDecision`."""

    def resolve(self) -> FilterDecision:
        """Read :attr:`readback` back on its own and :attr:`finish` (what a filter's ``filter`` returns)."""
        return self.finish(self.readback.cpu().numpy())


class AdaptiveCBF:
    """Adaptive robust discrete-time CBF filter over sampled candidate trajectories.

    Candidate ``i`` with predictions ``x_1..x_H`` is admissible iff for every step ``j = 1..H``
    (research/models.md §4.2, chained over the horizon)::

        s_j = h(x_j) - L_h (eps_j + c_j delta_hat) - (1 - gamma)^j h(x_0) >= 0,
        c_j = sum_{l<j} rho^l  (= j when rho = 1),

    and, with an ``input_set``, ``h_u(u_k) >= 0`` for every input. If the true state obeys
    ``||x_j - x_j_hat|| <= eps_j + c_j delta_hat``, the condition gives ``h(x_j) >= (1 - gamma)^j h(x_0)``
    for the true system, hence forward invariance of ``C``.

    Args:
        safe_set: a state-domain :class:`SafeSet`.
        gamma: CBF decay rate per period, in (0, 1] (1 only asks ``h >= 0``).
        eps: ``(H,)`` calibrated bound on the j-step prediction error [state units], >= 0 (§4.1 or the
            conformal quantile of §4.3).
        lipschitz: ``L_h``; default ``safe_set.lipschitz``.
        adapt_rate: ``eta`` in [0, 1], how fast ``delta_hat`` forgets: ``delta_hat <- e`` when the new excess
            error ``e`` is larger, else ``delta_hat <- delta_hat - eta (delta_hat - e)``; 0.05 per period is
            a guess (0 = running max, 1 = last value).
        error_growth: ``rho`` > 0, growth of a one-step error over steps (the model's contraction factor when
            < 1, its Lipschitz constant when > 1; §4.1); default 1 (no contraction assumed).
        adaptive: if false, ``delta_hat`` stays at ``initial_mismatch`` (the plain robust CBF).
        initial_mismatch: ``delta_hat`` at reset [state units], >= 0.
        input_set: optional input-domain set (e.g. :class:`InputBox`).
        distance_weight: ``(n,)`` weights ``W`` of the trajectory distance, >= 0; default ones.
        fallback_tolerance: ``tau`` >= 0 [h units]. When no candidate is admissible, the fallback is the
            largest ``min_j h(x_j)`` (``tau = 0``, the default), or, with ``tau > 0``, the candidate nearest
            to the optimum among those whose ``min_j h(x_j)`` is within ``tau`` of the largest: nearly as
            safe, and closer to what the cost wanted (docs/controller.md).

    Raises:
        ValueError: on bad arguments, naming the argument and its range.
    """

    def __init__(
        self,
        safe_set: SafeSet,
        *,
        gamma: float,
        eps,
        lipschitz: float | None = None,
        adapt_rate: float = 0.05,
        error_growth: float = 1.0,
        adaptive: bool = True,
        initial_mismatch: float = 0.0,
        input_set: SafeSet | None = None,
        distance_weight=None,
        fallback_tolerance: float = 0.0,
    ):
        if not isinstance(safe_set, SafeSet) or safe_set.domain != "state":
            raise ValueError("safe_set must be a state-domain SafeSet")
        if input_set is not None and (not isinstance(input_set, SafeSet) or input_set.domain != "input"):
            raise ValueError("input_set must be an input-domain SafeSet (e.g. InputBox)")
        self.safe_set = safe_set
        self.input_set = input_set
        self.gamma = check_scalar("gamma", gamma, "1/period", low=0.0, high=1.0, low_open=True)
        e = np.atleast_1d(np.asarray(eps, dtype=np.float64))
        if e.ndim != 1 or e.size == 0 or not np.isfinite(e).all() or (e < 0).any():
            raise ValueError(f"eps must be a finite (H,) array with entries >= 0, got {np.asarray(eps).tolist()}")
        self.eps = e
        self.horizon = e.size
        self.lipschitz = check_positive("lipschitz", safe_set.lipschitz if lipschitz is None else lipschitz, "")
        self.adapt_rate = check_scalar("adapt_rate", adapt_rate, "", low=0.0, high=1.0)
        self.error_growth = check_positive("error_growth", error_growth, "")
        self.adaptive = bool(adaptive)
        self.initial_mismatch = check_nonnegative("initial_mismatch", initial_mismatch, "state units")
        self.fallback_tolerance = check_nonnegative("fallback_tolerance", fallback_tolerance, "h units")
        j = np.arange(1, self.horizon + 1, dtype=np.float64)
        rho = self.error_growth
        self._growth = j if rho == 1.0 else (1.0 - rho**j) / (1.0 - rho)
        self._decay = (1.0 - self.gamma) ** j
        if distance_weight is None:
            self.distance_weight = None
        else:
            w = np.asarray(distance_weight, dtype=np.float64)
            if w.ndim != 1 or not np.isfinite(w).all() or (w < 0).any():
                raise ValueError("distance_weight must be a finite (n,) array with entries >= 0")
            self.distance_weight = w
        self._cache: dict = {}
        self.reset()

    def reset(self) -> None:
        """Forget the mismatch estimate and the intervention log."""
        self.mismatch = self.initial_mismatch
        """``delta_hat``, the online one-step mismatch estimate beyond ``eps_1`` [state units]."""
        self.last_error = math.nan
        """The last observed one-step prediction error [state units]."""
        self.interventions: list[Intervention] = []
        """Every intervention since the last reset, in order."""

    def _t(self, name, value, like):
        key = (name, like.device, like.dtype)
        if key not in self._cache:
            self._cache[key] = torch.as_tensor(value, dtype=like.dtype, device=like.device)
        return self._cache[key]

    def margin(self, like: torch.Tensor | None = None, mismatch: torch.Tensor | None = None) -> torch.Tensor:
        """``L_h (eps_j + c_j delta_hat)`` for ``j = 1..H``, shape (H,).

        ``mismatch``: ``delta_hat`` as a 0-d tensor of ``like``'s dtype and device (read when the work
        runs, as a replayed CUDA graph needs); default :attr:`mismatch`.
        """
        like = torch.empty(0, dtype=torch.float64) if like is None else like
        eps, growth = self._t("eps", self.eps, like), self._t("growth", self._growth, like)
        return self.lipschitz * (eps + growth * (self.mismatch if mismatch is None else mismatch))

    def _check(self, x0, X, U):
        if X.ndim != 3 or X.shape[1] != self.horizon:
            raise ValueError(f"predictions must have shape (K, {self.horizon}, n), got {tuple(X.shape)}")
        if x0.shape != (X.shape[-1],):
            raise ValueError(f"x0 must have shape ({X.shape[-1]},), got {tuple(x0.shape)}")
        if U is not None and (U.ndim != 3 or U.shape[:2] != X.shape[:2]):
            raise ValueError(f"inputs must have shape ({X.shape[0]}, {self.horizon}, m), got {tuple(U.shape)}")

    @torch.inference_mode()
    def bound(self, x0: torch.Tensor, *, step=0, mismatch=None) -> tuple[torch.Tensor, torch.Tensor]:
        """What the admissibility test needs of the observed state alone: ``(h(x_0), b)``.

        ``b_j = L_h (eps_j + c_j delta_hat) + (1 - gamma)^j h(x_0)``, shape (H,), so that ``s_j = h(x_j) - b_j``.
        It does not depend on the predictions, so a controller may compute it while the rollout runs
        (``GenericController(cuda_graph=True)`` does, on a second stream).

        Args:
            x0, step, mismatch: as for :meth:`evaluate`.
        """
        h0 = self.safe_set.h(x0, step=step)
        decay = self._t("decay", self._decay, x0)
        return h0, self.margin(x0, mismatch) + decay * h0

    @torch.inference_mode()
    def evaluate(
        self, x0: torch.Tensor, X: torch.Tensor, U: torch.Tensor | None = None, *, step=0, mismatch=None, bound=None
    ):
        """Barrier values and slacks of every candidate.

        Args:
            x0: ``(n,)`` observed state at period ``step``.
            X: ``(K, H, n)`` predictions for periods ``step + 1 .. step + H``.
            U: ``(K, H, m)`` inputs (needed only with an ``input_set``).
            step: control-period index of ``x0`` (an int, or a 0-d integer tensor on ``X``'s device).
            mismatch: optional 0-d tensor standing for :attr:`mismatch` (see :meth:`margin`).
            bound: optional ``(h0, b)`` from :meth:`bound` on the same ``x0``, ``step`` and ``mismatch``
                (made ahead; the result is the same to the bit).

        Returns:
            ``(h0, hX, slack, admissible)``: ``h(x_0)`` (0-d), ``h(x_j)`` (K, H), ``s_j`` (K, H) and the
            (K,) bool mask. NaN predictions are never admissible.
        """
        self._check(x0, X, U)
        key = ("ahead", X.device)
        if key not in self._cache:  # 1..H, made once: a period then adds the index in one operation
            self._cache[key] = torch.arange(1, self.horizon + 1, device=X.device)
        steps = step + self._cache[key]
        h0, b = self.bound(x0, step=step, mismatch=mismatch) if bound is None else bound
        hX = self.safe_set.h(X, step=steps)
        slack = hX - b  # (H,) first, then one (K, H) op
        admissible = (slack >= 0).all(-1)  # NaN compares false
        if self.input_set is not None:
            if U is None:
                raise ValueError("this filter has an input_set: pass the inputs U")
            admissible &= (self.input_set.h(U, step=steps - 1) >= 0).all(-1)
        return h0, hX, slack, admissible

    def admissible(self, x0, X, U=None, *, step: int = 0) -> torch.Tensor:
        """``(K,)`` bool: which candidates meet the robust CBF condition."""
        return self.evaluate(x0, X, U, step=step)[3]

    @torch.inference_mode()
    def filter(self, x0, X, U, optimum_index: int, *, step: int = 0) -> FilterDecision:
        """Keep the optimum if admissible, else the nearest admissible candidate, else the least unsafe.

        "Nearest" is the smallest ``||W (X_i - X_opt)||_F`` over the whole predicted trajectory (first index
        on ties); "least unsafe" is the largest ``min_j h(x_j)`` (see ``fallback_tolerance``), flagged as
        ``fallback``.

        Returns:
            :class:`FilterDecision`; every intervention is also appended to :attr:`interventions`.
        """
        return self.decide(x0, X, U, optimum_index, step=step).resolve()

    @torch.inference_mode()
    def decide(self, x0, X, U, optimum_index, *, step=0, mismatch=None, evaluated=None) -> PendingDecision:
        """:meth:`filter` without a host round trip: the choice as device tensors, resolved later.

        Args:
            x0, X, U, step: as for :meth:`filter`.
            optimum_index: ``argmin J`` as an int or a 0-d integer tensor (on ``X``'s device, so that nothing
                waits for the rollout).
            mismatch: optional 0-d tensor standing for :attr:`mismatch` (see :meth:`margin`). With it, and
                with ``step`` a tensor, nothing of this period is fixed on the host: the work can be
                captured once and replayed (``GenericController(cuda_graph=True)``). The intervention
                record takes :attr:`mismatch` as it is when ``finish`` runs.
            evaluated: optional result of :meth:`evaluate` on the same arguments, made ahead (a controller
                computes it beside the task cost); default: evaluated here.

        Returns:
            :class:`PendingDecision`; ``finish(readback on the host)`` gives what :meth:`filter` returns and
            logs the intervention.
        """
        K = X.shape[0]
        if not isinstance(optimum_index, torch.Tensor) and not 0 <= int(optimum_index) < K:
            raise ValueError(f"optimum_index must be in [0, {K}), got {optimum_index}")
        opt = torch.as_tensor(optimum_index, device=X.device).long().reshape(())
        if evaluated is None:
            evaluated = self.evaluate(x0, X, U, step=step, mismatch=mismatch)
        h0, hX, slack, adm = evaluated
        min_h = torch.nan_to_num(hX.amin(-1), nan=-math.inf)
        optimum_ok, any_ok = select(adm, opt), adm.any()
        diff = X - select(X, opt)
        if self.distance_weight is not None:
            diff = diff * self._t("w", self.distance_weight, X)
        dist2 = diff.square().sum((1, 2))
        nearest = torch.argmin(torch.where(adm, dist2, math.inf))  # a scalar: no tensor of infinities made
        if self.fallback_tolerance > 0.0:  # the nearest of the nearly least unsafe
            least_unsafe = torch.argmin(torch.where(min_h >= min_h.amax() - self.fallback_tolerance, dist2, math.inf))
        else:
            least_unsafe = torch.argmax(min_h)
        idx = torch.where(optimum_ok, opt, torch.where(any_ok, nearest, least_unsafe))
        # One float64 read-back built from two stacks (the integers, then the values), not one conversion
        # per entry: each is a kernel on a GPU. No admissible candidate means a fallback, so the count
        # stands for the flag. The period index is read back too, so a replayed period logs its own.
        if isinstance(step, torch.Tensor):
            step_value = step.to(torch.long).reshape(())
        else:
            step_value = torch.full((), int(step), dtype=torch.long, device=X.device)
        ints = [idx, opt, adm.sum(), step_value]
        floats = [select(slack, opt).amin(), select(min_h, opt), select(min_h, idx), select(dist2, idx).sqrt(), h0]
        dtype = functools.reduce(torch.promote_types, [v.dtype for v in floats])
        readback = torch.cat(
            [torch.stack(ints).to(torch.float64), torch.stack([v.to(dtype) for v in floats]).to(torch.float64)]
        )
        f = len(ints)  # where the values start

        def finish(values) -> FilterDecision:
            i, o, count = int(values[0]), int(values[1]), int(values[2])
            fb = count == 0
            record = None
            if i != o or fb:
                record = Intervention(
                    step=int(values[3]),
                    optimum_index=o,
                    chosen_index=i,
                    fallback=fb,
                    admissible_count=count,
                    optimum_slack=float(values[f]),
                    optimum_min_h=float(values[f + 1]),
                    chosen_min_h=float(values[f + 2]),
                    distance=float(values[f + 3]),
                    mismatch=float(self.mismatch),
                )
                self.interventions.append(record)
            return FilterDecision(
                index=i,
                intervened=i != o,
                fallback=fb,
                min_h=float(values[f + 2]),
                h_now=float(values[f + 4]),
                admissible=adm,
                intervention=record,
            )

        return PendingDecision(index=idx, admissible=adm, readback=readback, finish=finish)

    def update(self, observed_state, predicted_state) -> float:
        """Update ``delta_hat`` from one observed one-step prediction error.

        ``e = max(0, ||x_obs - x_pred|| - eps_1)``; ``delta_hat <- e`` if ``e > delta_hat`` else
        ``delta_hat - adapt_rate (delta_hat - e)`` (a running max with forgetting). Nothing moves when
        ``adaptive`` is false.

        Args:
            observed_state: ``(n,)`` the state measured now.
            predicted_state: ``(n,)`` the state the chosen candidate predicted for now, one period ago.

        Returns:
            The one-step error ``||x_obs - x_pred||``.

        Raises:
            ValueError: on mismatched shapes or non-finite values.
        """
        xo, xp = _host_vector(observed_state), _host_vector(predicted_state)  # numpy: a few us, not tens
        if xo.shape != xp.shape:
            raise ValueError(f"observed {tuple(xo.shape)} and predicted {tuple(xp.shape)} states differ in shape")
        if not (np.isfinite(xo).all() and np.isfinite(xp).all()):
            raise ValueError("observed and predicted states must be finite")
        err = float(torch.from_numpy(xo - xp).norm())  # torch's norm, to the last bit as before
        self.last_error = err
        if self.adaptive:
            excess = max(0.0, err - float(self.eps[0]))
            if excess >= self.mismatch:
                self.mismatch = excess
            else:
                self.mismatch -= self.adapt_rate * (self.mismatch - excess)
        return err


def _host_vector(v) -> np.ndarray:
    """``v`` (numpy, a list or a tensor on any device) as a flat float64 numpy array."""
    if isinstance(v, torch.Tensor):
        return v.detach().to("cpu", torch.float64).numpy().reshape(-1)
    return np.asarray(v, dtype=np.float64).reshape(-1)
