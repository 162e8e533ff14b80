"""Static validation of the Cosserat rod against closed forms (models.md 1.7), at the default N = 40.

Statics are reached by damped dynamics (PyElastica has no static solver either): damping near critical
for the slowest mode of each case, run until the remaining transient is far below the tolerance.
Tendons are slack (no pretension, capstans paid out) except where the tendon is the load.
"""

import math

import numpy as np
import pytest

from softsim.arm.analytic import arc_tip, axial_extension, cantilever_tip_deflection, tip_moment_for_angle
from softsim.arm.config import RodArmConfig
from softsim.arm.diagnostics import relax
from softsim.arm.model import Model, quaternion_about
from softsim.arm.solver import Solver

SLACK = np.full((1, 4), -2.0 * math.pi)  # pays out 63 mm of every tendon
HORIZONTAL = quaternion_about((0.0, 1.0, 0.0), math.pi / 2)  # d3 = +x, d1 = -z


def critical_damping(config):
    return 2.0 * 2.0 * math.pi * config.first_bending_frequency  # nu = 2 omega_1


def run_static(config, *, seconds, commands=SLACK, tip_force=None, tip_couple=None, damping=None):
    """Relax, then average the tip and the tensions over 0.1 s: a float32 rod at rest keeps a rounding-noise
    jitter of a few 1e-7 m (positions near 0.3 m carry 3e-8 m resolution). Returns (tip, tension, spread)."""
    model = Model.from_config(config, damping_constant=damping or critical_damping(config))
    control = model.control()
    model.set_commands(control, commands)
    if tip_force is not None:
        control.tip_force.assign(np.asarray([tip_force], np.float32))
    if tip_couple is not None:
        control.tip_couple.assign(np.asarray([tip_couple], np.float32))
    solver = Solver(model)
    dt = config.default_dt
    state = relax(model, solver, model.state(), control, dt, seconds=seconds)
    tips, tensions = [], []
    for _ in range(50):
        state = relax(model, solver, state, control, dt, seconds=0.002)
        tips.append(state.node_position.numpy()[0, -1].astype(np.float64))
        tensions.append(state.tendon_tension.numpy()[0].astype(np.float64))
    tips = np.array(tips)
    return tips.mean(0), np.mean(tensions, 0), np.ptp(tips, axis=0).max()


def test_pure_tip_moment_gives_the_circular_arc():
    # M = EI pi / (2L): a quarter circle, kappa = M / EI; tip at (axial, lateral) = (1/kappa, 1/kappa).
    # The discrete polygon's error is (kappa dl)^2 / 24 ~ 6e-5 (models.md 1.7.1).
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    moment = tip_moment_for_angle(config, math.pi / 2)
    # Hanging rod: d3 = -z, d1 = +x, d2 = -y; a couple about d2 bends d3 toward +d1.
    tip, _, drift = run_static(config, seconds=2.0, tip_couple=(0.0, -moment, 0.0))
    axial, lateral = arc_tip(moment / config.bend_matrix[0], config.length)
    expected = np.array([lateral, 0.0, -axial])
    error = np.linalg.norm(tip - expected) / np.linalg.norm(expected)
    assert drift < 2e-6
    assert error < 2e-3, f"tip {tip} vs arc {expected}: relative error {error:.2e}"


def test_single_tendon_gives_constant_curvature_toward_the_tendon():
    # Inextensible, unshearable rod (EA and alpha_c GA x 100); tendon 0 at rho = r_t d1 pulled, the others
    # paid out. kappa = T r_t / EI with the tension T the model reports (models.md 1.7.2); the rod bends
    # toward the pulled tendon (+d1 = +x for the hanging arm).
    config = RodArmConfig(
        gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0, axial_stiffness_scale=100.0, shear_stiffness_scale=100.0
    )
    tip, tension, drift = run_static(config, seconds=1.5, commands=np.array([[1.68, -6.0, -6.0, -6.0]]))
    assert tension[1:].max() == 0.0
    assert 15.0 < tension[0] < 25.0
    kappa = tension[0] * config.tendon_offset / config.bend_matrix[0]
    axial, lateral = arc_tip(kappa, config.length)
    expected = np.array([lateral, 0.0, -axial])
    assert tip[0] > 0.1  # toward the tendon
    error = np.linalg.norm(tip - expected) / np.linalg.norm(expected)
    assert drift < 2e-6
    assert error < 1e-2, f"tip {tip} vs arc {expected} (T = {tension[0]:.3f} N): relative error {error:.2e}"


