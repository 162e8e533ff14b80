"""Registers the cockroach with :mod:`softsim.datagen` (imported by ``softsim datagen cockroach``).

Episodes use the legged template of the default animal. Domain randomisation draws, per episode, the
random effects of models.md 3.3 uniformly over about +-2 sigma of their laws (the lab's animals are not
known in advance, so the range is wide): own speed 1-4 cm/s (the law itself), turn and run gains
exp(+-0.6), habituation rate 0.15 exp(+-0.6), recovery time 600 s exp(+-1), and the response
probability 0.1-0.9 (which covers non-responders at 0.1 and responders). Each world is made a responder
with that probability, so the drawn value is the animal's effective per-stimulus probability. The other
random effects (latency, wrong-way turns, walk/stop bouts, heading noise) come from the plant seed.

Inputs are sparse stimulus trains, as in the lab's protocol, rather than the generic smooth excitation
(which would stimulate in most 0.5 s periods and leave every animal habituated): in each period a train
starts with a probability each episode draws from ``STIMULUS_RATE`` (mean intervals of 2-25 s), of a
uniformly drawn kind
(left, right, forward) and an amplitude uniform in that kind's protocol range (turns 80-110 uA, forward
40-160 uA); the other periods carry no stimulus. The amplitude of a no-stimulus period is the protocol's
lowest current, which the plant ignores.

A model learns from the state map :data:`softsim.cockroach.history.STATE_MAP`: pose, speed and yaw rate, with
the stimulation history as its inputs.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from softsim.cockroach.config import PROTOCOL_AMPLITUDE_UA, CockroachConfig, Stimulus
from softsim.cockroach.history import STATE_MAP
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


def make_plant(
    world_count: int, parameters: dict, seed: int, device: str | None, *, config: CockroachConfig = _CONFIG
) -> CockroachPlant:
    """A legged plant of ``world_count`` responders with the drawn per-world ``parameters`` (of ``config``, the
    default animal's unless calibrated)."""
    overrides = {name: np.asarray(value, dtype=np.float64) for name, value in parameters.items()}
    return CockroachPlant(
        config,
        world_count=world_count,
        device=device,
        seed=int(seed),
        control_dt=DEFAULT_CONTROL_DT,
        responder=1.0,
        **overrides,
    )


STIMULUS_RATE = (0.02, 0.25)
"""Range of the per-episode chance that a train starts in a control period (0.5 s): each episode draws its
rate uniformly from it, one train every 2-25 s on average, so that the store holds rested animals and
animals habituated by stimulation as frequent as a closed loop's. [guess]"""


def stimulus_protocol(rng: np.random.Generator, step_count: int) -> np.ndarray:
    """Sparse random stimulus trains, shape (step_count, 2): (stimulus code, amplitude [uA])."""
    rate = rng.uniform(*STIMULUS_RATE)
    codes = np.where(
        rng.random(step_count) < rate,
        rng.integers(int(Stimulus.LEFT), int(Stimulus.FORWARD) + 1, size=step_count),
        int(Stimulus.NONE),
    )
    turn, forward = PROTOCOL_AMPLITUDE_UA[Stimulus.LEFT], PROTOCOL_AMPLITUDE_UA[Stimulus.FORWARD]
    low = np.where(codes == int(Stimulus.FORWARD), forward[0], turn[0])
    high = np.where(codes == int(Stimulus.FORWARD), forward[1], turn[1])
    amplitude = np.where(codes == int(Stimulus.NONE), float(ACT_SPEC.low[1]), rng.uniform(low, high))
    return np.stack([codes.astype(np.float64), amplitude], axis=1)


CALIBRATED_SPREAD = 0.1
"""Domain randomisation around calibrated parameters (:func:`calibrated_entry`): relative half-width of the
uniform range of each fitted per-animal parameter [choice: as the fish's]."""


def calibrated_entry(parameters: dict) -> RobotEntry:
    """The cockroach's entry around parameters fitted by ``softsim calibrate cockroach`` (every name of
    ``softsim.cockroach.calibrate.SEARCHED``): each per-animal one drawn within :data:`CALIBRATED_SPREAD` of its
    fitted value (the response probability's range ends at 1, a probability's end), the config's (stop bout,
    heading noise) as fitted; the recovery time keeps :data:`PARAMETER_RANGES`.

    Raises:
        ValueError: a parameter is missing or not a finite number > 0, a probability above 1, or the config
            refuses a value (named).
    """
    from softsim.cockroach.calibrate import CONFIG_PARAMETERS, PARAMETERS

    values = {}
    for name in (*PARAMETERS, *CONFIG_PARAMETERS):
        v = parameters.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"calibrated parameter {name} = {v!r} must be a finite number > 0")
        values[name] = float(v)
    if values["response_probability"] > 1.0:
        raise ValueError(f"calibrated parameter response_probability = {values['response_probability']!r} must be <= 1")
    ranges = dict(PARAMETER_RANGES)
    for name in PARAMETERS:
        v = values[name]
        ranges[name] = ((1 - CALIBRATED_SPREAD) * v, (1 + CALIBRATED_SPREAD) * v)
    low, high = ranges["response_probability"]
    ranges["response_probability"] = (low, min(high, 1.0))
    config = dataclasses.replace(_CONFIG, **{n: values[n] for n in CONFIG_PARAMETERS})
    return dataclasses.replace(ENTRY, parameter_ranges=ranges, make_plant=functools.partial(make_plant, config=config))


ENTRY = RobotEntry(
    name="cockroach",
    obs_spec=OBS_SPEC,
    act_spec=ACT_SPEC,
    control_dt=DEFAULT_CONTROL_DT,
    parameter_ranges=PARAMETER_RANGES,
    make_plant=make_plant,
    make_excitation=stimulus_protocol,
    state_map=STATE_MAP,
    calibrated=calibrated_entry,
)
"""The registry entry of the cockroach."""

register_robot(ENTRY)
