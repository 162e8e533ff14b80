"""The emulator's plant: accepted trains reach a softsim cockroach through the real wire protocol. A
left-antenna train turns a reliable responder clockwise by the calibrated angle, a right-antenna train
counter-clockwise; a current the model does not cover is delivered but not applied."""

from __future__ import annotations

import math

import pytest
from backpack_rig import Rig, train

from bridges.emulators.backpack import PLANT_CURRENT_RANGE_UA, make_cockroach_plant

QUIET = dict(walk_stop_bouts=False, heading_noise_std=0.0, latency_std=0.0, wrong_direction_probability=0.0)
"""A cockroach without random wandering or wrong-way turns (as in tests/softsim/test_cockroach*.py)."""
RELIABLE = dict(responder=1, response_probability=1.0, turn_gain=1.0, run_gain=1.0)
"""An animal that always responds, with the calibrated gains."""


def _heading_change(t, seconds=4.0) -> tuple[float, list]:
    from softsim.cockroach import CockroachConfig

    plant = make_cockroach_plant(seed=3, config=CockroachConfig(**QUIET), **RELIABLE)
    rig = Rig(plant=plant)
    bridge = rig.start()
    start = rig.device.plant_observation()[2]
    if t is not None:
        bridge.stimulate(t)
    rig.run(seconds)
    return rig.device.plant_observation()[2] - start, rig.device.events


def test_plant_range_matches_the_cockroach_model():
    from softsim.cockroach import VALID_AMPLITUDE_UA

    assert PLANT_CURRENT_RANGE_UA == VALID_AMPLITUDE_UA


@pytest.mark.parametrize(("channel", "sign"), [(0, -1.0), (1, 1.0)])
def test_antenna_trains_turn_the_animal_by_the_calibrated_angle(channel, sign):
    """Left antenna (channel 0): a right turn (heading decreases); right antenna: a left turn. The
    turn, against an unstimulated twin, is the model's calibrated turn angle at 100 uA (models.md 3.3,
    114.5 deg), within 10 %."""
    from softsim.cockroach import CockroachConfig

    turned, events = _heading_change(train(channel=channel, amplitude_ua=100.0))
    baseline, _ = _heading_change(None)
    expected = CockroachConfig().response_law("turn_angle", 100.0)
    assert math.degrees(expected) == pytest.approx(114.5)
    assert sign * (turned - baseline) == pytest.approx(expected, rel=0.1)
    assert any(e.kind == "plant" and e.detail.startswith(f"stimulus {channel + 1} at 100 uA") for e in events)


def test_a_current_outside_the_model_is_delivered_but_not_applied():
    turned, events = _heading_change(train(channel=0, amplitude_ua=30.0))
    baseline, _ = _heading_change(None)
    assert turned == pytest.approx(baseline, abs=1e-9)
    assert any("outside the model's 40-160 uA" in e.detail for e in events)
