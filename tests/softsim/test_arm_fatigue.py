"""The arm's fatigue laws (softsim/arm/fatigue.py, models.md 1.6): closed forms, contracts, one statics check."""

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softsim.arm.config import RodArmConfig
from softsim.arm.diagnostics import relax
from softsim.arm.fatigue import (
    CYCLE_DROP_FRACTION,
    CYCLE_RISE_FRACTION,
    FatigueConfig,
    cycle_count,
    fatigued,
    fatigued_parameters,
    modulus_damage,
    slack_growth,
)
from softsim.arm.model import Model
from softsim.arm.solver import Solver

ARM = RodArmConfig()
LAWS = FatigueConfig()
# A trial's draw of the form the arm scenes' draw_trial_parameters returns.
TRIAL = {"youngs_modulus": 6.1e5, "damping_constant": 1.9, "tendon_slack": [4.1e-4, 5.3e-4, 5.8e-4, 4.6e-4]}


def logistic(x):
    return 1.0 / (1.0 + math.exp(-x))


# ---- closed forms ---------------------------------------------------------------------------------
def test_the_arm_at_cycle_zero_is_the_nominal_arm():
    assert modulus_damage(0) == 0.0
    assert slack_growth(0) == 0.0
    assert fatigued(ARM, 0) == ARM
    worn = replace(ARM, youngs_modulus=4.9e5, damping_ratio=0.07, tendon_slack=(1e-4, 0.0, 3e-4, 2e-4))
    assert fatigued(worn, 0.0, FatigueConfig(damping_change_per_damage=0.5)) == worn
    assert fatigued_parameters(TRIAL, 0) == TRIAL


@given(
    failure_damage=st.floats(0.0, 0.3),
    failure_cycles=st.floats(0.0, 1e4),
    failure_width=st.floats(1.0, 1e3),
)
@settings(max_examples=50, deadline=None)
def test_damage_is_zero_at_cycle_zero_for_any_failure_onset(failure_damage, failure_cycles, failure_width):
    # The logistic term is shifted by its value at N = 0, whatever that value is (0.5 when N_f = 0).
    laws = FatigueConfig(failure_damage=failure_damage, failure_cycles=failure_cycles, failure_width=failure_width)
    assert modulus_damage(0, laws) == 0.0
    assert fatigued(ARM, 0, laws) == ARM


def test_values_at_3000_cycles_are_the_closed_forms():
    n = 3000
    d = 0.05 * (1.0 - math.exp(-n / 20.0)) + 4e-7 * n + 0.15 * (logistic((n - 3000) / 300) - logistic(-3000 / 300))
    assert modulus_damage(n) == pytest.approx(d, rel=1e-12)
    assert modulus_damage(n) == pytest.approx(0.1262, abs=5e-5)  # 0.05 + 0.0012 + 0.15 (0.5 - 4.5e-5)
    delta = 0.5e-3 * math.log(1.0 + n / 100.0)
    assert slack_growth(n) == pytest.approx(delta, rel=1e-12)
    assert slack_growth(n) == pytest.approx(1.717e-3, abs=1e-6)  # 0.5 mm x ln 31
    assert 1e-3 <= slack_growth(n) <= 3e-3  # models.md 1.6: delta(3000) about 1-3 mm

    arm = fatigued(ARM, n)
    assert arm.youngs_modulus == pytest.approx(ARM.youngs_modulus * (1.0 - d), rel=1e-12)
    assert arm.tendon_slack == pytest.approx((delta,) * 4, rel=1e-12)
    assert arm.damping_ratio == ARM.damping_ratio  # c_zeta = 0 by default
    # nu = 2 zeta_1 omega_1 with omega_1 ~ sqrt(E): the damper rate follows the softened first mode.
    assert arm.damping_constant == pytest.approx(ARM.damping_constant * math.sqrt(1.0 - d), rel=1e-12)
    for name in ("length", "density", "tendon_stiffness", "tendon_pretension", "poisson_ratio", "capstan_radius"):
        assert getattr(arm, name) == getattr(ARM, name)