def test_two_opposite_tendons_only_shorten_the_rod():
    # Equal tension in tendons 0 and 2: no bending, shortening 2 T L / EA (models.md 1.7.2).
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    tip, tension, drift = run_static(config, seconds=1.0, commands=np.array([[0.2, -6.0, 0.2, -6.0]]))
    np.testing.assert_allclose(tension[0], tension[2], rtol=1e-4)
    shortening = config.length + tip[2]
    expected = 2.0 * tension[0] * config.length / config.shear_matrix[2]
    np.testing.assert_allclose(tip[:2], 0.0, atol=1e-7)
    np.testing.assert_allclose(shortening, expected, rtol=1e-3)


@pytest.mark.parametrize("element_count", [20, 40, 80])
def test_straight_rod_carries_the_pretension(element_count):
    # The free length is set so that the straight rod, compressed by its four tendons, carries exactly
    # the pretension (models.md 1.3): T = k_t (l - l_free) = T_pre in the model's initial state. Measured
    # 4e-6 to 1.1e-5 N off; a float32 sum of the whole 0.3 m path gave 8e-4 to 2e-3 N.
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), element_count=element_count)
    model = Model.from_config(config, damping_constant=0.0)
    control = model.control()
    model.set_commands(control, np.zeros((1, 4)))
    a, b = model.state(), model.state()
    Solver(model).step(model, a, b, control, config.default_dt, 1)
    np.testing.assert_allclose(b.tendon_tension.numpy()[0], config.tendon_pretension, rtol=0.0, atol=1e-4)


def test_axial_stretch_matches_fl_over_ea():
    # delta = F L / EA, exact for the discrete rod since n = EA (e - 1) (models.md 1.7.3). Critical
    # damping of the first axial mode (f = c / 4L).
    config = RodArmConfig(gravity=(0.0, 0.0, 0.0), tendon_pretension=0.0)
    omega_axial = 2.0 * math.pi * math.sqrt(config.shear_matrix[2] / config.linear_density) / (4 * config.length)
    force = 10.0
    tip, tension, drift = run_static(config, seconds=0.3, tip_force=(0.0, 0.0, -force), damping=2 * omega_axial)
    extension = -tip[2] - config.length
    expected = axial_extension(config, force)
    assert tension.max() == 0.0
    assert abs(extension / expected - 1.0) < 1e-4, f"extension {extension} vs FL/EA {expected}"


def cantilever_error(element_count):
    config = RodArmConfig(
        element_count=element_count, gravity=(0.0, 0.0, -0.980665), base_quaternion=HORIZONTAL, tendon_pretension=0.0
    )
    tip, _, drift = run_static(config, seconds=2.5)
    deflection = -tip[2]
    q = config.linear_density * 0.980665
    reference = cantilever_tip_deflection(config, q, shear=True)
    assert drift < 2e-6, drift
    return deflection / reference - 1.0


def test_small_deflection_cantilever_matches_euler_bernoulli_plus_shear():
    # g / 10, horizontal: w = q L^4 / (8 EI) + q L^2 / (2 alpha_c G A) = 3.3 mm (1.1 % of L), models.md 1.7.4.
    error = cantilever_error(40)
    assert abs(error) < 1e-2, f"cantilever tip error {error:+.3%}"


@pytest.mark.slow
def test_clamp_converges_at_second_order():
    # The clamp fixes only the base node and the ghost frame, so bending starts at the base; PyElastica and
    # MuJoCo fix the whole first element and converge at first order from -4.9 % at N = 40
    # (../shared/research/peers-rods.md). Observed order from successive differences, which also cancels
    # any N-independent part (the small geometric nonlinearity of the 1.1 % deflection).
    errors = {n: cantilever_error(n) for n in (20, 40, 80)}
    order = math.log2(abs(errors[20] - errors[40]) / abs(errors[40] - errors[80]))
    print("cantilever errors vs EB + shear:", errors, "observed order", order)
    assert abs(errors[40]) < 2e-3, errors
    assert order > 1.7, f"observed order {order:.2f} from errors {errors}"
