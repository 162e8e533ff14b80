"""The paper's adaptive CBF, read in discrete time over sampled candidates, beside :class:`control.safety.AdaptiveCBF`.

The paper defines the adaptive safe region ``C = {x_k | Phi + Pi >= 0}`` with

    Pi  = f_opt^T (dh/dx) ||dh/dx|| eps_bar          (a control-related term)
    Phi = (theta_hat + dh/dtheta_hat)^T dh/dx + h     (the adaptive term)
    d theta_hat / dt = -dh/dx                         (the adaptation law)

and selects, as our filter does, the admissible candidate nearest the optimum, mapped back to its inputs.
:class:`PaperCBF` implements it literally where the text is unambiguous, and where it is not, with the
reading that makes it a valid CBF condition (docs/controller.md, "The paper's form"):

- ``theta_hat`` (n,) is an estimate of the model's additive one-step error in state space, so the
  j-step prediction is off by ``c_j theta`` (``c_j = j``, the accumulation :class:`AdaptiveCBF` uses with
  ``error_growth = 1``). ``dh/dtheta_hat`` is zero: no safe set here depends on ``theta``.
- ``Phi_j = h(x_j) + c_j theta_hat^T grad h(x_j)``: ``h`` at the bias-corrected prediction, to first order.
- ``Pi_j = -eps_bar_j ||grad h(x_j)||``: the largest first-order change of ``h`` over the calibrated error
  ball ``||e|| <= eps_bar_j`` (the conformal bound of the checkpoint), along the candidate's prediction
  (``f_opt``: the flow the condition is evaluated along). The sign is negative, the only one for which
  ``Phi + Pi >= 0`` implies ``h >= 0`` for the true state; with a positive ``Pi`` a state outside ``C``
  could pass.
- Discrete-time CBF decay as in :class:`AdaptiveCBF`: candidate ``i`` is admissible iff
  ``Phi_j + Pi_j >= (1 - gamma)^j h(x_0)`` for ``j = 1..J``; ``gamma = 1`` is the paper's ``Phi + Pi >= 0``.
- The adaptation law per control period: ``theta_hat <- P(theta_hat - Gamma grad h(x_k))``, with ``x_k``
  the observed state and ``P`` the projection onto the ball ``||theta|| <= delta_hat``, ``delta_hat`` the
  observed one-step excess error as :class:`AdaptiveCBF` estimates it. The law moves ``theta_hat`` against
  ``grad h`` (toward the boundary: the pessimistic direction), and the projection keeps it within what the
  data show; with a constant gradient it settles at ``-delta_hat grad h / ||grad h||``.

For an affine ``h`` (a half-plane) the first-order terms are exact, and the condition then certifies
``h(x_true_j) >= (1 - gamma)^j h(x_0)`` whenever the true error is ``c_j theta + e_j`` with
``||e_j|| <= eps_bar_j`` and ``theta_hat^T grad h <= theta^T grad h`` (tests/control/test_paper_cbf.py).
For a curved ``h`` the linearisation is not a bound: a tube's ``h = r - dist`` is concave, so the
first-order ``Phi`` can exceed the true value by the curvature term; :class:`AdaptiveCBF`'s condition,
``h(x_j) - L_h (eps_j + c_j delta_hat)``, holds for any ``L_h``-Lipschitz ``h``.

The filter runs eagerly only (``theta_hat`` changes on the host every period); it refuses to be captured
in a CUDA graph.
"""

from __future__ import annotations

import numpy as np
import torch

from control.safety import AdaptiveCBF, SafeSet
from softsim.params import check_nonnegative

__all__ = ["PaperCBF"]