def test_the_failure_term_is_models_md_less_its_value_at_cycle_zero():
    n = np.array([0.0, 100.0, 2500.0, 3000.0, 4000.0, 1e5])
    as_written = 0.05 * (1.0 - np.exp(-n / 20.0)) + 4e-7 * n + 0.15 / (1.0 + np.exp(-(n - 3000.0) / 300.0))
    np.testing.assert_allclose(as_written - modulus_damage(n), 0.15 / (1.0 + math.exp(10.0)), rtol=1e-9, atol=1e-15)


def test_the_damping_knob_scales_the_damping_ratio_with_the_damage():
    laws = FatigueConfig(damping_change_per_damage=0.5)
    d = modulus_damage(3000, laws)
    arm = fatigued(ARM, 3000, laws)
    assert arm.damping_ratio == pytest.approx(ARM.damping_ratio * (1.0 + 0.5 * d), rel=1e-12)
    assert arm.youngs_modulus == fatigued(ARM, 3000).youngs_modulus


def test_arrays_are_evaluated_elementwise():
    n = np.array([[0, 100], [3000, 10000]])
    d, delta = modulus_damage(n), slack_growth(n)
    assert d.shape == delta.shape == (2, 2)
    for i, j in np.ndindex(2, 2):
        assert d[i, j] == modulus_damage(int(n[i, j]))
        assert delta[i, j] == slack_growth(int(n[i, j]))


@given(st.floats(0.0, 1e5), st.floats(0.0, 1e5))
@settings(max_examples=200, deadline=None)
def test_damage_and_slack_do_not_decrease_with_cycles(a, b):
    lo, hi = min(a, b), max(a, b)
    # Equal to within float rounding for neighbouring floats; a decreasing law fails by far more.
    assert modulus_damage(hi) >= modulus_damage(lo) - 4 * np.spacing(modulus_damage(lo))
    assert slack_growth(hi) >= slack_growth(lo) - 4 * np.spacing(slack_growth(lo))
    assert 0.0 <= modulus_damage(hi) < 1.0


# ---- per-trial parameters -------------------------------------------------------------------------
@pytest.mark.parametrize("laws", [LAWS, FatigueConfig(damping_change_per_damage=-0.3, failure_damage=0.3)])
def test_fatigued_parameters_match_fatigued_and_leave_the_draw_alone(laws):
    draw = copy.deepcopy(TRIAL)
    out = fatigued_parameters(draw, 3000, laws)
    assert draw == TRIAL  # untouched, its slack list included
    assert out is not draw and out["tendon_slack"] is not draw["tendon_slack"]
    assert set(out) == set(TRIAL) and isinstance(out["tendon_slack"], list) and len(out["tendon_slack"]) == 4

    # The same numbers through fatigued(): an arm with the draw's modulus and slack.
    arm = replace(ARM, youngs_modulus=TRIAL["youngs_modulus"], tendon_slack=tuple(TRIAL["tendon_slack"]))
    worn = fatigued(arm, 3000, laws)
    assert out["youngs_modulus"] == pytest.approx(worn.youngs_modulus, rel=1e-15)
    np.testing.assert_allclose(out["tendon_slack"], worn.tendon_slack, rtol=1e-15)
    ratio = worn.damping_constant / arm.damping_constant
    assert out["damping_constant"] == pytest.approx(TRIAL["damping_constant"] * ratio, rel=1e-12)


def test_fatigued_parameters_copy_other_keys():
    out = fatigued_parameters({**TRIAL, "tendon_stiffness": 2.5e4}, 1000)
    assert out["tendon_stiffness"] == 2.5e4


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"youngs_modulus": None}, "lacks \\['youngs_modulus'\\]"),
        ({"youngs_modulus": -1.0}, "youngs_modulus"),
        ({"damping_constant": float("nan")}, "damping_constant"),
        ({"tendon_slack": [0.0, 0.0, 0.0]}, "tendon_slack.*4 components"),
        ({"tendon_slack": [0.0, -1e-4, 0.0, 0.0]}, "tendon_slack'\\]\\[1\\]"),
        ({"tendon_slack": 1e-3}, "tendon_slack"),
    ],
)
def test_bad_parameters_are_refused_by_name(change, fragment):
    draw = {k: v for k, v in {**TRIAL, **change}.items() if v is not None}
    with pytest.raises(ValueError, match=fragment):
        fatigued_parameters(draw, 3000)


