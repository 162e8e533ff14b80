"""The paper's adaptive CBF (control.paper_cbf.PaperCBF) and the filter's check horizon, nominal fallback and
monitor (control.safety.AdaptiveCBF): the condition recomputed independently, the selection rule as a
property, forward invariance on linear systems, and the adaptation law against a constant disturbance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from control.baselines import LinearModel
from control.controller import GenericController
from control.costs import QuadraticCost
from control.paper_cbf import PaperCBF
from control.safety import AdaptiveCBF, OutsideCircles, StateBox
from control.sbmpc import SBMPC

D64 = torch.float64
RADIUS = 0.5


def _circle():
    return OutsideCircles([[0.0, 0.0]], RADIUS, indices=(0, 1))


def _paper_slack(x0, X, eps, gamma, theta):
    """Phi_j + Pi_j - (1 - gamma)^j h(x_0) for the circle, in numpy: h = ||p|| - r, grad h = p / ||p||."""
    norm = np.linalg.norm(X, axis=-1)
    grad = X / norm[..., None]
    j = np.arange(1, X.shape[1] + 1)
    phi = norm - RADIUS + j * (grad @ theta)
    pi = -np.asarray(eps) * np.linalg.norm(grad, axis=-1)
    return phi + pi - (1 - gamma) ** j * (np.linalg.norm(x0) - RADIUS)


@settings(max_examples=200, deadline=None)
@given(
    K=st.integers(1, 12),
    H=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
    gamma=st.floats(0.05, 1.0),
    theta_norm=st.floats(0.0, 0.05),
    opt=st.integers(0, 11),
)
def test_paper_form_returns_the_optimum_or_the_nearest_admissible_candidate(K, H, seed, gamma, theta_norm, opt):
    """Property: the paper's condition as written in numpy decides admissibility; never an inadmissible
    candidate while an admissible one exists, and always the nearest one."""
    rng = np.random.default_rng(seed)
    opt = opt % K
    x0 = np.array([0.7, 0.0]) + rng.normal(0, 0.1, 2)
    X = x0 + np.cumsum(rng.normal(0, 0.3, (K, H, 2)), axis=1)
    assume(np.linalg.norm(X, axis=-1).min() > 1e-6)
    eps = np.sort(rng.uniform(0, 0.05, H))
    theta = rng.normal(size=2)
    theta *= theta_norm / max(np.linalg.norm(theta), 1e-12)
    cbf = PaperCBF(_circle(), gamma=gamma, eps=eps)
    cbf.theta_hat = theta
    slack = _paper_slack(x0, X, eps, gamma, theta)
    assume(np.abs(slack).min() > 1e-9)
    adm = (slack >= 0).all(-1)
    decision = cbf.filter(torch.tensor(x0), torch.tensor(X), None, opt)
    np.testing.assert_array_equal(decision.admissible.numpy(), adm)
    d = np.where(adm, ((X - X[opt]) ** 2).sum((1, 2)), np.inf)
    if adm[opt]:
        event("optimum admissible")
        assert decision.index == opt and not decision.intervened
    elif adm.any():
        assume(adm.sum() == 1 or np.sort(d)[1] - d.min() > 1e-9)
        event("nearest admissible")
        assert adm[decision.index] and decision.index == int(np.argmin(d)) and not decision.fallback
    else:
        event("fallback")
        assert decision.fallback and decision.fallback_level == 2


@settings(max_examples=150, deadline=None)
@given(
    K=st.integers(1, 10),
    H=st.integers(2, 5),
    J=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
    paper=st.booleans(),
)
def test_the_check_horizon_decides_on_its_first_steps_only(K, H, J, seed, paper):
    """Admissibility with check_horizon J is the full condition restricted to j = 1..J, in both forms."""
    J = min(J, H)
    rng = np.random.default_rng(seed)
    x0 = np.array([0.8, 0.1])
    X = x0 + np.cumsum(rng.normal(0, 0.25, (K, H, 2)), axis=1)
    assume(np.linalg.norm(X, axis=-1).min() > 1e-6)
    eps = np.sort(rng.uniform(0, 0.05, H))
    cls = PaperCBF if paper else AdaptiveCBF
    full = cls(_circle(), gamma=0.5, eps=eps)
    short = cls(_circle(), gamma=0.5, eps=eps, check_horizon=J)
    _h0, _hX, slack, _adm = full.evaluate(torch.tensor(x0), torch.tensor(X))
    assume(torch.abs(slack).min() > 1e-9)
    want = (slack[:, :J] >= 0).all(-1)
    assert torch.equal(short.evaluate(torch.tensor(x0), torch.tensor(X))[3], want)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="check_horizon"):
        AdaptiveCBF(_circle(), gamma=0.5, eps=[0.01, 0.02], check_horizon=3)
    with pytest.raises(ValueError, match="check_horizon"):
        AdaptiveCBF(_circle(), gamma=0.5, eps=[0.01], check_horizon=0)
    with pytest.raises(ValueError, match="fallback"):
        AdaptiveCBF(_circle(), gamma=0.5, eps=[0.01], fallback="optimum")
    with pytest.raises(ValueError, match="sustained_fallback"):
        AdaptiveCBF(_circle(), gamma=0.5, eps=[0.01], sustained_fallback=0)
    with pytest.raises(ValueError, match="adapt_gain"):
        PaperCBF(_circle(), gamma=0.5, eps=[0.01], adapt_gain=-1.0)


def test_nominal_fallback_keeps_to_the_task_while_the_prediction_is_safe():
    """A margin nothing meets: the nominal fallback takes the candidate nearest the optimum among those whose
    own prediction meets h(x_j) >= (1 - gamma)^j h(x_0), and the least unsafe when none does."""
    x0 = torch.tensor([1.0, 0.0], dtype=D64)
    X = torch.zeros(4, 2, 2, dtype=D64)
    X[:, :, 0] = torch.tensor([[0.95, 0.9], [0.99, 0.98], [2.0, 3.0], [0.6, 0.55]])
    # h0 = 0.5; with gamma = 0.5 the nominal condition needs h(x_1) >= 0.25 and h(x_2) >= 0.125
    margin = [3.0, 3.0]
    nominal = AdaptiveCBF(_circle(), gamma=0.5, eps=margin, fallback="nominal")
    decision = nominal.filter(x0, X, None, 3)  # optimum 3 fails the nominal condition (h = 0.1, 0.05)
    assert decision.fallback and decision.fallback_level == 1
    assert decision.index == 0  # 0 and 1 and 2 are nominally safe; 0 is nearest the optimum
    least = AdaptiveCBF(_circle(), gamma=0.5, eps=margin)
    assert least.filter(x0, X, None, 3).index == 2  # the largest min h
    X[:, :, 0] = torch.tensor([[0.7, 0.6], [0.72, 0.65], [0.6, 0.52], [0.55, 0.51]])  # none nominally safe
    decision = nominal.filter(x0, X, None, 3)
    assert decision.fallback_level == 2 and decision.index == 1


def test_the_monitor_flags_a_sustained_fallback_and_errors_beyond_the_bound():
    cbf = AdaptiveCBF(_circle(), gamma=0.5, eps=[10.0], sustained_fallback=3, calibration_alpha=0.05)
    x0 = torch.tensor([1.0, 0.0], dtype=D64)
    X = torch.tensor([[[1.2, 0.0]]], dtype=D64)
    flags = [cbf.filter(x0, X, None, 0).degraded for _ in range(4)]
    assert flags == [False, False, True, True] and cbf.degraded_periods == 2
    assert cbf.interventions[-1].degraded and cbf.interventions[-1].fallback_level == 2
    ok = AdaptiveCBF(_circle(), gamma=0.5, eps=[0.01])
    for k in range(60):
        ok.update(np.array([1.0, 0.0]), np.array([1.0, 0.005 if k % 40 else 0.05]))  # within eps, rare misses
    assert not ok.out_of_calibration
    for _ in range(20):
        ok.update(np.array([1.0, 0.0]), np.array([1.0, 0.05]))  # every error beyond eps_1
    assert ok.out_of_calibration and ok.degraded
    decision = ok.filter(x0, torch.tensor([[[2.0, 0.0]]], dtype=D64), None, 0)
    assert decision.degraded and not decision.fallback


def test_the_step_record_reports_the_fallback_rule_and_the_monitor():
    """A controller on a half-plane with a margin nothing meets: every step record says it fell back, by
    which rule, and from the tenth period in a row on that the filter is degraded."""
    model, _safe, ctrl = _half_plane_controller(
        lambda s: AdaptiveCBF(s, gamma=0.5, eps=np.full(5, 5.0), fallback="nominal", sustained_fallback=10),
        [2.0, 0.0],
        seed=0,
    )
    records = [ctrl.step(np.array([0.0, 0.0]))[1] for _ in range(12)]
    assert all(r.fallback and r.fallback_level in (1, 2) for r in records)
    assert [r.degraded for r in records] == [False] * 9 + [True] * 3


# ------------------------------------------------------------------------------ closed loop, linear plants
DT = 0.1


def _half_plane_controller(cbf_factory, goal, seed):
    """Single integrator p' = p + dt u in 2-D, speed <= 1 m/s, safe set x <= 1 (an affine h = 1 - x)."""
    model = LinearModel.single_integrator(2, dt=DT, dtype=D64)
    safe = StateBox([-math.inf, -math.inf], [1.0, math.inf])
    cost = QuadraticCost(state_weight=1.0, action_weight=0.0, reference=goal, terminal_weight=5.0)
    sampler = SBMPC(
        model,
        cost,
        horizon=5,
        samples=32,
        lambda_=0.05,
        noise_sigma=0.8,
        action_low=-1.0,
        action_high=1.0,
        generator=torch.Generator().manual_seed(seed),
        dtype=D64,
    )
    controller = GenericController(model, sampler, cbf_factory(safe))
    controller.reset(seed)
    return model, safe, controller