class PaperCBF(AdaptiveCBF):
    """The paper's ``C = {Phi + Pi >= 0}`` (module docstring) with :class:`AdaptiveCBF`'s selection rule.

    Args:
        safe_set, gamma, eps, ...: as :class:`control.safety.AdaptiveCBF` (``eps`` is ``eps_bar``;
            ``lipschitz`` and ``error_growth`` are not used: ``||grad h||`` stands for ``L_h``, and the bias
            accumulates linearly).
        adapt_gain: ``Gamma`` >= 0 [state units per period per unit of ``grad h``], the step of the
            adaptation law; 0 keeps ``theta_hat`` at zero.

    Raises:
        ValueError: on bad arguments, as :class:`AdaptiveCBF`.
    """

    def __init__(self, safe_set: SafeSet, *, adapt_gain: float = 5e-4, **kwargs):
        self.adapt_gain = check_nonnegative("adapt_gain", adapt_gain, "state units per period")
        self._next_step = 0
        super().__init__(safe_set, **kwargs)

    def reset(self) -> None:
        """Forget ``theta_hat``, the mismatch estimate and the intervention log."""
        super().reset()
        self.theta_hat = None
        """``theta_hat`` (n,) float64, the additive one-step error estimate (``None`` before the first update)."""
        self._next_step = 0

    def _theta(self, like: torch.Tensor) -> torch.Tensor:
        if torch.cuda.is_available() and torch.cuda.is_current_stream_capturing():
            raise ValueError("PaperCBF updates theta_hat on the host every period: it cannot run in a CUDA graph")
        n = like.shape[-1]
        theta = np.zeros(n) if self.theta_hat is None else self.theta_hat
        return torch.as_tensor(theta, dtype=like.dtype, device=like.device)

    @torch.inference_mode()
    def bound(self, x0: torch.Tensor, *, step=0, mismatch=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h(x_0), (1 - gamma)^j h(x_0))``: the part of the condition the observed state fixes."""
        h0 = self.safe_set.h(x0, step=step)
        return h0, self._t("decay", self._decay, x0) * h0

    @torch.inference_mode()
    def evaluate(self, x0, X, U=None, *, step=0, mismatch=None, bound=None):
        """``(h(x_0), Phi_j, s_j, admissible)`` with ``s_j = Phi_j + Pi_j - (1 - gamma)^j h(x_0)``.

        Arguments and shapes as :meth:`control.safety.AdaptiveCBF.evaluate`. The second entry is ``Phi_j``,
        ``h`` at the bias-corrected prediction, where the robust form returns ``h(x_j)``: the selection's
        fallbacks then rank the candidates by what the adaptive term expects, not by the raw prediction.
        """
        self._check(x0, X, U)
        steps = step + torch.arange(1, self.horizon + 1, device=X.device)
        h0, decayed = self.bound(x0, step=step) if bound is None else bound
        hX, grad = self.safe_set.h_and_grad(X, step=steps)
        accumulated = self._t("growth_paper", np.arange(1, self.horizon + 1, dtype=np.float64), X)
        phi = hX + accumulated * (grad @ self._theta(X))
        pi = -self._t("eps", self.eps, X) * grad.norm(dim=-1)
        slack = phi + pi - decayed
        return h0, phi, slack, self._admissible(slack, U, steps)

    def decide(self, x0, X, U, optimum_index, *, step=0, evaluated=None):
        """As :meth:`control.safety.AdaptiveCBF.decide` (no ``mismatch`` tensor: runs eagerly)."""
        pending = super().decide(x0, X, U, optimum_index, step=step, evaluated=evaluated)
        self._next_step = int(step) + 1
        return pending

    def _adapt(self, observed_state, predicted_state) -> float:
        """``delta_hat`` as :meth:`AdaptiveCBF.update`, then one step of the adaptation law.

        ``theta_hat <- P(theta_hat - Gamma grad h(x_obs))``, ``grad h`` at the observed state (as
        :attr:`innovation` gives it) and the period after the last decision, ``P`` the projection onto
        ``||theta|| <= delta_hat``.
        """
        err = super()._adapt(observed_state, predicted_state)
        x = torch.as_tensor(np.asarray(observed_state, dtype=np.float64).reshape(-1))
        _h, grad = self.safe_set.h_and_grad(x, step=self._next_step)
        theta = np.zeros(x.shape[0]) if self.theta_hat is None else self.theta_hat
        if self.adaptive:
            theta = theta - self.adapt_gain * grad.numpy()
            norm = float(np.linalg.norm(theta))
            if norm > self.mismatch:
                theta = theta * (self.mismatch / norm) if norm > 0 else theta
        self.theta_hat = theta
        return err