# ---- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cycles", "fragment"),
    [
        (-1, "cycles = -1 must be >= 0"),
        (-0.5, "cycles = -0.5 must be >= 0"),
        (float("nan"), "cycles = nan must be >= 0 and finite"),
        (float("inf"), "cycles = inf must be >= 0 and finite"),
        (True, "cycles = True .* not a bool"),
        (np.bool_(False), "cycles = .*False.* not a bool"),
        ("3000", "cycles"),
        (None, "cycles"),
    ],
)
def test_bad_cycle_counts_are_refused(cycles, fragment):
    for call in (
        lambda: modulus_damage(cycles),
        lambda: slack_growth(cycles),
        lambda: fatigued(ARM, cycles),
        lambda: fatigued_parameters(TRIAL, cycles),
    ):
        with pytest.raises(ValueError, match=fragment):
            call()


def test_bad_cycle_arrays_name_the_entry_and_arrays_are_refused_for_one_arm():
    with pytest.raises(ValueError, match=r"cycles\[1\] = -3.0 must be >= 0"):
        modulus_damage(np.array([0.0, -3.0]))
    with pytest.raises(ValueError, match=r"cycles\[0, 1\] = nan"):
        slack_growth(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="cycles"):
        modulus_damage(np.array([True, False]))
    with pytest.raises(ValueError, match="real number"):
        fatigued(ARM, np.array([3000.0]))


def test_numpy_scalars_are_accepted():
    assert fatigued(ARM, np.int64(3000)) == fatigued(ARM, 3000) == fatigued(ARM, np.float32(3000.0))


def test_damage_reaching_one_is_refused():
    # beta_F N alone reaches 1 - D_M - D_F (1 - s(-10)) near 2e6 cycles.
    assert fatigued(ARM, 1e6).youngs_modulus > 0.0
    with pytest.raises(ValueError, match=r"cycles = 3000000.0 gives the damage D = .* >= 1"):
        fatigued(ARM, 3e6)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mullins_damage", -0.01),
        ("mullins_damage", 1.5),
        ("mullins_cycles", 0.0),
        ("damage_per_cycle", -1e-7),
        ("failure_damage", float("nan")),
        ("failure_cycles", -1.0),
        ("failure_width", 0.0),
        ("creep_slack", -1e-4),
        ("creep_cycles", float("inf")),
        ("damping_change_per_damage", -1.5),
    ],
)
def test_bad_fatigue_config_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"{field} = .* outside the allowed range"):
        FatigueConfig(**{field: value})


def test_damage_that_would_leave_no_stiffness_is_refused():
    with pytest.raises(ValueError, match="mullins_damage \\+ failure_damage = 0.6 \\+ 0.4 must be < 1"):
        FatigueConfig(mullins_damage=0.6, failure_damage=0.4)


# ---- cycle counting -------------------------------------------------------------------------------
def test_the_schmitt_trigger_counts_full_cycles_of_a_sine():
    t_max, periods = 20.0, 7
    t = np.linspace(0.0, periods, 7001)[:-1]  # in periods; 1000 samples a period
    swing = 0.5 * t_max * (1.0 - np.cos(2.0 * np.pi * t))  # 0 -> T_max -> 0, starting unloaded
    history = np.stack(
        [
            swing,
            # between the two levels: re-armed never, so never counted
            0.5 * (CYCLE_DROP_FRACTION + CYCLE_RISE_FRACTION) * t_max + 0.15 * t_max * np.sin(2.0 * np.pi * t),
            # ripple crossing each level several times per cycle: the hysteresis counts each cycle once
            swing + 0.05 * t_max * np.sin(2.0 * np.pi * 40.0 * t),
            np.full_like(t, 1.5),  # pretension only
        ],
        axis=1,
    )
    np.testing.assert_array_equal(cycle_count(history, t_max), [periods, 0, periods, 0])
    # A record that starts loaded counts only the rises after a drop.
    np.testing.assert_array_equal(cycle_count(history[250:], t_max), [periods - 1, 0, periods - 1, 0])


