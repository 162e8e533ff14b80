"""Stimulation limits (bridges/backpack.py, bridges/emulators/backpack.py): every limit is refused by
name on the host and, independently, on the device; the two implementations agree on random trains;
amplitudes follow the RHS2116's step sizes; configuration beyond the hard ceilings is refused."""

from __future__ import annotations

import math

import pytest
from backpack_rig import Rig, raw_body, train
from hypothesis import given, settings
from hypothesis import strategies as st

from bridges.backpack import (
    LIMIT_ORDER,
    RHS2116_STEP_SIZES_NA,
    MsgType,
    StimLimits,
    StimTrain,
    TrainHistory,
    encode_train,
)
from bridges.emulators.backpack import BackpackDeviceConfig
from bridges.errors import ConfigError, LimitViolation

CHANNELS = 3

FAST_PULSES = StimLimits(frequency_max_hz=1000.0)
"""Limits under which a pulse can outlast its period (the defaults' 100 Hz leave 10 ms for 2 ms pulses)."""

HIGH_CAP = StimLimits(amplitude_cap_ua=300.0, phase_charge_max_nc=400.0)
"""Limits that reach above 255 uA, where the 1 uA step no longer suffices."""

STATIC_CASES = [
    # (changes to the base train, limits, expected limit name)
    (dict(channel=3), StimLimits(), "channel"),
    (dict(amplitude_ua=0.0), StimLimits(), "amplitude"),
    (dict(amplitude_ua=201.0), StimLimits(), "amplitude"),
    (dict(second_amplitude_ua=250.0, second_phase_width_us=80.0), StimLimits(), "amplitude"),
    (dict(amplitude_ua=100.5), StimLimits(), "amplitude_step"),
    (dict(amplitude_ua=256.0), HIGH_CAP, "amplitude_step"),
    (dict(amplitude_ua=200.0, second_amplitude_ua=100.5, second_phase_width_us=400.0), StimLimits(), "amplitude_step"),
    (dict(phase_width_us=49.0), StimLimits(), "phase_width"),
    (dict(second_amplitude_ua=10.0, second_phase_width_us=2000.0), StimLimits(), "phase_width"),
    (dict(second_amplitude_ua=50.0), StimLimits(), "charge_balance"),
    (dict(second_amplitude_ua=101.0), StimLimits(), "charge_balance"),
    (dict(amplitude_ua=160.0, phase_width_us=250.0), StimLimits(), "phase_charge"),
    (dict(frequency_hz=0.5), StimLimits(), "frequency"),
    (dict(frequency_hz=101.0), StimLimits(), "frequency"),
    (dict(amplitude_ua=20.0, phase_width_us=1000.0, frequency_hz=500.0), FAST_PULSES, "pulse_period"),
    (dict(train_length_s=0.0), StimLimits(), "train_length"),
    (dict(train_length_s=1.001), StimLimits(), "train_length"),
]

ACCEPTED_CASES = [
    (dict(), StimLimits()),
    (dict(second_amplitude_ua=50.0, second_phase_width_us=400.0), StimLimits()),  # balanced, asymmetric
    (dict(amplitude_ua=160.0, phase_width_us=200.0), StimLimits()),  # 32 nC: the charge cap itself
    (dict(amplitude_ua=200.0, phase_width_us=160.0, frequency_hz=100.0, train_length_s=1.0), StimLimits()),
    (dict(amplitude_ua=260.0, phase_width_us=100.0), HIGH_CAP),  # 10 uA steps above 255 uA
    (dict(amplitude_ua=20.0, phase_width_us=990.0, frequency_hz=500.0), FAST_PULSES),
]


def _device_verdict(limits: StimLimits, t: StimTrain) -> str:
    rig = Rig(device_config=BackpackDeviceConfig(limits=limits), tick_s=None)
    rig.send_raw(MsgType.STIM_TRAIN, rig.signed(MsgType.STIM_TRAIN, raw_body(t)))
    rig.device.service()
    (record,) = [c for c in rig.device.commands if c.msg_type == MsgType.STIM_TRAIN]
    assert record.accepted == (record.reason == "accepted") and record.accepted == bool(rig.device.delivered)
    return record.reason


