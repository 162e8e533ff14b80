"""control.soft_sets: the soft set's slack penalty in closed form, and the priority in closed loop: a
point robot following a straight path through a disc keeps out of the disc (the hard set, the CBF) and
leaves the tube around the path (the soft set, the cost) only near the disc; a penalty heavier than the
price of falling behind stalls it in front of the disc instead (docs/controller.md, "Hard and soft sets")."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from control.baselines import LinearModel
from control.controller import GenericController
from control.costs import QuadraticCost
from control.safety import AdaptiveCBF, OutsideCircles, Tube
from control.sbmpc import SBMPC
from control.soft_sets import SoftSetPenalty

D64 = torch.float64


def test_penalty_is_zero_inside_and_quadratic_in_the_slack_outside():
    tube = Tube([[0.0, 0.0], [1.0, 0.0]], 0.1, indices=(0, 1))
    base = QuadraticCost(state_weight=0.0, action_weight=0.0, reference=[0.0, 0.0])
    cost = SoftSetPenalty(base, tube, weight=100.0, margin=0.02)
    X = torch.tensor([[[0.5, 0.0], [0.5, 0.09], [0.5, 0.15]]], dtype=D64)  # h = 0.1, 0.01, -0.05
    U = torch.zeros(1, 3, 2, dtype=D64)
    np.testing.assert_allclose(cost.slack(X).numpy(), [[0.0, 0.01, 0.07]], atol=1e-15)
    np.testing.assert_allclose(cost.running(X, U).numpy(), [[0.0, 100 * 0.01**2, 100 * 0.07**2]], rtol=1e-12)
    assert torch.equal(cost.terminal(X[:, -1]), base.terminal(X[:, -1]))
    assert torch.equal(SoftSetPenalty(base, tube, weight=0.0).running(X, U), base.running(X, U))


def test_the_step_reaches_a_time_varying_soft_set():
    """A time-indexed tube: predicted state k of a period starting at step s is read at s + k."""
    moving = Tube([[0.1 * k, 0.0] for k in range(6)], 0.05, indices=(0, 1), time_indexed=True)
    cost = SoftSetPenalty(QuadraticCost(state_weight=0.0, action_weight=0.0, reference=[0.0, 0.0]), moving, weight=1.0)
    X = torch.tensor([[[0.1, 0.0], [0.2, 0.0]]], dtype=D64)  # on the path's points of steps 1 and 2
    cost.set_step(0)
    np.testing.assert_allclose(cost.slack(X).numpy(), [[0.0, 0.0]], atol=1e-15)
    cost.set_step(1)  # now they are one step behind: 0.1 m off, 0.05 m out
    np.testing.assert_allclose(cost.slack(X).numpy(), [[0.05, 0.05]], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "fragment"), [({"weight": -1.0}, "weight"), ({"weight": 1.0, "margin": -0.1}, "margin")]
)
def test_bad_arguments_name_themselves(kwargs, fragment):
    tube = Tube([[0.0, 0.0], [1.0, 0.0]], 0.1, indices=(0, 1))
    with pytest.raises(ValueError, match=fragment):
        SoftSetPenalty(QuadraticCost(state_weight=1.0, action_weight=0.0, reference=[0.0, 0.0]), tube, **kwargs)


def _run(*, weight: float, steps: int = 80):
    """A single integrator (x' = u, |u| <= 1 m/s, dt = 0.05 s) tracks a point moving along y = 0 at
    0.5 m/s through a disc of radius 0.2 m at (0.8, -0.06) (off the path's line, so that a short horizon sees the
    way round above it); the tube around the path is 0.1 m wide. The
    CBF keeps the robot out of the disc; the tube enters the cost as a slack penalty of ``weight``."""
    dt, H = 0.05, 8
    model = LinearModel.single_integrator(2, dt=dt, dtype=D64)
    disc = OutsideCircles([[0.8, -0.06]], 0.2, indices=(0, 1))
    tube = Tube([[-1.0, 0.0], [3.0, 0.0]], 0.1, indices=(0, 1))
    path = lambda k: np.array([0.5 * dt * k, 0.0])  # noqa: E731
    base = QuadraticCost(state_weight=1.0, action_weight=1e-3, reference=np.stack([path(k) for k in range(1, H + 1)]))
    cost = SoftSetPenalty(base, tube, weight=weight)
    sampler = SBMPC(
        model,
        cost,
        horizon=H,
        samples=256,
        lambda_=0.01,
        noise_sigma=0.5,
        action_low=-1.0,
        action_high=1.0,
        generator=torch.Generator().manual_seed(0),
        dtype=D64,
    )
    cbf = AdaptiveCBF(disc, gamma=0.3, eps=np.zeros(H), adaptive=False, fallback="nominal")
    controller = GenericController(model, sampler, cbf)
    controller.reset(0)
    x, xs = np.zeros(2), [np.zeros(2)]
    for k in range(steps):
        cost.set_step(k)
        cost.set_reference(np.stack([path(k + j) for j in range(1, H + 1)]))
        u, _ = controller.step(x)
        x = x + dt * np.asarray(u)
        xs.append(x.copy())
    xs = np.array(xs)
    t = torch.as_tensor(xs)
    return xs, disc.h(t).numpy(), tube.h(t).numpy()


def test_the_hard_set_holds_and_the_soft_set_gives_way_only_near_the_obstacle():
    xs, hard, soft = _run(weight=10.0)
    assert hard.min() >= 0.0, hard.min()  # never in the disc
    assert soft.min() < 0.0  # the detour leaves the tube: the disc reaches further out than the tube
    near = np.abs(xs[:, 0] - 0.8) < 0.35  # within the disc's radius plus the tube's width and a margin
    assert (soft[~near] >= 0.0).all(), soft[~near].min()  # elsewhere it keeps the tube
    assert xs[-1, 0] > 1.5 and soft[-1] >= 0.0  # it got round and back into the tube


def test_a_penalty_heavier_than_falling_behind_stalls_the_robot_before_the_obstacle():
    """The weight trades the tube against tracking: at 100 the slack of the detour costs more than falling
    behind the reference over the horizon, and the robot waits in front of the disc (still never in it)."""
    xs, hard, _soft = _run(weight=100.0)
    assert hard.min() >= 0.0
    assert xs[-1, 0] < 1.0, xs[-1]