def test_cycle_count_refuses_bad_input():
    with pytest.raises(ValueError, match="t_max"):
        cycle_count(np.zeros((3, 4)), 0.0)
    with pytest.raises(ValueError, match=r"shape \(T, K\)"):
        cycle_count(np.zeros(3), 20.0)
    with pytest.raises(ValueError, match="non-finite"):
        cycle_count(np.array([[0.0], [np.nan]]), 20.0)


# ---- physics: steady tip deflection at cycle 0 and cycle 3000 ---------------------------------------
def test_a_fatigued_arm_bends_as_the_laws_say():
    # Four hanging arms in one batch, built as a fatigue scene builds its trials: the nominal arm's
    # per-world draw through fatigued_parameters (free lengths set by the nominal arm). Tendon 0 (lab +x)
    # is pulled 1 rad (10 mm) and its antagonist released, so one tendon is taut.
    nominal = {
        "youngs_modulus": ARM.youngs_modulus,
        "damping_constant": ARM.damping_constant,
        "tendon_slack": [0.0] * 4,
    }
    soft = FatigueConfig(creep_slack=0.0)  # softening alone
    creep = FatigueConfig(mullins_damage=0.0, damage_per_cycle=0.0, failure_damage=0.0)  # slack growth alone
    lag = slack_growth(3000, creep) / ARM.capstan_radius  # capstan angle that takes the slack up [rad]
    pull = np.array([1.0, 0.0, -1.0, 0.0])
    worlds = [
        (fatigued_parameters(nominal, 0), pull),
        (fatigued_parameters(nominal, 3000, soft), pull),
        (fatigued_parameters(nominal, 3000, creep), pull),
        (fatigued_parameters(nominal, 0), pull - lag),
    ]
    model = Model.from_config(
        ARM,
        world_count=len(worlds),
        youngs_modulus=np.array([p["youngs_modulus"] for p, _ in worlds]),
        tendon_slack=np.array([p["tendon_slack"] for p, _ in worlds]),
        # 20x the damper settles the first mode (3.4 Hz) within 1 s; damping leaves the equilibrium as it is.
        damping_constant=20.0 * ARM.damping_constant,
    )
    control = model.control()
    model.set_commands(control, np.array([u for _, u in worlds]))
    state = relax(model, Solver(model), model.state(), control, ARM.default_dt, seconds=1.0)
    assert np.linalg.norm(state.node_velocity.numpy()[:, -1], axis=1).max() < 1e-4  # settled
    tip = state.node_position.numpy()[:, -1].astype(np.float64)
    tension = state.tendon_tension.numpy()[:, 0].astype(np.float64)
    x = tip[:, 0]
    assert x[0] > 0.04  # toward the pulled tendon

    # Softening: for the same tendon tension the softer rod bends further, by at most 1 / (1 - D) (the
    # gravity moment on the hanging arm does not soften); for the same capstan angle too, by less, since
    # less tension, hence less tendon stretch, balances its bend.
    d = modulus_damage(3000, soft)
    per_tension = (x[1] / tension[1]) / (x[0] / tension[0])
    assert 1.0 < per_tension <= 1.0 / (1.0 - d)
    assert tension[1] < tension[0] and x[1] > x[0]

    # Slack growth: the tendon's free length grows by delta, a dead band of delta / r_c in the capstan
    # angle. The slack arm is the nominal arm with every command less delta / r_c (the same free lengths).
    assert x[2] < x[0] - 5e-3
    np.testing.assert_allclose(tip[2], tip[3], atol=2e-6)
