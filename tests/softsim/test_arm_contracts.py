"""Contracts of the arm simulator: bad input, batching, determinism, symmetry, actuator limits, paths."""

import math

import numpy as np
import pytest

from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.diagnostics import relax
from softsim.arm.model import Model
from softsim.arm.plant import ArmPlant
from softsim.arm.solver import Solver

CONFIG = RodArmConfig()
DT = CONFIG.default_dt


def run(model, commands, seconds=0.05, mode=None, dt=None):
    control = model.control()
    model.set_commands(control, commands)
    solver = Solver(model, mode=mode)
    return relax(model, solver, model.state(), control, DT if dt is None else dt, seconds=seconds)


# ---- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("youngs_modulus", float("nan"), "youngs_modulus"),
        ("youngs_modulus", -1.0, "youngs_modulus"),
        ("density", 0.0, "density"),
        ("length", float("inf"), "length"),
        ("poisson_ratio", 0.7, "poisson_ratio"),
        ("tendon_offset", 0.03, "tendon_offset"),
        ("element_count", 1, "element_count"),
        ("damping_ratio", -0.1, "damping_ratio"),
        ("tendon_slack", (0.0, -1e-3, 0.0, 0.0), "tendon_slack[1]"),
        ("gravity", (0.0, 0.0), "gravity"),
    ],
)
def test_bad_config_values_name_the_field(field, value, fragment):
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        RodArmConfig(**{field: value})


def test_unstable_dt_is_refused_with_the_bound():
    model = Model.from_config(CONFIG)
    solver = Solver(model)
    with pytest.raises(ValueError, match=f"{CONFIG.max_dt:.4g}"):
        solver.step(model, model.state(), model.state(), model.control(), 1.01 * CONFIG.max_dt)
    with pytest.raises(ValueError, match="dt"):
        solver.step(model, model.state(), model.state(), model.control(), float("nan"))


def test_the_dt_bound_tracks_stiffness_and_resolution():
    # Critical step ~ dl / c: halving dl or quadrupling EA halves it (models.md 1.5).
    fine = RodArmConfig(element_count=80)
    stiff = RodArmConfig(axial_stiffness_scale=100.0)
    np.testing.assert_allclose(fine.critical_dt, CONFIG.critical_dt / 2, rtol=0.05)
    assert stiff.critical_dt < CONFIG.critical_dt / 5


def test_rod_is_stable_at_the_largest_accepted_dt():
    model = Model.from_config(RodArmConfig(damping_ratio=0.0))
    control = model.control()
    model.set_commands(control, np.array([[1.0, 0.0, -1.0, 0.0]]))
    state = relax(model, Solver(model), model.state(), control, CONFIG.max_dt, seconds=1.0)
    x = state.node_position.numpy()
    assert np.isfinite(x).all() and np.abs(x).max() < 0.5