@pytest.mark.parametrize(("changes", "limits", "name"), STATIC_CASES)
def test_each_limit_is_refused_by_name_on_both_sides(changes, limits, name):
    """The host raises LimitViolation naming the limit (and carrying value and limit); the device,
    given the same command unchecked, rejects it with the same reason and delivers nothing."""
    t = train(**changes)
    with pytest.raises(LimitViolation) as err:
        encode_train(t, limits, channel_count=CHANNELS)
    assert err.value.limit_name == name
    assert isinstance(err.value, ValueError) and err.value.value is not None and err.value.limit is not None
    assert name in str(err.value)
    assert _device_verdict(limits, t) == name


@pytest.mark.parametrize(("changes", "limits"), ACCEPTED_CASES)
def test_trains_at_the_limits_are_accepted_on_both_sides(changes, limits):
    encode_train(train(**changes), limits, channel_count=CHANNELS)
    assert _device_verdict(limits, train(**changes)) == "accepted"


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        (dict(amplitude_ua=100.0004), "amplitude_step_resolution"),
        (dict(phase_width_us=200.5), "phase_width_resolution"),
        (dict(frequency_hz=50.0004), "frequency_resolution"),
        (dict(train_length_s=0.5004), "train_length_resolution"),
        (dict(amplitude_ua=math.nan), "amplitude"),
        (dict(frequency_hz=math.inf), "frequency"),
    ],
)
def test_values_the_wire_cannot_carry_are_refused_not_rounded(changes, name):
    with pytest.raises(LimitViolation) as err:
        encode_train(train(**changes), StimLimits(), channel_count=CHANNELS)
    assert err.value.limit_name == name


@pytest.mark.parametrize(
    ("amplitude_ua", "steps", "step_na", "code"),
    [
        (1.0, (1000, 10000), 1000, 1),
        (255.0, (1000, 10000), 1000, 255),
        (260.0, (1000, 10000), 10000, 26),
        (300.0, (1000, 10000), 10000, 30),
        (300.0, (1000, 2000, 5000, 10000), 2000, 150),
        (0.5, (500, 1000), 500, 1),
    ],
)
def test_amplitude_uses_the_smallest_chip_step_that_represents_it(amplitude_ua, steps, step_na, code):
    """RHS2116 steps (bridges.md 4.1): 10 nA to 10 uA, 8-bit codes; 1 uA reaches 255 uA, above that the
    next allowed step (10 uA by default; the chip also has 2 and 5 uA)."""
    limits = StimLimits(amplitude_cap_ua=500.0, step_sizes_na=steps, phase_charge_max_nc=1e4)
    encoded = encode_train(train(amplitude_ua=amplitude_ua), limits, channel_count=CHANNELS)
    assert (encoded.step_na, encoded.first_code, encoded.second_code) == (step_na, code, code)
    assert encoded.step_na * encoded.first_code == round(amplitude_ua * 1000)
    assert set(RHS2116_STEP_SIZES_NA) == {10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000}


def test_history_limits_on_the_host():
    """train_active, rest (per channel) and the duty budget over the rolling window."""
    limits = StimLimits(duty_window_s=10.0, duty_max_fraction=0.1)  # 1 s of stimulation per 10 s
    history = TrainHistory(limits)
    e0 = encode_train(train(channel=0), limits, channel_count=CHANNELS)
    e1 = encode_train(train(channel=1), limits, channel_count=CHANNELS)
    history.check(e0, 0.0)
    history.add(1, 0, 0.0, 0.5)
    with pytest.raises(LimitViolation, match="train_active"):
        history.check(e1, 0.4)
    with pytest.raises(LimitViolation, match="'rest'") as err:
        history.check(e0, 1.2)
    assert err.value.value == pytest.approx(0.7) and err.value.limit == 1.0
    history.check(e1, 0.5)  # another electrode pair needs no rest
    history.add(2, 1, 2.0, 0.5)
    with pytest.raises(LimitViolation, match="duty_budget"):
        history.check(e0, 4.0)  # 0.5 + 0.5 + 0.5 s in the window (-5.5, 4.5] s
    history.check(e0, 10.6)  # the first train has left the window ending at 11.1 s
    history.stop(0.0)
    history.discard(2)
    history.check(e0, 4.0)


