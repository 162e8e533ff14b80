"""wp.Tape gradient of the tip position with respect to the tendon commands, against central differences."""

import numpy as np
import warp as wp

from softsim.arm.config import RodArmConfig
from softsim.arm.model import Model
from softsim.arm.solver import Solver

STEPS = 50
DIRECTION = np.array([0.6, 0.3, -0.74])


@wp.kernel
def tip_projection(x: wp.array2d(dtype=wp.vec3d), direction: wp.vec3d, loss: wp.array(dtype=wp.float64)):
    loss[0] = wp.dot(x[0, x.shape[1] - 1], direction)


def config():
    # Steppers in their linear (unsaturated) regime, so the command -> angle map is differentiable; the
    # rate and acceleration limits are piecewise linear and would give zero gradient while saturated.
    return RodArmConfig(capstan_accel_limit=1e6, capstan_rate_limit=1e3, capstan_gain=200.0)


def forward(commands, *, differentiable):
    model = Model.from_config(config())
    control = model.control(requires_grad=differentiable)
    control.capstan_angle_command.assign(np.asarray(commands, np.float32)[None])
    solver = Solver(model, differentiable=differentiable)
    states = [model.state(requires_grad=differentiable) for _ in range(STEPS + 1)]
    loss = wp.zeros(1, dtype=wp.float64, requires_grad=differentiable)
    tape = wp.Tape()
    with tape:
        for k in range(STEPS):
            solver.step(model, states[k], states[k + 1], control, model.config.default_dt)
        wp.launch(tip_projection, dim=1, inputs=[states[-1].node_position, wp.vec3d(*DIRECTION)], outputs=[loss])
    return tape, loss, control


def test_tape_gradient_matches_central_differences():
    commands = np.array([0.30, 0.10, -0.20, 0.05])
    tape, loss, control = forward(commands, differentiable=True)
    tape.backward(loss)
    gradient = control.capstan_angle_command.grad.numpy()[0].astype(np.float64)
    h = 0.02
    numeric = np.empty(4)
    for k in range(4):
        step = np.zeros(4)
        step[k] = h
        plus = forward(commands + step, differentiable=False)[1].numpy()[0]
        minus = forward(commands - step, differentiable=False)[1].numpy()[0]
        numeric[k] = (plus - minus) / (2 * h)
    assert np.abs(numeric).max() > 1e-6  # the tip does respond within 50 steps
    np.testing.assert_allclose(gradient, numeric, rtol=1e-2, atol=1e-2 * np.abs(numeric).max())
