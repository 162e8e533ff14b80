"""The one-step certificate (AdaptiveCBF(check_horizon=1)) holds at its calibrated level in closed loop.

The claim (docs/controller.md, "A tighter certificate"): with eps_1 the split-conformal (1 - alpha) quantile of
the one-step prediction error, every period in which the filter applies an admissible candidate has
``h(x_{k+1}) >= (1 - gamma) h(x_k)`` for the true system with probability >= 1 - alpha. Checked on a single
integrator with Gaussian process noise that the nominal model does not know, pressed against a disc by a
reference inside it, so that the condition is active in most periods.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from control.baselines import LinearModel
from control.conformal import calibrate
from control.controller import GenericController
from control.costs import QuadraticCost
from control.safety import AdaptiveCBF, OutsideCircles
from control.sbmpc import SBMPC

D64 = torch.float64
DT, SIGMA, GAMMA, ALPHA = 0.1, 0.02, 0.3, 0.1
DISC = OutsideCircles([[0.5, 0.0]], 0.3, indices=(0, 1))


def _one_step_errors(rng, n):
    """What a calibration set of the true system's one-step errors against the nominal model looks like."""
    return np.linalg.norm(rng.normal(0.0, SIGMA, size=(n, 2)), axis=1)[:, None]


def _closed_loop(eps1: float, *, periods: int, seed: int):
    """Run the filter with bound ``eps1``; return (periods with an admissible choice, of them the failures of
    h(x_{k+1}) >= (1 - gamma) h(x_k))."""
    rng = np.random.default_rng(seed)
    model = LinearModel.single_integrator(2, dt=DT, dtype=D64)
    cost = QuadraticCost(state_weight=1.0, action_weight=1e-3, reference=[0.5, 0.0])  # inside the disc
    sampler = SBMPC(
        model,
        cost,
        horizon=4,
        samples=64,
        lambda_=0.01,
        noise_sigma=0.5,
        action_low=-1.0,
        action_high=1.0,
        generator=torch.Generator().manual_seed(seed),
        dtype=D64,
    )
    cbf = AdaptiveCBF(DISC, gamma=GAMMA, eps=np.full(4, eps1), adaptive=False, check_horizon=1, fallback="nominal")
    controller = GenericController(model, sampler, cbf)
    controller.reset(seed)
    x = np.array([0.0, 0.05])
    checked = failed = 0
    for _ in range(periods):
        h0 = float(DISC.h(torch.as_tensor(x)))
        u, record = controller.step(x)
        x = x + DT * np.asarray(u) + rng.normal(0.0, SIGMA, size=2)
        if not record.fallback:
            checked += 1
            failed += float(DISC.h(torch.as_tensor(x))) < (1.0 - GAMMA) * h0
    return checked, failed


def test_the_one_step_condition_holds_at_the_calibrated_level():
    rng = np.random.default_rng(0)
    eps1 = calibrate(_one_step_errors(rng, 2000), alpha=ALPHA).eps[0]
    checked, failed = _closed_loop(eps1, periods=600, seed=1)
    assert checked >= 500  # the filter found an admissible candidate in almost every period
    rate = failed / checked
    # the certificate: <= alpha, with three binomial standard deviations of slack
    assert rate <= ALPHA + 3.0 * math.sqrt(ALPHA * (1 - ALPHA) / checked), (rate, checked)


def test_without_the_margin_the_condition_fails_far_more_often():
    """Not vacuous: pressed against the disc, a filter that trusts the nominal model (eps = 0) fails the
    condition in more than 1.5 alpha of its periods (measured 130 of 579; with the calibrated bound 2 of 559: the norm
    bound also covers the error's direction along the boundary, which h does not read)."""
    checked, failed = _closed_loop(0.0, periods=600, seed=1)
    assert failed / checked > 1.5 * ALPHA, (failed, checked)
