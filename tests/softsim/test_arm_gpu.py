"""The arm on CUDA: same physics as on CPU, batching, CUDA-graph replay, gradients (run with pytest -m gpu)."""

import numpy as np
import pytest
import warp as wp

from softsim.arm.config import RodArmConfig
from softsim.arm.diagnostics import relax
from softsim.arm.model import Model
from softsim.arm.solver import Solver

pytestmark = pytest.mark.gpu
CONFIG = RodArmConfig()
DT = CONFIG.default_dt
COMMANDS = np.array([[1.0, 0.2, -1.0, 0.0], [0.0, 0.8, 0.0, -0.8], [0.4, 0.4, -0.4, -0.4]])


@pytest.fixture(scope="module")
def cuda():
    if not wp.is_cuda_available():
        pytest.skip("no CUDA device")
    return "cuda:0"


def run(device, *, mode=None, seconds=0.1, world_count=3, commands=COMMANDS, **overrides):
    model = Model.from_config(CONFIG, world_count=world_count, device=device, **overrides)
    control = model.control()
    model.set_commands(control, commands)
    return relax(model, Solver(model, mode=mode), model.state(), control, DT, seconds=seconds).numpy()


# Fields whose CPU and CUDA values differ by more than float32 rounding of themselves: the tendon path
# length (about 0.3 m in float32, so a 3e-8 m quantum, 6e-4 N of tension at k_t = 2e4 N/m) rounds
# differently under the two compilers (CUDA contracts multiply-adds), and the difference excites the
# stiff axial modes, whose velocities are small but fast. Positions and frames agree to 1e-7.
ROUNDING_SENSITIVE = {"node_velocity", "element_angular_velocity", "tendon_tension"}


def test_cuda_matches_cpu(cuda):
    gpu, cpu = run(cuda), run("cpu")
    for name in cpu:
        if name in ROUNDING_SENSITIVE:
            scale = np.abs(cpu[name]).max()
            worst = np.abs(gpu[name] - cpu[name]).max()
            assert worst <= 0.05 * scale, f"{name}: CPU and CUDA differ by {worst:.3g}, {worst / scale:.2%} of its max"
        else:
            np.testing.assert_allclose(gpu[name], cpu[name], rtol=1e-4, atol=1e-7, err_msg=name)


def test_cuda_fused_and_staged_agree(cuda):
    a, b = run(cuda, mode="fused"), run(cuda, mode="staged")
    for name in a:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-5, atol=1e-8, err_msg=name)


def test_cuda_world_of_a_batch_equals_single_world(cuda):
    youngs = np.array([4.5e5, 5.8e5, 6.5e5])
    batch = run(cuda, youngs_modulus=youngs)
    single = run(cuda, world_count=1, commands=COMMANDS[1:2], youngs_modulus=youngs[1])
    for name in batch:
        np.testing.assert_array_equal(batch[name][1], single[name][0], err_msg=name)


def test_cuda_graph_replay_equals_plain_stepping(cuda):
    model = Model.from_config(CONFIG, world_count=64, device=cuda)
    control = model.control()
    model.set_commands(control, np.tile(COMMANDS[:1], (64, 1)))
    solver = Solver(model)
    a, b = model.state(), model.state()
    graph = solver.capture(a, b, control, DT, 20)
    for _ in range(3):
        graph()
        a.assign(b)
    reference = relax(model, Solver(model), model.state(), control, DT, seconds=60 * DT, chunk=20)
    np.testing.assert_array_equal(a.node_position.numpy(), reference.node_position.numpy())


def _gradient(device):
    config = RodArmConfig(capstan_accel_limit=1e6, capstan_rate_limit=1e3, capstan_gain=200.0)
    model = Model.from_config(config, device=device)
    control = model.control(requires_grad=True)
    control.capstan_angle_command.assign(np.array([[0.3, 0.1, -0.2, 0.05]], np.float32))
    solver = Solver(model, differentiable=True)
    states = [model.state(requires_grad=True) for _ in range(21)]
    tape = wp.Tape()
    with tape:
        for k in range(20):
            solver.step(model, states[k], states[k + 1], control, config.default_dt)
    seed = np.zeros((1, model.node_count, 3))
    seed[0, -1] = (0.6, 0.3, -0.74)
    tape.backward(grads={states[-1].node_position: wp.array(seed, dtype=wp.vec3d, device=device)})
    return control.capstan_angle_command.grad.numpy()[0]


def test_cuda_tape_gradient_matches_cpu(cuda):
    gpu, cpu = _gradient(cuda), _gradient("cpu")
    assert np.abs(cpu).max() > 0.0
    np.testing.assert_allclose(gpu, cpu, rtol=1e-3, atol=1e-3 * np.abs(cpu).max())