def _true_h_min(model, safe, controller, start, disturbance, steps=30) -> float:
    x, h_min = np.array(start, dtype=np.float64), math.inf
    for _ in range(steps):
        u, _ = controller.step(x)
        x = model.A @ x + model.B @ u + disturbance
        h_min = min(h_min, float(safe.h(torch.tensor(x))))
    return h_min


@pytest.mark.parametrize("form", [AdaptiveCBF, PaperCBF])
def test_an_exact_model_with_zero_bound_stays_inside_the_safe_set(form):
    """Zero model error, zero bound: every trajectory the filter lets through stays in C, in both forms,
    while the unfiltered task (a goal beyond the boundary) leaves it."""
    for seed in range(10):
        start = [0.2 + 0.05 * seed, 0.1 * seed - 0.5]
        model, safe, ctrl = _half_plane_controller(lambda s: form(s, gamma=0.3, eps=np.zeros(5)), [2.0, 0.0], seed)
        assert _true_h_min(model, safe, ctrl, start, np.zeros(2)) >= -1e-12
        assert not any(r.fallback for r in ctrl.safety_filter.interventions)
        _m, _s, free = _half_plane_controller(lambda s: form(s, gamma=1.0, eps=np.zeros(5)), [2.0, 0.0], seed)
        free.safety_filter = None
        assert _true_h_min(model, safe, free, start, np.zeros(2)) < 0