def test_history_limits_on_the_device():
    limits = StimLimits(duty_window_s=10.0, duty_max_fraction=0.1)
    # a watchdog longer than the test: no heartbeats are sent here, and trains must run to their end
    rig = Rig(device_config=BackpackDeviceConfig(limits=limits, link_timeout_s=100.0))

    def attempt(at_s, t):
        rig.clock.advance_to(at_s)
        rig.send_raw(MsgType.STIM_TRAIN, rig.signed(MsgType.STIM_TRAIN, raw_body(t)))
        rig.clock.advance(0.002)
        return rig.device.commands[-1].reason

    assert attempt(0.0, train(channel=0)) == "accepted"
    assert attempt(0.4, train(channel=1)) == "train_active"
    assert attempt(1.2, train(channel=0)) == "rest"
    assert attempt(1.21, train(channel=1)) == "accepted"
    assert attempt(4.0, train(channel=0)) == "duty_budget"
    assert attempt(10.8, train(channel=0)) == "accepted"
    rig.clock.advance(1.0)
    assert [t.end_reason for t in rig.device.delivered] == ["completed", "completed", "completed"]


wire_trains = st.builds(
    lambda channel, a1, a2, w1, w2, f, length, balanced: StimTrain(
        channel=channel,
        amplitude_ua=a1 / 1000,
        phase_width_us=w1,
        frequency_hz=f / 1000,
        train_length_s=length / 1000,
        second_amplitude_ua=a1 / 1000 if balanced else a2 / 1000,
        second_phase_width_us=w1 if balanced else w2,
    ),
    st.integers(0, 4),
    st.one_of(st.integers(0, 300_000), st.integers(0, 300).map(lambda n: 1000 * n)),
    st.one_of(st.integers(0, 300_000), st.integers(0, 300).map(lambda n: 1000 * n)),
    st.integers(1, 1500),
    st.integers(1, 1500),
    st.integers(1, 1_200_000),
    st.integers(0, 2500),
    st.booleans(),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(wire_trains, st.sampled_from([StimLimits(), HIGH_CAP, FAST_PULSES]))
def test_host_and_device_agree_on_random_trains(t, limits):
    """The host's check (physical units) and the firmware's (integer codes), written separately, give
    the same verdict and name the same limit on trains drawn on the wire's grid."""
    try:
        encode_train(t, limits, channel_count=CHANNELS)
        host = "accepted"
    except LimitViolation as err:
        host = err.limit_name
    assert host in LIMIT_ORDER or host == "accepted"
    assert _device_verdict(limits, t) == host


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(amplitude_cap_ua=600.0), "amplitude_cap_ua"),
        (dict(amplitude_cap_ua=100.0005), "amplitude_cap_ua"),
        (dict(step_sizes_na=(3000,)), "step_sizes_na"),
        (dict(step_sizes_na=()), "step_sizes_na"),
        (dict(train_length_max_s=2.5), "train_length_max_s"),
        (dict(phase_width_max_us=6000), "phase_width_max_us"),
        (dict(phase_width_min_us=300, phase_width_max_us=200), "phase_width_min_us"),
        (dict(frequency_min_hz=200.0), "frequency_min_hz"),
        (dict(duty_max_fraction=1.5), "duty_max_fraction"),
        (dict(duty_window_s=2.0, duty_max_fraction=0.3), "duty_max_fraction x duty_window_s"),
        (dict(rest_min_s=-1.0), "rest_min_s"),
    ],
)
def test_limits_beyond_the_hard_ceilings_are_refused(kwargs, field):
    with pytest.raises(ConfigError, match=field.replace(" ", r"\s")):
        StimLimits(**kwargs)
