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


def test_energy_is_conserved_with_taut_tendons():
    # The same symplectic bound with the tendons taut (pretension on, capstans held at zero) and a pluck
    # small enough that none goes slack: the tendon energy 1/2 k_t (l - l_free)^2 is then smooth and the
    # total must hold to a small fraction of the pluck's own energy. The tendon path is summed as its
    # deviation from the rod's length; summed as the whole 0.3 m path (a 3e-8 m float32 quantum,
    # 6e-4 N of tension) the error was 0.54 of the pluck's kinetic energy, measured here; now 7e-5.
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0))
    model = Model.from_config(config, damping_constant=0.0)
    control = model.control()
    model.set_commands(control, np.zeros((1, 4)))
    state = model.state()
    s = np.linspace(0.0, config.length, model.node_count)
    v = np.zeros((1, model.node_count, 3), np.float32)
    v[0, :, 0] = 0.01 * first_mode_shape(s, config.length)  # 10 mm/s at the tip
    state.node_velocity.assign(v)
    solver = Solver(model)
    start = energy(model, state)
    e0, pluck = start["total"][0], start["kinetic"][0]
    errors = []
    for _ in range(20):
        state = relax(model, solver, state, control, config.default_dt, seconds=1.0 / config.first_bending_frequency)
        assert (state.tendon_tension.numpy() > 0.0).all(), "a tendon went slack: not the smooth case"
        errors.append(abs(energy(model, state)["total"][0] - e0))
    assert max(errors) < 1e-3 * pluck, f"energy error {max(errors):.2e} J against a {pluck:.2e} J pluck"


def axial_bending_drift(config, dt_fraction, periods=10):
    """Largest |E / E0 - 1| over ``periods`` first-mode periods of an undamped rod that bends (0.5 m/s at the
    tip) and vibrates axially (2 m/s at the tip, about 8 % strain amplitude) at once."""
    model, control, state = plucked(config, damping=0.0, amplitude=0.5)
    x = state.node_position.numpy()
    v = state.node_velocity.numpy()
    axis = (x[0, -1] - x[0, 0]) / np.linalg.norm(x[0, -1] - x[0, 0])
    s = np.linspace(0.0, 1.0, model.node_count)
    v[0] += 2.0 * np.sin(0.5 * math.pi * s)[:, None] * axis[None, :]  # the first axial mode's shape
    state.node_velocity.assign(v)
    solver = Solver(model)
    dt = dt_fraction * config.default_dt
    e0 = energy(model, state)["total"][0]
    drift = 0.0
    for _ in range(periods):
        state = relax(model, solver, state, control, dt, seconds=1.0 / config.first_bending_frequency, chunk=100000)
        drift = max(drift, abs(energy(model, state)["total"][0] / e0 - 1.0))
    return drift


def test_energy_is_conserved_when_stretch_and_rotation_exchange_energy():
    # Axial vibration changes the elements' rotary inertia J / e and their Voronoi lengths. With the
    # reaction force of the stretch-dependent inertia and couples without PyElastica's 1 / eps^3 the
    # continuous equations conserve energy, so the discrete drift falls with dt (first order: the
    # velocity-dependent terms are evaluated explicitly). Measured: 1.6e-3 at the default dt, 7.7e-4 at
    # half of it; PyElastica's terms gave 0.12 at both, and the rod flipped over under violent tendon
    # snapping (docs/rod.md, item 6).
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    coarse = axial_bending_drift(config, 1.0)
    fine = axial_bending_drift(config, 0.5)
    assert coarse < 3e-3, f"energy drift {coarse:.2e} over 10 periods"
    assert fine < 0.7 * coarse, f"drift {fine:.2e} at dt / 2 vs {coarse:.2e} at dt: not converging"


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
