"""FSI-lite soft robotic fish: a planar four-link multibody (rigid head, servo-driven link, two passive
spring-steel joints, caudal fin) with Lighthill's large-amplitude elongated-body reactive force, quadratic
drag, implicit added mass and penalty contact with the tank and obstacles (research/models.md section 2;
docs/fish.md).

Build a model with ``Model.from_config(FishConfig(...), world_count=..., device=..., seed=...,
**per_world_overrides)``, step it with ``Solver.step(model, state_in, state_out, control, dt, substeps)``,
or use the batched :class:`FishPlant`.
"""

from softsim.fish.config import PER_WORLD_PARAMETERS, FishConfig
from softsim.fish.model import Control, Model, State
from softsim.fish.observe import ACT_SPEC, OBS_SPEC, body_kinematics, observe, sample_imu_noise
from softsim.fish.plant import DEFAULT_CONTROL_DT, FishPlant
from softsim.fish.solver import DEFAULT_DT, Solver

__all__ = [
    "ACT_SPEC",
    "DEFAULT_CONTROL_DT",
    "DEFAULT_DT",
    "OBS_SPEC",
    "PER_WORLD_PARAMETERS",
    "Control",
    "FishConfig",
    "FishPlant",
    "Model",
    "Solver",
    "State",
    "body_kinematics",
    "observe",
    "sample_imu_noise",
]
