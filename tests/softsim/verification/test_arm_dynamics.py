"""Dynamic validation of the rod: first bending frequency, energy conservation, damping (models.md 1.7)."""

import math

import numpy as np

from softsim.arm.analytic import first_mode_shape
from softsim.arm.config import RodArmConfig
from softsim.arm.diagnostics import energy, relax
from softsim.arm.model import Model
from softsim.arm.solver import Solver

SLACK = np.full((1, 4), -2.0 * math.pi)


def plucked(config, *, damping, amplitude=0.05):
    """Rod in its rest shape with the first-mode velocity profile along d1 (+x), tip speed ``amplitude``."""
    model = Model.from_config(config, damping_constant=damping)
    control = model.control()
    model.set_commands(control, SLACK)
    state = model.state()
    s = np.linspace(0.0, config.length, model.node_count)
    v = np.zeros((1, model.node_count, 3), np.float32)
    v[0, :, 0] = amplitude * first_mode_shape(s, config.length)
    state.node_velocity.assign(v)
    # Paid-out capstans start where they are commanded, so no stepper transient disturbs the mode.
    state.capstan_angle.assign(SLACK.astype(np.float32))
    return model, control, state


def tip_history(model, control, state, dt, seconds, every):
    solver = Solver(model)
    xs, states = [], []
    for _ in range(int(round(seconds / (every * dt)))):
        state = relax(model, solver, state, control, dt, seconds=every * dt, chunk=every)
        xs.append(float(state.node_position.numpy()[0, -1, 0]))
        states.append(state)
    return np.array(xs), states


def upward_crossings(t, x):
    i = np.flatnonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def test_first_bending_frequency_matches_euler_bernoulli():
    # f1 = (1.8751^2 / 2 pi) sqrt(EI / (rho A L^4)) = 3.41 Hz; the shearable rod with rotary inertia sits
    # 1-2 % below (L / radius of gyration ~ 25), so within 3 % (models.md 1.7.5). No gravity, no damping.
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    model, control, state = plucked(config, damping=0.0, amplitude=0.02)
    dt = config.default_dt
    x, _ = tip_history(model, control, state, dt, seconds=3.0, every=10)
    t = dt * 10 * np.arange(1, len(x) + 1)
    crossings = upward_crossings(t, x)
    frequency = (len(crossings) - 1) / (crossings[-1] - crossings[0])
    expected = config.first_bending_frequency
    assert abs(frequency / expected - 1.0) < 0.03, f"f1 = {frequency:.4f} Hz vs EB {expected:.4f} Hz"
    assert frequency < expected  # shear and rotary inertia lower it


def test_energy_is_conserved_over_100_periods_without_damping():
    # Position Verlet is symplectic and the discrete forces are gradients of the elastic energy, so total
    # energy oscillates by O((omega dt)^2) but does not drift: < 0.1 % over 100 periods (models.md 1.7.6).
    # Tendons paid out: with taut tendons the antagonist goes slack twice a cycle at this amplitude (a
    # stiffness jump of k_t), which is a piecewise-smooth system rather than the rod this checks.
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    model, control, state = plucked(config, damping=0.0)
    dt = config.default_dt
    period = 1.0 / config.first_bending_frequency
    solver = Solver(model)
    e0 = energy(model, state)["total"][0]
    samples = []
    for _ in range(100):
        state = relax(model, solver, state, control, dt, seconds=period, chunk=100000)
        samples.append(energy(model, state)["total"][0])
    drift = np.abs(np.array(samples) / e0 - 1.0).max()
    assert drift < 1e-3, f"energy drift {drift:.2e} over 100 periods"


def test_pluck_decays_at_the_damping_constant():
    # The exponential damper v <- v exp(-nu dt) gives x'' + nu x' + omega^2 x = 0 for every mode, so the
    # envelope decays as exp(-nu t / 2) = exp(-zeta_1 omega_1 t) (models.md 1.7.7).
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    nu = config.damping_constant
    model, control, state = plucked(config, damping=nu)
    dt = config.default_dt
    x, _ = tip_history(model, control, state, dt, seconds=3.0, every=10)
    t = dt * 10 * np.arange(1, len(x) + 1)
    peaks = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > 0.0)) + 1
    peaks = peaks[t[peaks] > 1.0 / config.first_bending_frequency]  # after the first period's transient
    rate = -np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    assert abs(rate / (nu / 2.0) - 1.0) < 0.03, f"decay rate {rate:.4f} 1/s vs nu/2 = {nu / 2:.4f} 1/s"
