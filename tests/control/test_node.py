"""Neural ODE: integrator order against a closed form, gradients, batching, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.linalg import expm

import softsim
from control.dynamics import DynamicsModel
from control.node import NeuralODE

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Damped oscillator x'' = -4 x - 0.4 x' + u: eigenvalues -0.2 +- 1.99i, |A|_2 ~ 4.
A = np.array([[0.0, 1.0], [-4.0, -0.4]])
B = np.array([[0.0], [1.0]])


class LinearODE(NeuralODE):
    """dx/dt = A x + B u through NeuralODE's own integrators."""

    def __init__(self, dt, **kw):
        super().__init__(2, 1, dt=dt, hidden=(1,), **kw)
        self.double()
        self.register_buffer("A", torch.tensor(A))
        self.register_buffer("B", torch.tensor(B))

    def vector_field(self, x, u):
        return x @ self.A.T + u @ self.B.T


def exact_rollout(x0: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
    """Zero-order-hold solution: exp of the augmented matrix [[A, B], [0, 0]] dt maps (x, u) -> (x+, u)."""
    M = expm(np.block([[A, B], [np.zeros((1, 3))]]) * dt)
    Phi, Gam = M[:2, :2], M[:2, 2:]
    x, out = x0, []
    for k in range(U.shape[1]):
        x = x @ Phi.T + U[:, k] @ Gam.T
        out.append(x)
    return np.stack(out, axis=1)


def _global_error(dt: float, T: float = 4.0, **kw) -> float:
    H = round(T / dt)
    x0 = np.array([[1.0, 0.0], [-0.5, 2.0]])
    t = (np.arange(H) + 0.5) * dt
    U = np.stack([np.sin(1.3 * t), np.cos(0.7 * t)])[:, :, None]  # one input sequence per start state
    model = LinearODE(dt, **kw)
    with torch.no_grad():
        X = model.rollout(torch.tensor(x0), torch.tensor(U)).numpy()
    return float(np.abs(X - exact_rollout(x0, U, dt)).max())


def test_rk4_is_fourth_order_against_the_matrix_exponential():
    errors = [_global_error(dt) for dt in (0.2, 0.1, 0.05)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # order 4 halves the step and divides the error by 2^4 = 16 (the leading term dominates here)
    np.testing.assert_allclose(ratios, 16.0, rtol=0.25)
    # and the error is within the textbook bound: local error <= (|A| h)^5 / 5! e^{|A| h} |x|, amplified
    # over T by at most e^{|A| T}, times T / h steps
    a, T, x_max = np.linalg.norm(A, 2), 4.0, 2.5
    for dt, err in zip((0.2, 0.1, 0.05), errors, strict=True):
        bound = (T / dt) * (a * dt) ** 5 / 120 * np.exp(a * dt) * np.exp(a * T) * x_max
        assert err <= bound


def test_substeps_refine_the_step_at_the_same_order():
    np.testing.assert_allclose(_global_error(0.2, substeps=2), _global_error(0.1), rtol=0.05)
    assert _global_error(0.2, substeps=4) < _global_error(0.2) / 200


def test_torchdiffeq_solvers_by_name():
    euler = [_global_error(dt, solver="euler") for dt in (0.02, 0.01)]
    np.testing.assert_allclose(euler[0] / euler[1], 2.0, rtol=0.1)  # first order
    assert _global_error(0.2, solver="dopri5", rtol=1e-9, atol=1e-11) < 1e-7  # adaptive, tight tolerance
    with pytest.raises(ValueError, match="solver must be 'rk4' or a torchdiffeq method"):
        NeuralODE(2, 1, dt=0.1, solver="leapfrog")


@pytest.mark.parametrize("solver", ["rk4", "midpoint"])
def test_rollout_gradcheck_in_float64(solver):
    torch.manual_seed(0)
    model = NeuralODE(3, 2, dt=0.1, hidden=(8, 8), solver=solver).double()
    model.set_normalization(
        x_mean=[0.1, -0.2, 0.0],
        x_std=[1.0, 2.0, 0.5],
        u_mean=[0.0, 0.3],
        u_std=[1.0, 0.5],
        dxdt_mean=[0.0, 0.1, 0.0],
        dxdt_std=[0.5, 1.0, 2.0],
    )
    x0 = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    U = torch.randn(2, 4, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(model.rollout, (x0, U), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gradients_stay_finite_over_a_long_rollout():
    torch.manual_seed(1)
    model = NeuralODE(4, 2, dt=0.05, hidden=(32, 32))
    X = model.rollout(torch.randn(8, 4), torch.rand(8, 100, 2) * 2 - 1)
    X.square().mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def _random_normalization(model: NeuralODE) -> None:
    """Random, non-trivial normalisation statistics (draws in the order the tests always drew them)."""
    n, m = model.state_dim, model.action_dim
    model.set_normalization(
        x_mean=torch.randn(n),
        x_std=torch.rand(n) + 0.2,
        u_mean=torch.randn(m),
        u_std=torch.rand(m) + 0.2,
        dxdt_mean=torch.randn(n),
        dxdt_std=torch.rand(n) + 0.2,
    )


@pytest.mark.parametrize(("hidden", "substeps"), [((128, 128, 128), 1), ((32,), 3)])
def test_inference_rollout_with_folded_normalisation_equals_the_differentiable_one(hidden, substeps):
    """Without autograd the rollout folds the normalisation into the layers: the same map, float rounding aside."""
    torch.manual_seed(4)
    model = NeuralODE(10, 4, dt=0.02, hidden=hidden, substeps=substeps)
    _random_normalization(model)
    x0, U = torch.randn(64, 10), torch.randn(64, 20, 4)
    reference = model.rollout(x0, U)  # autograd on: the plain RK4 steps
    assert reference.requires_grad
    with torch.inference_mode():
        folded = model.rollout(x0, U)
    torch.testing.assert_close(folded, reference.detach(), rtol=1e-5, atol=1e-5)
    assert not torch.equal(folded, torch.zeros_like(folded))


def test_an_invariant_component_is_not_read_on_either_path_and_survives_a_checkpoint(tmp_path):
    """``invariant=(0, 1)``: the vector field is the same wherever those components are, the folded and the
    differentiable rollouts agree, the other components still matter, and a checkpoint keeps the setting
    (a checkpoint without the key has none)."""
    torch.manual_seed(5)
    model = NeuralODE(6, 3, dt=0.1, hidden=(32, 32), invariant=(1, 0))
    _random_normalization(model)
    assert model.invariant == (0, 1)
    x, u = torch.randn(16, 6), torch.randn(16, 3)
    moved = x.clone()
    moved[:, :2] += torch.randn(16, 2) * 10.0
    turned = x.clone()
    turned[:, 2] += 1.0
    with torch.no_grad():
        torch.testing.assert_close(model.vector_field(moved, u), model.vector_field(x, u), rtol=0, atol=0)
        assert not torch.allclose(model.vector_field(turned, u), model.vector_field(x, u))
    U = torch.randn(16, 10, 3)
    reference = model.rollout(moved, U)
    with torch.inference_mode():
        folded = model.rollout(moved, U)
        shifted = model.rollout(x, U)
    torch.testing.assert_close(folded, reference.detach(), rtol=1e-5, atol=1e-5)
    # moving the start moves the whole prediction by the same amount, nothing else changes
    torch.testing.assert_close(folded[..., 2:], shifted[..., 2:], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(folded[..., :2] - shifted[..., :2], (moved - x)[:, None, :2].expand(-1, 10, -1))
    path = tmp_path / "m.pt"
    model.save(path, robot="toy", state_names=[f"s{i}" for i in range(6)], action_names=["a", "b", "c"])
    assert NeuralODE.load(path).invariant == (0, 1)
    plain = NeuralODE(6, 3, dt=0.1, hidden=(32, 32))
    assert "invariant" not in plain.config() and plain.invariant == ()
    with pytest.raises(ValueError, match="invariant"):
        NeuralODE(6, 3, dt=0.1, invariant=(6,))


def test_rollout_offset_is_added_after_every_step_on_both_paths():
    """``rollout(x0, U, offset=d)`` is ``x_(k+1) = step(x_k, u_k) + d``, with and without autograd."""
    torch.manual_seed(5)
    model = NeuralODE(6, 3, dt=0.02, hidden=(32, 32))
    x0, U, d = torch.randn(16, 6), torch.randn(16, 7, 3), 0.1 * torch.randn(16, 6)
    x, expected = x0, []
    for k in range(U.shape[1]):
        x = model.step(x, U[:, k]) + d
        expected.append(x)
    expected = torch.stack(expected, dim=1).detach()
    torch.testing.assert_close(model.rollout(x0, U, offset=d).detach(), expected, rtol=1e-6, atol=1e-6)
    with torch.inference_mode():
        folded = model.rollout(x0, U, offset=d)
        plain = model.rollout(x0, U)
    torch.testing.assert_close(folded, expected, rtol=1e-5, atol=1e-5)
    # the offset accumulates over the horizon: the last step is off by about H d from the plain rollout
    assert (folded[:, -1] - plain[:, -1]).abs().max() > 0.1 * U.shape[1] * d.abs().max() * 0.1
    with pytest.raises(ValueError, match="offset"):
        model.rollout(x0, U, offset=d[:3])


def test_batched_rollout_k1024_h20_in_one_call():
    torch.manual_seed(2)
    model = NeuralODE(4, 2, dt=0.05)
    assert isinstance(model, DynamicsModel)
    x0, U = torch.randn(1024, 4), torch.rand(1024, 20, 2) * 2 - 1
    with torch.no_grad():
        X = model.rollout(x0, U)
        assert X.shape == (1024, 20, 4) and X.dtype == torch.float32 and torch.isfinite(X).all()
        # each row is its own trajectory: a sub-batch, and stepping by hand, give the same states
        torch.testing.assert_close(model.rollout(x0[5:9], U[5:9]), X[5:9], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(model.step(X[:, 9], U[:, 10]), X[:, 10], rtol=1e-5, atol=1e-6)
        # numpy inputs follow the module's device and dtype
        Xn = model.rollout(x0.numpy().astype(np.float64), U.numpy())
    torch.testing.assert_close(Xn, X)


def test_inputs_and_settings_are_checked():
    model = NeuralODE(4, 2, dt=0.05, hidden=(8,))
    with pytest.raises(ValueError, match=r"x0 must have shape \(K, 4\)"):
        model.rollout(torch.zeros(3, 5), torch.zeros(3, 2, 2))
    with pytest.raises(ValueError, match=r"U must have shape \(K, H, 2\)"):
        model.rollout(torch.zeros(3, 4), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="same batch size"):
        model.rollout(torch.zeros(3, 4), torch.zeros(2, 5, 2))
    with pytest.raises(ValueError, match="dt"):
        NeuralODE(4, 2, dt=0.0)
    with pytest.raises(ValueError, match="state_dim"):
        NeuralODE(0, 2, dt=0.1)
    with pytest.raises(ValueError, match="x_std must be finite and > 0"):
        model.set_normalization(
            x_mean=[0] * 4, x_std=[1, 1, 0, 1], u_mean=[0, 0], u_std=[1, 1], dxdt_mean=[0] * 4, dxdt_std=[1] * 4
        )


def _saved(tmp_path):
    torch.manual_seed(3)
    model = NeuralODE(4, 2, dt=0.05, hidden=(16, 16), substeps=2)
    model.set_normalization(
        x_mean=[1, 2, 3, 4],
        x_std=[1, 2, 3, 4],
        u_mean=[0.5, -0.5],
        u_std=[2, 2],
        dxdt_mean=[0, 0, 1, 1],
        dxdt_std=[3, 3, 3, 3],
    )
    path = tmp_path / "m.pt"
    model.save(
        path,
        robot="toy",
        state_names=("x", "y", "vx", "vy"),
        action_names=("fx", "fy"),
        extra={"conformal": {"eps": np.array([0.1, 0.2])}, "note": "round trip"},
    )
    return model, path


def test_save_load_round_trip(tmp_path):
    model, path = _saved(tmp_path)
    loaded = NeuralODE.load(path, robot="toy", state_dim=4, action_dim=2)
    assert loaded.config() == model.config()
    assert loaded.robot == "toy" and loaded.state_names == ("x", "y", "vx", "vy")
    assert loaded.action_names == ("fx", "fy")
    assert loaded.extra == {"conformal": {"eps": [0.1, 0.2]}, "note": "round trip"}
    for name, buf in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], buf, rtol=0, atol=0)
    x0, U = torch.randn(5, 4), torch.rand(5, 7, 2)
    with torch.no_grad():
        torch.testing.assert_close(loaded.rollout(x0, U), model.rollout(x0, U), rtol=0, atol=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"robot": "fish"}, "model of robot 'toy', not 'fish'"),
        ({"state_dim": 6}, "state_dim 4, expected 6"),
        ({"action_dim": 1}, "action_dim 2, expected 1"),
    ],
)
def test_load_refuses_another_robot_or_dimensions(tmp_path, kwargs, match):
    _, path = _saved(tmp_path)
    with pytest.raises(ValueError, match=match):
        NeuralODE.load(path, **kwargs)


def test_load_refuses_another_software_release(tmp_path, monkeypatch):
    _, path = _saved(tmp_path)
    major, minor, *_ = softsim.__version__.split(".")
    monkeypatch.setattr(softsim, "__version__", f"{major}.{int(minor) + 1}.0")
    with pytest.raises(ValueError, match=f"written by softsim {major}.{minor}"):
        NeuralODE.load(path)
    monkeypatch.setattr(softsim, "__version__", f"{major}.{minor}.99")  # a patch release reads it
    assert NeuralODE.load(path).robot == "toy"


def test_load_refuses_files_that_are_not_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError):
        NeuralODE.load(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        NeuralODE.load(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a softsim Neural ODE checkpoint"):
        NeuralODE.load(tmp_path / "other.pt")


@pytest.mark.gpu
def test_rollout_on_cuda_matches_cpu(tmp_path):
    model, path = _saved(tmp_path)
    x0, U = torch.randn(256, 4), torch.rand(256, 20, 2)
    with torch.no_grad():
        ref = model.rollout(x0, U)
        gpu = NeuralODE.load(path, map_location="cuda")
        X = gpu.rollout(x0.cuda(), U.cuda())
    assert X.device.type == "cuda"
    torch.testing.assert_close(X.cpu(), ref, rtol=1e-4, atol=1e-5)