def test_out_of_range_and_nan_commands_are_refused():
    model = Model.from_config(CONFIG)
    control = model.control()
    limit = CONFIG.capstan_angle_limit
    with pytest.raises(ValueError, match=r"capstan_angle_command_2 = .* outside the allowed range"):
        model.set_commands(control, np.array([[0.0, 0.0, 1.01 * limit, 0.0]]))
    with pytest.raises(ValueError, match="capstan_angle_command_0"):
        model.set_commands(control, np.array([[float("nan"), 0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="last axis 4"):
        model.set_commands(control, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"shape \(1, 4\)"):
        model.set_commands(control, np.zeros((2, 4)))


def test_per_world_parameters_are_checked():
    with pytest.raises(ValueError, match="youngs_modulus"):
        Model.from_config(CONFIG, world_count=3, youngs_modulus=np.ones(2) * 1e5)
    with pytest.raises(ValueError, match=r"tendon_stiffness\[1\]"):
        Model.from_config(CONFIG, world_count=3, tendon_stiffness=np.array([1e4, -1.0, 1e4]))
    with pytest.raises(ValueError, match="unknown per-world"):
        Model.from_config(CONFIG, stiffness=1.0)


def test_a_diverged_state_is_reported_not_carried_on():
    from softsim.arm.observe import observe

    model = Model.from_config(CONFIG, world_count=2)
    state = model.state()
    x = state.node_position.numpy()
    x[1, 5, 0] = np.nan
    state.node_position.assign(x)
    with pytest.raises(FloatingPointError, match=r"world\(s\) \[1\]"):
        observe(model, state)


def spin(state, *, world: int, rate: float) -> None:
    """Give one world a rigid-body rotation about the clamp, ``rate`` [rad/s] about +y."""
    omega = np.array([0.0, rate, 0.0])
    x = state.node_position.numpy()
    v = state.node_velocity.numpy()
    v[world] = np.cross(omega, x[world] - x[world, 0])
    state.node_velocity.assign(v)
    w = state.element_angular_velocity.numpy()  # material frame: Q^T omega
    q = state.element_orientation.numpy()[world]  # (N, 4) as x, y, z, w
    for j, (qx, qy, qz, qw) in enumerate(q):
        r = np.array(
            [
                [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
            ]
        )
        w[world, j] = r.T @ omega
    state.element_angular_velocity.assign(w)


def test_an_implausibly_fast_tip_is_reported_with_its_world():
    # A jump with finite numbers (the rod flip of docs/learning.md) passes the finiteness check; the plant's
    # speed bound catches it. Here world 1 is set spinning as a rigid body about the clamp at 50 rad/s
    # (a 15 m/s tip, a finite motion) between two steps; world 0 and the default plant see nothing unusual.
    plant = ArmPlant(CONFIG, world_count=2)
    plant.reset()
    pull = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    for _ in range(10):
        plant.step(pull)  # a full tendon pull from rest stays far below 10 m/s
    spin(plant.state, world=1, rate=50.0)
    with pytest.raises(FloatingPointError, match=r"arm world 1: the tip moved .* > max_tip_speed = 10 m/s"):
        plant.step(pull)
    unchecked = ArmPlant(CONFIG, world_count=1, max_tip_speed=None)
    unchecked.reset()
    spin(unchecked.state, world=0, rate=50.0)
    unchecked.step(pull[:1])
    assert np.isfinite(unchecked.state.node_position.numpy()).all()
    with pytest.raises(ValueError, match="max_tip_speed"):
        ArmPlant(CONFIG, max_tip_speed=0.0)


# ---- batching, determinism, symmetry ---------------------------------------------------------------
@pytest.mark.parametrize("mode", ["fused", "staged"])
def test_world_i_of_a_batch_equals_a_single_world_run_bit_for_bit(mode):
    youngs = np.array([4.5e5, 5.8e5, 6.5e5, 5.0e5])
    slack = np.array([[0, 0, 0, 0], [1e-3, 0, 0, 0], [0, 2e-3, 0, 0], [0, 0, 0, 5e-4]])
    commands = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 0.5, 0.0, -0.5], [0.3, 0.3, -0.3, -0.3], [-1, 0, 1, 0.2]])
    batch = run(
        Model.from_config(CONFIG, world_count=4, youngs_modulus=youngs, tendon_slack=slack), commands, mode=mode
    )
    for i in (0, 2, 3):
        single = run(
            Model.from_config(CONFIG, youngs_modulus=youngs[i], tendon_slack=slack[i]), commands[i : i + 1], mode=mode
        )
        for name, value in single.numpy().items():
            np.testing.assert_array_equal(batch.numpy()[name][i], value[0], err_msg=name)


@pytest.mark.parametrize("mode", ["fused", "staged"])
def test_a_per_world_modulus_and_pretension_give_the_arm_of_a_config_with_them(mode):
    """Each world's rest shape (the straight rod compressed by 4 T_pre / EA) and tendon rest path follow its
    own E and pretension: world 0 of a batch with overrides runs bit for bit as an arm whose config has
    those values (before, both came from the config: at 1.3 E0 the per-world arm's tip was 0.38 mm off and
    it held 2.03 N per tendon at rest instead of 1.61)."""
    import dataclasses

    own = dataclasses.replace(CONFIG, youngs_modulus=1.3 * CONFIG.youngs_modulus, tendon_pretension=2.0)
    overrides = {
        "youngs_modulus": np.array([own.youngs_modulus, CONFIG.youngs_modulus]),
        "tendon_pretension": np.array([own.tendon_pretension, CONFIG.tendon_pretension]),
        "damping_constant": np.array([own.damping_constant, CONFIG.damping_constant]),  # its default follows E
    }
    commands = np.array([[0.5, 0.0, -0.5, 0.0], [0.5, 0.0, -0.5, 0.0]])
    dt = own.default_dt
    batch = run(Model.from_config(CONFIG, world_count=2, **overrides), commands, mode=mode, dt=dt)
    single = run(Model.from_config(own), commands[:1], mode=mode, dt=dt)
    for name, value in single.numpy().items():
        np.testing.assert_array_equal(batch.numpy()[name][0], value[0], err_msg=name)
    shared = Model.from_config(CONFIG, world_count=2)
    assert Model.from_config(CONFIG, world_count=2, **overrides).rest_path_length.shape == (2,)
    assert shared.rest_path_length.shape == (1,)


def test_fused_and_staged_kernels_agree_bit_for_bit_on_cpu():
    # The same per-index functions, summed in the same order (ordered tendon sums) and with the staged
    # kick opening the next step by the drift's own arithmetic: on one CPU compiler, identical results.
    commands = np.array([[1.0, 0.2, -1.0, 0.0]])
    a = run(Model.from_config(CONFIG), commands, mode="fused").numpy()
    b = run(Model.from_config(CONFIG), commands, mode="staged").numpy()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_opposite_tendons_give_mirrored_tips():
    # Tendons 0 and 2 sit at +-d1 (lab +-x for the hanging arm): pulling one or the other mirrors x.
    model = Model.from_config(CONFIG, world_count=2)
    state = run(model, np.array([[1.2, 0.0, -1.2, 0.0], [-1.2, 0.0, 1.2, 0.0]]), seconds=0.3)
    tip = state.node_position.numpy()[:, -1]
    assert tip[0, 0] > 0.01  # toward the pulled tendon
    np.testing.assert_allclose(tip[1], tip[0] * np.array([-1.0, 1.0, 1.0]), atol=1e-9)


def test_two_seeded_plant_runs_are_identical():
    def rollout():
        plant = ArmPlant(CONFIG, world_count=2, camera=CameraConfig(noise_std=1e-3, latency=0.04), seed=7)
        obs = [plant.reset(seed=11)]
        for k in range(5):
            obs.append(plant.step(np.full((2, 4), 0.2 * k)))
        return np.array(obs)

    np.testing.assert_array_equal(rollout(), rollout())


# ---- actuators ------------------------------------------------------------------------------------
def test_a_part_of_a_batch_sees_the_whole_batchs_camera_noise_and_motion():
    """``camera_window=(2, 5)``: arms 2 and 3 of a batch of five, run alone, observe and move exactly as
    in the whole batch (what a scene split over Ray relies on), markers included."""
    camera = CameraConfig(noise_std=1e-3)
    moduli = np.linspace(0.9e6, 1.3e6, 5)
    whole = ArmPlant(world_count=5, camera=camera, seed=7, markers=(0.5,), parameters={"youngs_modulus": moduli})
    part = ArmPlant(
        world_count=2,
        camera=camera,
        seed=7,
        markers=(0.5,),
        camera_window=(2, 5),
        parameters={"youngs_modulus": moduli[2:4]},
    )
    np.testing.assert_array_equal(part.reset(), whole.reset()[2:4])
    rng = np.random.default_rng(0)
    for _ in range(10):
        u = rng.uniform(-0.3, 0.3, (5, 4))
        np.testing.assert_array_equal(part.step(u[2:4]), whole.step(u)[2:4])
    np.testing.assert_array_equal(part.node_positions(), whole.node_positions()[2:4])
    with pytest.raises(ValueError, match="window"):
        ArmPlant(world_count=2, camera=camera, camera_window=(4, 5))


def test_steppers_respect_rate_and_acceleration_limits():
    model = Model.from_config(CONFIG)
    control = model.control()
    model.set_commands(control, np.array([[6.0, -6.0, 0.1, 0.0]]))
    solver = Solver(model)
    state, rates = model.state(), []
    for _ in range(200):
        state = relax(model, solver, state, control, DT, seconds=DT * 20, chunk=20)
        rates.append(state.capstan_rate.numpy()[0])
    rates = np.array(rates)
    accel = np.diff(rates, axis=0) / (20 * DT)
    assert np.abs(rates).max() <= CONFIG.capstan_rate_limit * (1 + 1e-6)
    assert np.abs(rates[:, 0]).max() > 0.99 * CONFIG.capstan_rate_limit  # the big move saturates
    assert np.abs(accel).max() <= CONFIG.capstan_accel_limit * (1 + 1e-4)
    final = state.capstan_angle.numpy()[0]
    np.testing.assert_allclose(final[2:], [0.1, 0.0], atol=1e-4)  # small moves arrive


def test_tendon_slack_is_a_dead_band():
    # Slack delta_k adds free length: the tendon stays slack until the capstan takes up delta / r_c.
    config = RodArmConfig(tendon_pretension=0.0, tendon_slack=(2e-3, 0.0, 0.0, 0.0))
    model = Model.from_config(config)
    within = run(model, np.array([[0.15, 0.0, 0.0, 0.0]]), seconds=0.1)
    beyond = run(model, np.array([[0.3, 0.0, 0.0, 0.0]]), seconds=0.1)
    assert within.tendon_tension.numpy()[0, 0] == 0.0
    assert beyond.tendon_tension.numpy()[0, 0] > 1.0


def test_gravity_hangs_the_arm_straight_down():
    state = run(Model.from_config(CONFIG), np.zeros((1, 4)), seconds=0.2)
    tip = state.node_position.numpy()[0, -1]
    np.testing.assert_allclose(tip[:2], 0.0, atol=1e-9)
    assert -tip[2] > CONFIG.length * (1 - 1e-2)
    assert math.isfinite(float(tip[2]))
