"""Calibrated model-error bounds: split conformal per horizon step, and adaptive conformal for drift.

The score of a prediction ``j`` steps ahead is the Euclidean norm of its error,
``R^(j) = ||x_j - x_hat_j||`` (research/models.md §4.3), over all state components or a chosen subset
(e.g. the tip position a safe set is defined on). Split conformal [AB21] on n held-out scores gives
``eps_j = q_hat_j``, the ceil((n + 1)(1 - alpha))-th smallest score, and then
``P(R_test^(j) <= eps_j) >= 1 - alpha`` for a test window exchangeable with the calibration windows. With
``joint=True`` each step uses alpha / H (union bound), so the whole horizon is covered at once with
probability >= 1 - alpha. These are the eps_j the robust CBF of §4.2 subtracts.

Windows cut from the same episode are not independent; the guarantee is exact when each calibration
episode contributes one window at a random start, and holds approximately (the usual practice) when all
windows are pooled.

Under drift (fatigue, habituation) the scores stop being exchangeable; :class:`AdaptiveConformal`
implements adaptive conformal inference [GC21], alpha_{t+1} = alpha_t + eta (alpha - 1[R_t > q_t]),
whose long-run miscoverage tends to alpha for any sequence of scores.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softsim.params import check_positive, check_scalar


def _check_alpha(alpha) -> float:
    a = check_scalar("alpha", alpha, "", low=0.0, high=1.0, low_open=True)
    if a >= 1.0:
        raise ValueError(f"alpha = {alpha!r} is outside the allowed range (0, 1)")
    return a


def _rank_quantile(sorted_scores: np.ndarray, alpha: float) -> float:
    """The ceil((n + 1)(1 - alpha))-th smallest of n sorted scores; +inf past n, -inf below 1."""
    n = sorted_scores.shape[0]
    rank = math.ceil((n + 1) * (1.0 - alpha) - 1e-12)  # the tolerance keeps (n+1)(1-alpha) integers exact
    if rank > n:
        return math.inf
    if rank < 1:
        return -math.inf
    return float(sorted_scores[rank - 1])


def conformal_quantile(scores, alpha: float = 0.05) -> float:
    """Split-conformal threshold q_hat: the ceil((n + 1)(1 - alpha))-th smallest of n scores.

    Args:
        scores: 1-D array of n finite, non-negative calibration scores.
        alpha: miscoverage level in (0, 1).

    Raises:
        ValueError: on a bad alpha, non-finite or negative scores, or too few scores for the level
            (n must be at least ceil((1 - alpha) / alpha)).
    """
    alpha = _check_alpha(alpha)
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 1 or s.shape[0] == 0:
        raise ValueError(f"scores must be a non-empty 1-D array, got shape {s.shape}")
    if not np.isfinite(s).all() or (s < 0).any():
        raise ValueError("scores must be finite and >= 0")
    need = math.ceil((1.0 - alpha) / alpha - 1e-12)
    if s.shape[0] < need:
        raise ValueError(f"alpha = {alpha} needs at least {need} calibration scores, got {s.shape[0]}")
    return _rank_quantile(np.sort(s), alpha)


@dataclass(frozen=True, kw_only=True)
class ConformalBound:
    """Per-horizon-step error bounds, as stored in a checkpoint under ``extra["conformal"]``.

    Attributes:
        alpha: miscoverage level the bounds were calibrated for.
        eps: eps_j for j = 1..H [state units], a tuple of length H.
        n: number of calibration scores per step.
        joint: true if eps covers the whole horizon at once (alpha / H per step), false per step.
        components: indices of the state components the score measures; ``None`` means all.
    """

    alpha: float
    eps: tuple[float, ...]
    n: int
    joint: bool = False
    components: tuple[int, ...] | None = None

    @property
    def horizon(self) -> int:
        """H, the number of steps the bounds cover."""
        return len(self.eps)

    def to_dict(self) -> dict:
        """Plain-value form for a checkpoint's ``extra``."""
        return {
            "alpha": self.alpha,
            "eps": list(self.eps),
            "n": self.n,
            "joint": self.joint,
            "components": None if self.components is None else list(self.components),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ConformalBound:
        """Inverse of :meth:`to_dict`."""
        comps = d.get("components")
        return cls(
            alpha=float(d["alpha"]),
            eps=tuple(float(e) for e in d["eps"]),
            n=int(d["n"]),
            joint=bool(d.get("joint", False)),
            components=None if comps is None else tuple(comps),
        )

    @classmethod
    def from_model(cls, model) -> ConformalBound:
        """The bound stored in a loaded model's checkpoint metadata.

        Raises:
            ValueError: if the checkpoint carries none.
        """
        d = getattr(model, "extra", {}).get("conformal")
        if d is None:
            raise ValueError("this checkpoint carries no conformal bound; calibrate it with control.conformal")
        return cls.from_dict(d)

    def covered(self, scores) -> np.ndarray:
        """Boolean ``(N, H)``: which of the scores ``(N, H)`` lie within their step's bound."""
        s = np.asarray(scores, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.horizon:
            raise ValueError(f"scores must have shape (N, {self.horizon}), got {s.shape}")
        return s <= np.asarray(self.eps)


def calibrate(
    scores, *, alpha: float = 0.05, joint: bool = False, components: Sequence[int] | None = None
) -> ConformalBound:
    """Split-conformal bounds eps_j from held-out scores ``(n, H)`` (see :func:`rollout_scores`).

    Args:
        scores: ``(n, H)`` non-negative scores, row i the errors of window i at steps 1..H.
        alpha: miscoverage level.
        joint: use alpha / H per step, so that all H steps are covered at once with probability
            >= 1 - alpha.
        components: recorded in the bound: the state components the scores were computed on.

    Raises:
        ValueError: as :func:`conformal_quantile`.
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 2 or 0 in s.shape:
        raise ValueError(f"scores must have shape (n, H) with n, H >= 1, got {s.shape}")
    alpha = _check_alpha(alpha)
    level = alpha / s.shape[1] if joint else alpha
    eps = tuple(conformal_quantile(s[:, j], level) for j in range(s.shape[1]))
    return ConformalBound(
        alpha=alpha,
        eps=eps,
        n=int(s.shape[0]),
        joint=bool(joint),
        components=None if components is None else tuple(int(c) for c in components),
    )


def rollout_scores(model, x0, U, X, *, components: Sequence[int] | None = None, batch_size: int = 4096):
    """Scores ``||X[:, j] - X_hat[:, j]||`` ``(N, H)`` of a dynamics model's open-loop rollouts.

    Args:
        model: a :class:`control.dynamics.DynamicsModel` (torch).
        x0: ``(N, n)`` start states.
        U: ``(N, H, m)`` inputs.
        X: ``(N, H, n)`` true states after each input.
        components: state components the norm is taken over; ``None`` for all.
        batch_size: windows rolled out per call.
    """
    import torch

    x0, U, X = (np.asarray(a, dtype=np.float64) for a in (x0, U, X))
    if X.ndim != 3 or x0.shape != (X.shape[0], X.shape[2]) or U.shape[:2] != X.shape[:2]:
        raise ValueError(
            f"x0, U, X must have shapes (N, n), (N, H, m), (N, H, n); got {x0.shape}, {U.shape}, {X.shape}"
        )
    out = np.empty(X.shape[:2])
    with torch.no_grad():
        for a in range(0, X.shape[0], batch_size):
            pred = model.rollout(torch.as_tensor(x0[a : a + batch_size]), torch.as_tensor(U[a : a + batch_size]))
            err = pred.detach().cpu().double().numpy() - X[a : a + batch_size]
            if components is not None:
                err = err[..., list(components)]
            out[a : a + batch_size] = np.linalg.norm(err, axis=-1)
    if not np.isfinite(out).all():
        raise ValueError("the model's rollout produced non-finite states")
    return out


class AdaptiveConformal:
    """Adaptive conformal inference (Gibbs & Candès 2021) for a stream of scores under drift.

    The threshold q_t is the split-conformal quantile at level alpha_t of the most recent scores; after
    each observed score, ``alpha_t`` moves by ``eta (alpha - err_t)``, with err_t = 1[R_t > q_t]. For
    alpha_t <= 0 the threshold is +inf, for alpha_t >= 1 it is -inf, which keeps alpha_t within
    [-eta, 1 + eta]; hence, for any score sequence,
    ``|mean(err_1..err_T) - alpha| <= (max(alpha_1, 1 - alpha_1) + eta) / (eta T)`` ([GC21], their
    finite-sample bound on the long-run miscoverage).

    Args:
        scores: initial calibration scores (1-D), e.g. one column of :func:`rollout_scores`.
        alpha: target miscoverage.
        eta: step size; larger adapts faster, with a noisier alpha_t. The default 0.005 is one of the
            values Gibbs & Candès use.
        window: how many of the most recent scores the quantile is taken over; ``None`` keeps as many
            as were given initially.
    """

    def __init__(self, scores, *, alpha: float = 0.05, eta: float = 0.005, window: int | None = None):
        s = np.asarray(scores, dtype=np.float64)
        if s.ndim != 1 or s.shape[0] == 0 or not np.isfinite(s).all() or (s < 0).any():
            raise ValueError("scores must be a non-empty 1-D array of finite values >= 0")
        self.alpha = _check_alpha(alpha)
        self.eta = check_positive("eta", eta, "")
        if window is None:
            window = s.shape[0]
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be an integer >= 1 or None, got {window!r}")
        self.alpha_t = self.alpha
        self._scores: deque[float] = deque(s[-window:].tolist(), maxlen=window)
        self.step_count = 0
        self.miss_count = 0

    @property
    def threshold(self) -> float:
        """q_t, the current bound on the next score (+inf when alpha_t <= 0)."""
        if self.alpha_t <= 0.0:
            return math.inf
        if self.alpha_t >= 1.0:
            return -math.inf
        return _rank_quantile(np.sort(np.fromiter(self._scores, float)), self.alpha_t)

    @property
    def miscoverage(self) -> float:
        """Fraction of updates so far whose score exceeded the threshold."""
        return self.miss_count / self.step_count if self.step_count else 0.0

    def update(self, score: float) -> bool:
        """Observe the next score; return whether it exceeded the threshold that was in force.

        Raises:
            ValueError: on a negative or non-finite score.
        """
        r = check_scalar("score", score, "", low=0.0)
        miss = r > self.threshold
        self.alpha_t += self.eta * (self.alpha - float(miss))
        self._scores.append(r)
        self.step_count += 1
        self.miss_count += int(miss)
        return miss