def _certified_steps(model, safe, controller, start, disturbance, gamma, steps=30) -> tuple[int, int]:
    """(periods with an admissible candidate, those among them whose true next state broke the one-step
    condition h(x_{k+1}) >= (1 - gamma) h(x_k)): what a CBF certifies, sampling feasibility aside."""
    x = np.array(start, dtype=np.float64)
    certified = broken = 0
    for _ in range(steps):
        h_now = float(safe.h(torch.tensor(x)))
        u, record = controller.step(x)
        x = model.A @ x + model.B @ u + disturbance
        if not record.fallback:
            certified += 1
            broken += float(safe.h(torch.tensor(x))) < (1 - gamma) * h_now - 1e-9
    return certified, broken


def test_the_paper_adaptation_law_learns_a_constant_push_toward_the_boundary():
    """A constant disturbance d = (delta, 0) toward x = 1, no calibrated bound (eps = 0): the law
    theta_hat <- P(theta_hat - Gamma grad h) settles at d (grad h = (-1, 0), projected onto ||theta|| <=
    delta_hat = delta), for which the first-order condition is exact on this affine h: every period with an
    admissible candidate then keeps the true one-step condition. With the adaptation off (theta_hat = 0)
    the same push breaks it."""
    delta, gamma = 0.02, 0.3
    counts = {True: [0, 0], False: [0, 0]}
    for seed in range(10):
        start = [0.5, 0.1 * seed - 0.5]
        for adaptive in (True, False):
            model, safe, ctrl = _half_plane_controller(
                lambda s, a=adaptive: PaperCBF(
                    s, gamma=gamma, eps=np.zeros(5), adaptive=a, initial_mismatch=delta, adapt_gain=1.0
                ),
                [2.0, 0.0],
                seed,
            )
            certified, broken = _certified_steps(model, safe, ctrl, start, np.array([delta, 0.0]), gamma)
            counts[adaptive][0] += certified
            counts[adaptive][1] += broken
            if adaptive:
                np.testing.assert_allclose(ctrl.safety_filter.theta_hat, [delta, 0.0], atol=1e-12)
    assert counts[True][0] > 200 and counts[True][1] == 0
    assert counts[False][1] > 10
