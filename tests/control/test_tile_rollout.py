"""TileRollout: the fused Warp tile kernel predicts what NeuralODE.rollout predicts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from control.dynamics import DynamicsModel
from control.node import NeuralODE
from control.tile_rollout import TileRollout

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, M = 10, 4


def _model(hidden=(128, 128, 128), substeps=1, seed=0, device="cpu") -> NeuralODE:
    torch.manual_seed(seed)
    model = NeuralODE(N, M, dt=1.0 / 32.0, hidden=hidden, substeps=substeps).eval()
    g = torch.Generator().manual_seed(seed + 1)
    model.set_normalization(
        x_mean=torch.randn(N, generator=g),
        x_std=torch.rand(N, generator=g) + 0.5,
        u_mean=torch.randn(M, generator=g),
        u_std=torch.rand(M, generator=g) + 0.5,
        dxdt_mean=torch.randn(N, generator=g),
        dxdt_std=torch.rand(N, generator=g) + 0.5,
    )
    return model.to(device)


def _inputs(K, H, seed=2, device="cpu"):
    g = torch.Generator().manual_seed(seed)
    x0 = torch.randn(K, N, generator=g)
    U = torch.randn(K, H, M, generator=g).clamp(-1.0, 1.0)
    offset = 1e-2 * torch.randn(K, N, generator=g)
    return x0.to(device), U.to(device), offset.to(device)


def _tolerance(X: torch.Tensor) -> float:
    # Both are float32 RK4 on the same folded layers; only the order of each product's sum differs, so the
    # results differ by rounding: a few float32 ulps of the state's scale per step, over H steps.
    return 64 * float(torch.finfo(torch.float32).eps) * float(X.abs().max()) * X.shape[1]


@pytest.mark.parametrize(
    ("hidden", "substeps", "K", "H", "rows"),
    [((128, 128, 128), 1, 24, 6, 8), ((64,), 2, 13, 4, 8), ((32, 32), 1, 9, 3, 4)],
)
def test_matches_the_models_rollout_with_and_without_offset(hidden, substeps, K, H, rows):
    model = _model(hidden, substeps)
    fused = TileRollout(model, samples_per_block=rows)
    assert isinstance(fused, DynamicsModel)
    x0, U, offset = _inputs(K, H)
    with torch.inference_mode():
        for d in (None, offset):
            expected = model.rollout(x0, U, d)
            X = fused.rollout(x0, U, d)
            assert X.shape == (K, H, N) and X.dtype == torch.float32
            assert bool(torch.isfinite(X).all())
            np.testing.assert_allclose(X.numpy(), expected.numpy(), rtol=0, atol=_tolerance(expected))
            assert not torch.equal(X[:, -1], x0), "the rollout moved the state"


def test_two_calls_are_identical_and_padding_rows_do_not_leak():
    model = _model((32, 32))
    fused = TileRollout(model, samples_per_block=4)
    x0, U, _ = _inputs(10, 3)  # 10 candidates in 3 blocks of 4: two padding rows
    with torch.inference_mode():
        a = fused.rollout(x0, U)
        b = fused.rollout(x0, U)
        first = fused.rollout(x0[:3], U[:3])  # one block, one padding row
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    torch.testing.assert_close(first, a[:3], rtol=0, atol=0)  # a candidate's prediction is its own


def test_sees_weights_changed_in_place_and_loaded():
    model = _model((32, 32))
    fused = TileRollout(model, samples_per_block=4)
    x0, U, _ = _inputs(8, 3)
    with torch.inference_mode():
        before = fused.rollout(x0, U)
    with torch.no_grad():
        model.mlp[0].weight.mul_(1.5)  # in-place, as an optimiser step does
    with torch.inference_mode():
        after = fused.rollout(x0, U)
        expected = model.rollout(x0, U)
    assert float((after - before).abs().max()) > 1e-3
    np.testing.assert_allclose(after.numpy(), expected.numpy(), rtol=0, atol=_tolerance(expected))
    model.load_state_dict(_model((32, 32), seed=5).state_dict())
    model.set_normalization(
        x_mean=torch.zeros(N),
        x_std=torch.ones(N),
        u_mean=torch.zeros(M),
        u_std=torch.ones(M),
        dxdt_mean=torch.zeros(N),
        dxdt_std=torch.full((N,), 2.0),
    )
    with torch.inference_mode():
        np.testing.assert_allclose(
            fused.rollout(x0, U).numpy(), model.rollout(x0, U).numpy(), rtol=0, atol=_tolerance(expected)
        )


def test_gradients_go_through_the_models_own_rollout():
    model = _model((32, 32))
    fused = TileRollout(model, samples_per_block=4)
    x0, U, _ = _inputs(4, 3)
    U = U.clone().requires_grad_(True)
    X = fused.rollout(x0, U)
    X.sum().backward()
    assert U.grad is not None and float(U.grad.abs().sum()) > 0
    torch.testing.assert_close(X.detach(), model.rollout(x0, U.detach()).detach(), rtol=0, atol=0)


def test_refuses_models_and_settings_it_does_not_cover():
    with pytest.raises(ValueError, match="built-in rk4"):
        TileRollout(NeuralODE(N, M, dt=0.1, solver="euler"))
    with pytest.raises(ValueError, match="one width"):
        TileRollout(NeuralODE(N, M, dt=0.1, hidden=(64, 32)))
    with pytest.raises(ValueError, match="float32"):
        TileRollout(NeuralODE(N, M, dt=0.1, hidden=(16,)).double())
    with pytest.raises(ValueError, match="multiple of 32"):
        TileRollout(_model((16,)), block_dim=48)
    with pytest.raises(ValueError, match="samples_per_block"):
        TileRollout(_model((16,)), samples_per_block=0)
    fused = TileRollout(_model((16,)))
    x0, U, offset = _inputs(4, 2)
    with torch.inference_mode():
        with pytest.raises(ValueError, match=r"U must have shape \(K, H, 4\)"):
            fused.rollout(x0, U[:, 0])
        with pytest.raises(ValueError, match="same batch size"):
            fused.rollout(x0[:3], U)
        with pytest.raises(ValueError, match="offset"):
            fused.rollout(x0, U, offset[:2])
        assert fused.rollout(x0, U[:, :0]).shape == (4, 0, N)
        # 38 rows of the 3 x 128 model need 263680 bytes: more than Warp's CPU tile arena (refused before
        # the kernel runs, which would otherwise abort the process)
        with pytest.raises(ValueError, match=r"samples_per_block = 38 .* 263680 bytes .* 262144"):
            TileRollout(_model(), samples_per_block=38).rollout(x0, U)


@pytest.mark.gpu
def test_cuda_tile_rollout_matches_torch_on_the_card_at_the_benchmark_size():
    model = _model(device="cuda")
    fused = TileRollout(model)
    x0, U, offset = _inputs(1024, 20, device="cuda")
    with torch.inference_mode():
        for d in (None, offset):
            expected = model.rollout(x0, U, d)
            X = fused.rollout(x0, U, d)
            torch.cuda.synchronize()
            np.testing.assert_allclose(X.cpu().numpy(), expected.cpu().numpy(), rtol=0, atol=_tolerance(expected))
        again = fused.rollout(x0, U)
        torch.testing.assert_close(again, fused.rollout(x0, U), rtol=0, atol=0)
