"""Safe sets with a priority: a hard set the CBF filter enforces, a soft set the cost penalises.

Some tasks have two kinds of safety: an obstacle the robot must never touch, and a tube around the
reference it should keep but may leave for a while to get around the obstacle (the paper's obstacle
experiment: the arm-surface safety function is prioritised, the tube safety function dips, then both
recover). Putting both into one CBF condition makes the filter find nothing admissible wherever the
obstacle forces a detour out of the tube. The priority is instead made explicit:

* the **hard** set goes to the filter (:class:`control.safety.AdaptiveCBF`), which never relaxes it;
* the **soft** set goes into the sampling controller's cost as a slack penalty,
  ``J' = J + w sum_k max(0, m - h_soft(x_k))^2`` (:class:`SoftSetPenalty`): a candidate that leaves the soft
  set, or comes within the margin ``m`` of its boundary, pays for it quadratically, so the controller stays
  inside it whenever the hard set lets it, and leaves it by as little and as briefly as it must.
"""

from __future__ import annotations

import torch

from control.safe_sets import SafeSet
from softsim.params import check_nonnegative

__all__ = ["SoftSetPenalty"]


class SoftSetPenalty:
    """A task cost plus a quadratic penalty on the slack of a soft safe set.

    ``running(X, U) = cost.running(X, U) + weight * max(0, margin - h(x_k))^2`` per predicted step, with
    ``h`` read at the control period each predicted state belongs to (:meth:`set_step`); ``terminal`` and
    ``set_reference`` are the wrapped cost's. Use it as the ``cost`` of :class:`control.sbmpc.SBMPC`.

    Args:
        cost: the task cost (e.g. :class:`control.costs.QuadraticCost`).
        safe_set: the soft set (a state-domain :class:`control.safety.SafeSet`, ``h >= 0`` inside).
        weight: ``w`` >= 0 [cost units per h unit^2].
        margin: ``m`` >= 0 [h units]: the penalty starts this far inside the boundary (0: at the boundary).

    The step is read on the host each period (a time-varying set such as a phased tube switches there), so a
    controller with this cost runs eagerly, not as a replayed CUDA graph.
    """

    def __init__(self, cost, safe_set: SafeSet, *, weight: float, margin: float = 0.0):
        if not isinstance(safe_set, SafeSet) or safe_set.domain != "state":
            raise ValueError("safe_set must be a state-domain SafeSet")
        self.cost = cost
        self.safe_set = safe_set
        self.weight = check_nonnegative("weight", weight, "cost units per h unit^2")
        self.margin = check_nonnegative("margin", margin, "h units")
        self.step = 0
        """The control period of the current state; predicted state ``k`` (1-based) is period ``step + k``."""

    def set_step(self, step: int) -> None:
        """The control-period index of the state the next candidates start from (passed on to a wrapped
        cost that takes it, so that penalties can be stacked)."""
        self.step = int(step)
        if hasattr(self.cost, "set_step"):
            self.cost.set_step(step)

    def set_reference(self, reference) -> None:
        """The wrapped cost's ``set_reference``."""
        self.cost.set_reference(reference)

    def slack(self, X: torch.Tensor) -> torch.Tensor:
        """``max(0, margin - h(x_k))`` per candidate and predicted step, shape (K, H) [h units]."""
        steps = self.step + 1 + torch.arange(X.shape[1], device=X.device)
        h = self.safe_set.h(X, step=steps)
        return torch.clamp(self.margin - h, min=0.0)

    def running(self, X, U):
        base = self.cost.running(X, U)
        if self.weight == 0.0:
            return base
        return base + self.weight * self.slack(X).square().to(base.dtype)

    def terminal(self, x_last):
        return self.cost.terminal(x_last)
