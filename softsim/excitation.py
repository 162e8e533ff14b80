"""The excitation of simulated episodes: smooth, step and chirp input sequences inside an action box, with
hold times and a slew limit (what :func:`softsim.datagen.draw_episode` draws for a robot that has no
excitation of its own).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from softsim.params import check_positive
from softsim.spec import Spec

__all__ = ["EXCITATION_KINDS", "act_bounds", "excitation", "hold_range", "rate_limit", "rate_limit_array"]

EXCITATION_KINDS = ("smooth", "steps", "chirp")
"""Input families :func:`excitation` draws from, one per action component and episode."""


def act_bounds(act_spec: Spec) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = act_spec.low_array, act_spec.high_array
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    if bad.any():
        j = int(np.argmax(bad))
        raise ValueError(
            f"action {act_spec.names[j]} needs finite bounds for excitation, got [{lo[j]}, {hi[j]}] {act_spec.units[j]}"
        )
    return lo, hi


def rate_limit_array(rate_limit, act_spec: Spec) -> np.ndarray:
    r = np.asarray(rate_limit, dtype=np.float64)
    if r.shape not in ((), (act_spec.dim,)) or not (np.isfinite(r) & (r > 0)).all():
        raise ValueError(
            f"act_rate_limit = {rate_limit!r} must be > 0 and finite [action unit/s], one value or {act_spec.dim}"
        )
    return np.broadcast_to(r, (act_spec.dim,))


def hold_range(hold, dt: float) -> tuple[float, float]:
    lo, hi = (float(h) for h in hold)
    if not (math.isfinite(lo) and math.isfinite(hi) and dt <= lo <= hi):
        raise ValueError(f"excitation_hold = {hold!r} s must satisfy control_dt ({dt} s) <= shortest <= longest")
    return lo, hi


def _hold_steps(rng: np.random.Generator, step_count: int, hold_steps: tuple[int, int]) -> np.ndarray:
    """Random segment boundaries 0 = b0 < b1 < ... >= step_count with lengths in hold_steps."""
    lengths = rng.integers(hold_steps[0], hold_steps[1] + 1, size=step_count // hold_steps[0] + 2)
    return np.concatenate([[0], np.cumsum(lengths)])


def _signal(
    kind: str,
    rng: np.random.Generator,
    step_count: int,
    dt: float,
    lo: float,
    hi: float,
    hold_steps: tuple[int, int],
) -> np.ndarray:
    k = np.arange(step_count)
    if kind == "steps":  # piecewise constant levels, uniform in the bounds
        edges = _hold_steps(rng, step_count, hold_steps)
        levels = rng.uniform(lo, hi, size=edges.shape[0])
        return levels[np.searchsorted(edges, k, side="right") - 1]
    if kind == "smooth":  # random knots joined by smoothstep: C1, and inside the bounds (convex blend)
        edges = _hold_steps(rng, step_count, hold_steps)
        knots = rng.uniform(lo, hi, size=edges.shape[0] + 1)
        seg = np.searchsorted(edges, k, side="right") - 1
        tau = (k - edges[seg]) / (edges[seg + 1] - edges[seg])
        s = tau * tau * (3.0 - 2.0 * tau)
        return knots[seg] + (knots[seg + 1] - knots[seg]) * s
    if kind == "chirp":  # linear sweep between the hold range's half-period frequencies
        half = 0.5 * (hi - lo)
        amp = half * rng.uniform(0.3, 1.0)
        centre = rng.uniform(lo + amp, hi - amp)
        f_slow, f_fast = 0.5 / (hold_steps[1] * dt), 0.5 / (hold_steps[0] * dt)
        f0, f1 = (f_slow, f_fast) if rng.random() < 0.5 else (f_fast, f_slow)
        t = k * dt
        duration = max(step_count * dt, dt)
        phase = rng.uniform(0.0, 2.0 * np.pi) + 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / duration)
        return np.clip(centre + amp * np.sin(phase), lo, hi)  # clip only removes rounding at the bounds
    raise ValueError(f"excitation kind must be one of {EXCITATION_KINDS}, got {kind!r}")


def rate_limit(u: np.ndarray, rate: np.ndarray, dt: float) -> np.ndarray:
    """Slew-rate limit sequences ``u (..., T, m)``: successive samples move at most ``rate * dt``.

    Each sample moves from the previous output toward the target, so outputs stay inside any box the
    targets lie in. The first sample is kept.
    """
    u = np.asarray(u, dtype=np.float64)
    out = np.empty_like(u)
    out[..., 0, :] = u[..., 0, :]
    step = np.asarray(rate, dtype=np.float64) * dt
    for k in range(1, u.shape[-2]):
        out[..., k, :] = out[..., k - 1, :] + np.clip(u[..., k, :] - out[..., k - 1, :], -step, step)
    return out


def excitation(
    act_spec: Spec,
    *,
    step_count: int,
    dt: float,
    rng: np.random.Generator,
    kinds: Sequence[str] = EXCITATION_KINDS,
    hold: tuple[float, float] | None = None,
    act_rate_limit=None,
) -> np.ndarray:
    """Draw one episode's input sequence (step_count, act_dim) inside the action bounds.

    Each action component gets one family from ``kinds``, chosen with ``rng``: ``"smooth"`` (random
    levels joined by smoothstep curves), ``"steps"`` (random levels held for random times) or ``"chirp"``
    (a sine sweeping between the slow and the fast end of ``hold``).

    Args:
        act_spec: action spec with finite bounds.
        step_count: number of samples.
        dt: control period [s].
        rng: the only source of randomness.
        kinds: families to choose from.
        hold: (shortest, longest) hold time [s]; ``None`` means (5 dt, 50 dt).
        act_rate_limit: optional rate limit [action unit/s], scalar or per component.

    Raises:
        ValueError: on infinite bounds, a bad kind, hold range or rate limit.
    """
    dt = check_positive("dt", dt, "s")
    if isinstance(step_count, bool) or not isinstance(step_count, int | np.integer) or step_count < 1:
        raise ValueError(f"step_count must be an integer >= 1, got {step_count!r}")
    lo, hi = act_bounds(act_spec)
    h_lo, h_hi = hold_range(hold, dt) if hold is not None else (5 * dt, 50 * dt)
    hold_steps = (max(1, round(h_lo / dt)), max(1, round(h_hi / dt)))
    bad = [k for k in kinds if k not in EXCITATION_KINDS]
    if bad or not kinds:
        raise ValueError(f"excitation kinds must be a non-empty subset of {EXCITATION_KINDS}, got {kinds!r}")
    u = np.empty((step_count, act_spec.dim))
    for j in range(act_spec.dim):
        kind = kinds[int(rng.integers(len(kinds)))]
        u[:, j] = _signal(kind, rng, step_count, dt, lo[j], hi[j], hold_steps)
    if act_rate_limit is not None:
        u = rate_limit(u, rate_limit_array(act_rate_limit, act_spec), dt)
    return u


# ------------------------------------------------------------------------------------------ generation
