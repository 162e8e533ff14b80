"""control.shared_rollout: many controllers' candidates through one model call give each what its own
rollout would; the action map and the per-view offsets."""

from __future__ import annotations

import numpy as np
import torch

from control.baselines import LinearModel
from control.controller import GenericController
from control.costs import QuadraticCost
from control.sbmpc import SBMPC
from control.shared_rollout import DrawnSampler, SharedRollout


def _linear_controller(model, seed):
    H = 4
    cost = QuadraticCost(state_weight=[1.0, 1.0], action_weight=0.01, reference=[1.0, -1.0])
    sampler = SBMPC(
        model,
        cost,
        horizon=H,
        samples=16,
        lambda_=0.1,
        noise_sigma=0.3,
        action_low=-1.0,
        action_high=1.0,
        generator=torch.Generator().manual_seed(seed),
    )
    return sampler


def test_shared_rollout_gives_each_controller_what_its_own_rollout_would():
    """Two controllers stepped through one batched call take the same actions as when each rolls out alone."""
    model = LinearModel.single_integrator(2, dt=0.1)
    alone = [GenericController(model, _linear_controller(model, s)) for s in (1, 2)]
    shared = SharedRollout(model)
    views = [shared.view(), shared.view()]
    together = [
        GenericController(v, DrawnSampler(_linear_controller(v, s))) for v, s in zip(views, (1, 2), strict=True)
    ]
    for c in alone + together:
        c.reset(None)
    xs = [np.zeros(2), np.array([0.5, 0.2])]
    ys = [x.copy() for x in xs]
    for _ in range(10):
        states = [torch.as_tensor(y, dtype=torch.float32) for y in ys]
        inputs = [c.sampler.draw().actions for c in together]
        shared.run(views, states, inputs)
        for i in range(2):
            u_alone, _ = alone[i].step(xs[i])
            u_shared, _ = together[i].step(states[i])
            np.testing.assert_allclose(u_shared, u_alone, rtol=0, atol=1e-7)
            xs[i] = model.A @ xs[i] + model.B @ u_alone
            ys[i] = model.A @ ys[i] + model.B @ u_shared
    assert shared.misses == 0
    views[0].rollout(torch.zeros(16, 2), torch.zeros(16, 4, 2))  # nothing prepared: rolled out on its own
    assert shared.misses == 1


def test_shared_rollout_maps_bending_commands_and_adds_offsets():
    """With an action map the model sees u = D v + c; with offsets every step adds d (x_(k+1) = f + d)."""
    model = LinearModel(np.eye(2), 0.1 * np.eye(2), dt=0.1)
    D = np.array([[1.0, 0.0], [0.0, -1.0]])
    shared = SharedRollout(model, action_map=D, action_offset=[0.5, 0.0])
    view = shared.view()
    assert view.action_dim == 2
    V = torch.ones(3, 4, 2)
    x0 = torch.zeros(2)
    shared.run([view], [x0], [V], [torch.tensor([0.01, 0.0], dtype=torch.float64)])
    X = view.rollout(x0.expand(3, -1), V)
    k = torch.arange(1, 5, dtype=torch.float32)
    np.testing.assert_allclose(X[0, :, 0].numpy(), (0.1 * 1.5 + 0.01) * k.numpy(), rtol=1e-6)
    np.testing.assert_allclose(X[0, :, 1].numpy(), -0.1 * k.numpy(), rtol=1e-6)
