"""Cyborg cockroach (Gromphadorhina portentosa): legged and averaged locomotion templates with a
stimulus-response, habituation and wandering layer (research/models.md section 3; docs/cockroach.md).

Build a model with ``Model.from_config(CockroachConfig(...), world_count=..., device=..., seed=...,
**per_world_overrides)``, step it with ``Solver.step(model, state_in, state_out, control, dt)``, or use
the batched :class:`CockroachPlant`.
"""

from softsim.cockroach.config import (
    PER_WORLD_PARAMETERS,
    PROTOCOL_AMPLITUDE_UA,
    PULSE_FREQUENCY,
    TEMPLATES,
    VALID_AMPLITUDE_UA,
    CockroachConfig,
    Stimulus,
)
from softsim.cockroach.model import Control, Model, State, sample_random_effects
from softsim.cockroach.observe import ACT_SPEC, OBS_SPEC, decode_action, lls_energy, observe
from softsim.cockroach.plant import DEFAULT_CONTROL_DT, CockroachPlant
from softsim.cockroach.solver import Solver

__all__ = [
    "ACT_SPEC",
    "DEFAULT_CONTROL_DT",
    "OBS_SPEC",
    "PER_WORLD_PARAMETERS",
    "PROTOCOL_AMPLITUDE_UA",
    "PULSE_FREQUENCY",
    "TEMPLATES",
    "VALID_AMPLITUDE_UA",
    "CockroachConfig",
    "CockroachPlant",
    "Control",
    "Model",
    "Solver",
    "State",
    "Stimulus",
    "decode_action",
    "lls_energy",
    "observe",
    "sample_random_effects",
]
