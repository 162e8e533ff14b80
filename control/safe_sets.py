"""Safe sets ``C = {x : h(x) >= 0}``: signed distances to obstacles, tubes and boxes, batched, with gradients.

Safe sets evaluate ``h`` batched over any leading shape, e.g. the SBMPC predictions (K, H, n), and give
``dh/dx`` analytically (checked against autograd in the tests). Every primitive ``h`` is a signed distance
in the selected coordinates, so it is 1-Lipschitz in the Euclidean norm of the full state; compositions
take the minimum (intersection of safe sets). The filters that use them are in :mod:`control.safety`.
"""

from __future__ import annotations

import numpy as np
import torch

from softsim.params import check_positive

__all__ = [
    "InputBox",
    "Intersection",
    "OutsideCircles",
    "OutsideCylinders",
    "OutsideSpheres",
    "SafeSet",
    "StateBox",
    "Tube",
    "select",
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
