"""The Warp oracle: its predictions are the plant stepped with the same inputs; input checks; closed loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from control.controller import GenericController
from control.costs import QuadraticCost
from control.dynamics import DynamicsModel
from control.oracle import ArmOracle
from control.sbmpc import SBMPC
from softsim.arm.datagen import CONTROL_DT, arm_state
from softsim.arm.observe import observe
from softsim.arm.plant import ArmPlant

# Two worlds with different stiffness and slack, so that a clone of the wrong world's parameters shows.
PARAMETERS = {
    "youngs_modulus": np.array([5.0e5, 6.3e5]),
    "damping_constant": np.array([2.0, 3.1]),
    "tendon_slack": np.array([[0.0, 0.0, 0.0, 0.0], [1.0e-3, 2.0e-3, 0.0, 0.5e-3]]),
}
WARM_UP = np.random.default_rng(0).uniform(-0.6, 0.6, size=(6, 2, 4))  # commands before the prediction [rad]


def _plant():
    plant = ArmPlant(world_count=2, control_dt=CONTROL_DT, parameters=PARAMETERS)
    plant.reset(seed=0)
    for u in WARM_UP:
        plant.step(u)
    return plant


def _stepped(world: int, U: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Lab states (H, 10) of ``world`` of a fresh plant stepped with ``U`` (H, 4) after the warm-up."""
    plant = _plant()
    obs = [observe(plant.model, plant.state)[world]]
    for k in range(U.shape[0]):
        u = np.empty((2, 4))
        u[world], u[1 - world] = U[k], other[k]
        plant.step(u)
        obs.append(observe(plant.model, plant.state)[world])
    return arm_state(np.array(obs), CONTROL_DT)


@pytest.mark.parametrize("world", [0, 1])
def test_predictions_equal_the_plant_stepped_with_the_same_inputs(world):
    """Each candidate's prediction is what the plant gives for that input sequence: same kernel, same
    parameters, same substeps, so the states agree to float64 rounding (the test allows 1e-12 m)."""
    rng = np.random.default_rng(1)
    K, H = 3, 5
    U = rng.uniform(-0.8, 0.8, size=(K, H, 4))
    plant = _plant()
    before = plant.state.numpy()
    oracle = ArmOracle(plant, world=world, samples=K)
    X = oracle.rollout(torch.zeros(K, 10, dtype=torch.float64), torch.as_tensor(U)).numpy()
    assert X.shape == (K, H, 10) and X.dtype == np.float64
    for j in range(K):
        np.testing.assert_allclose(X[j], _stepped(world, U[j], U[(j + 1) % K]), rtol=0, atol=1e-12)
    # The plant itself is untouched, and a second call repeats the first.
    for name, value in plant.state.numpy().items():
        np.testing.assert_array_equal(value, before[name], err_msg=name)
    again = oracle.rollout(torch.zeros(K, 10, dtype=torch.float64), torch.as_tensor(U)).numpy()
    np.testing.assert_array_equal(again, X)
    # Candidates with different inputs differ (the worlds are independent, not copies of candidate 0).
    assert np.abs(X[0, -1, :3] - X[1, -1, :3]).max() > 1e-4


def test_output_follows_the_input_dtype_and_implements_the_protocol():
    plant = _plant()
    oracle = ArmOracle(plant, world=0, samples=2)
    assert isinstance(oracle, DynamicsModel)
    assert (oracle.state_dim, oracle.action_dim, oracle.dt) == (10, 4, CONTROL_DT)
    X = oracle.rollout(torch.zeros(2, 10), torch.zeros(2, 3, 4))
    assert X.dtype == torch.float32 and X.shape == (2, 3, 10)
    # Zero commands from rest-after-warm-up: the capstans head back to 0, and the velocity column is the
    # backward difference of the position column.
    np.testing.assert_allclose(
        X[:, 1:, 3:6].numpy(), (np.diff(X[:, :, :3].double().numpy(), axis=1) / CONTROL_DT), rtol=1e-5, atol=1e-5
    )


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [({"world": 2}, "world = 2"), ({"world": -1}, "world = -1"), ({"samples": 0}, "samples = 0")],
)
def test_bad_construction_is_refused(kwargs, fragment):
    args = {"world": 0, "samples": 2} | kwargs
    with pytest.raises(ValueError, match=fragment):
        ArmOracle(_plant(), **args)


def test_bad_inputs_are_refused_with_the_range():
    oracle = ArmOracle(_plant(), world=0, samples=2)
    x0 = torch.zeros(2, 10)
    with pytest.raises(ValueError, match=r"U must have shape \(2, H, 4\)"):
        oracle.rollout(x0, torch.zeros(3, 2, 4))
    with pytest.raises(ValueError, match=r"x0 must have shape \(2, 10\)"):
        oracle.rollout(torch.zeros(2, 9), torch.zeros(2, 2, 4))
    too_far = torch.zeros(2, 2, 4)
    too_far[1, 1, 2] = 7.0
    with pytest.raises(ValueError, match=r"U\[1, 1, 2\] = 7.0 rad is outside the allowed range"):
        oracle.rollout(x0, too_far)
    nan = torch.zeros(2, 2, 4)
    nan[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"U\[0, 0, 0\]"):
        oracle.rollout(x0, nan)


def test_in_the_loop_the_one_step_prediction_error_is_rounding_only():
    """With a noise-free camera the oracle is the plant: every observed state equals the chosen candidate's
    prediction up to the float32 the controller works in (|x| ~ 0.3 m: 1e-6 allows ~30 ulps)."""
    plant = ArmPlant(world_count=1, control_dt=CONTROL_DT)
    obs = [plant.reset(seed=0)[0]]
    K, H = 6, 3
    oracle = ArmOracle(plant, world=0, samples=K)
    goal = np.zeros(10)
    goal[:3] = obs[0][:3] + [0.02, 0.0, 0.0]
    cost = QuadraticCost(state_weight=[1e4, 1e4, 1e4, 0, 0, 0, 0, 0, 0, 0], action_weight=0.0, reference=goal)
    sampler = SBMPC(
        oracle,
        cost,
        horizon=H,
        samples=K,
        lambda_=0.01,
        noise_sigma=0.3,
        action_low=-1.0,
        action_high=1.0,
        generator=torch.Generator().manual_seed(0),
    )
    controller = GenericController(oracle, sampler)
    controller.reset(0)
    obs.append(plant.step(np.zeros((1, 4)))[0])  # the velocity needs two frames
    errors = []
    for _ in range(8):
        state = arm_state(np.array(obs[-2:]), CONTROL_DT)[0]
        u, record = controller.step(state)
        errors.append(record.prediction_error)
        obs.append(plant.step(u[None])[0])
    assert np.isnan(errors[0])
    assert max(errors[1:]) < 1e-6
    assert obs[-1][0] > obs[0][0] + 1e-3  # it moved toward the goal at +20 mm in x
