"""Registers the cockroach with :mod:`softsim.datagen` (imported by ``softsim datagen cockroach``).

Episodes use the legged template of the default animal. Domain randomisation draws, per episode, the
random effects of models.md 3.3 uniformly over about +-2 sigma of their laws (the lab's animals are not
known in advance, so the range is wide): own speed 1-4 cm/s (the law itself), turn and run gains
exp(+-0.6), habituation rate 0.15 exp(+-0.6), recovery time 600 s exp(+-1), and the response
probability 0.1-0.9 (which covers non-responders at 0.1 and responders). Each world is made a responder
with that probability, so the drawn value is the animal's effective per-stimulus probability. The other
random effects (latency, wrong-way turns, walk/stop bouts, heading noise) come from the plant seed.

The generic excitation of :func:`softsim.datagen.excitation` drives the stimulus code as a continuous
signal in [0, 3], which the plant rounds to the nearest code; with a 0.5 s control period this stimulates
in most periods, so the animals of long episodes end up habituated (g near g_min).
"""

from __future__ import annotations

import math

import numpy as np

from softsim.cockroach.config import CockroachConfig
from softsim.cockroach.observe import ACT_SPEC, OBS_SPEC
from softsim.cockroach.plant import DEFAULT_CONTROL_DT, CockroachPlant
from softsim.datagen import RobotEntry, register_robot

_CONFIG = CockroachConfig()

PARAMETER_RANGES = {
    "base_speed": _CONFIG.base_speed_range,
    "turn_gain": (math.exp(-2 * _CONFIG.gain_log_std), math.exp(2 * _CONFIG.gain_log_std)),
    "run_gain": (math.exp(-2 * _CONFIG.gain_log_std), math.exp(2 * _CONFIG.gain_log_std)),
    "habituation_rate": (
        _CONFIG.habituation_rate * math.exp(-2 * _CONFIG.habituation_rate_log_std),
        _CONFIG.habituation_rate * math.exp(2 * _CONFIG.habituation_rate_log_std),
    ),
    "recovery_time": (
        _CONFIG.recovery_time * math.exp(-2 * _CONFIG.recovery_time_log_std),
        _CONFIG.recovery_time * math.exp(2 * _CONFIG.recovery_time_log_std),
    ),
    "response_probability": (_CONFIG.nonresponder_probability, 0.9),
}
"""Domain-randomisation ranges, name -> (low, high) in the units of
:data:`~softsim.cockroach.config.PER_WORLD_PARAMETERS`."""


def make_plant(world_count: int, parameters: dict, seed: int, device: str | None) -> CockroachPlant:
    """A legged plant of ``world_count`` responders with the drawn per-world ``parameters``."""
    overrides = {name: np.asarray(value, dtype=np.float64) for name, value in parameters.items()}
    return CockroachPlant(
        _CONFIG,
        world_count=world_count,
        device=device,
        seed=int(seed),
        control_dt=DEFAULT_CONTROL_DT,
        responder=1.0,
        **overrides,
    )


ENTRY = RobotEntry(
    name="cockroach",
    obs_spec=OBS_SPEC,
    act_spec=ACT_SPEC,
    control_dt=DEFAULT_CONTROL_DT,
    parameter_ranges=PARAMETER_RANGES,
    make_plant=make_plant,
)
"""The registry entry of the cockroach."""

register_robot(ENTRY)
