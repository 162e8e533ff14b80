"""Registers the tendon arm with the data-generation registry (``softsim datagen arm``).

The model state is what the lab measures, not the rod's internal state: the tip position (camera), its
backward finite-difference velocity, and the four capstan angles the stepper drivers report
(docs/learning.md). The rod's 40 frames and velocities are not observable on hardware, so a model that
needed them could not be used on the real arm.
"""

from __future__ import annotations

import numpy as np

from softsim.arm.config import RodArmConfig
from softsim.arm.kernels import TENDON_COUNT
from softsim.arm.observe import act_spec, obs_spec
from softsim.arm.plant import ArmPlant
from softsim.datagen import RobotEntry, StateMap, register_robot

CONFIG = RodArmConfig()
CONTROL_DT = 0.02
"""Control period of the arm [s] (50 Hz; the camera runs at 30-60 Hz). [guess]"""

#: Domain randomisation of the simulated arms, uniform per episode (the printed arm's equivalent
#: stiffness and damping are uncertain by tens of percent, models.md 1.4; slack grows with wear, 1.6).
PARAMETER_RANGES = {
    "youngs_modulus": (0.75 * CONFIG.youngs_modulus, 1.25 * CONFIG.youngs_modulus),
    "density": (0.9 * CONFIG.density, 1.1 * CONFIG.density),
    "damping_constant": (0.5 * CONFIG.damping_constant, 2.0 * CONFIG.damping_constant),
    "tendon_stiffness": (1.0e4, 3.0e4),
    "tendon_slack": (0.0, 3.0e-3),
}

STATE_NAMES = (
    "tip_x",
    "tip_y",
    "tip_z",
    "tip_vx",
    "tip_vy",
    "tip_vz",
    *(f"capstan_angle_{k}" for k in range(TENDON_COUNT)),
)


def arm_state(obs_seq: np.ndarray, dt: float) -> np.ndarray:
    """States (T - 1, 10) from observations (T, 11): tip position, (x_k - x_{k-1}) / dt, capstan angles."""
    tip = obs_seq[:, :3]
    velocity = np.diff(tip, axis=0) / dt
    return np.concatenate([tip[1:], velocity, obs_seq[1:, 7 : 7 + TENDON_COUNT]], axis=1)


STATE_MAP = StateMap(name="arm_tip_velocity_capstan", from_obs=arm_state, names=STATE_NAMES, lag=1)


def make_plant(world_count: int, parameters: dict, seed: int, device: str | None) -> ArmPlant:
    """A batch of arms, one per episode, with that episode's parameter draws."""
    overrides = dict(parameters)
    if "tendon_slack" in overrides:  # one draw per arm, shared by its four tendons
        overrides["tendon_slack"] = np.repeat(np.asarray(overrides["tendon_slack"])[:, None], TENDON_COUNT, axis=1)
    return ArmPlant(
        CONFIG, world_count=world_count, device=device, seed=seed, control_dt=CONTROL_DT, parameters=overrides
    )


ENTRY = RobotEntry(
    name="arm",
    obs_spec=obs_spec(CONFIG),
    act_spec=act_spec(CONFIG),
    control_dt=CONTROL_DT,
    parameter_ranges=PARAMETER_RANGES,
    make_plant=make_plant,
    act_rate_limit=CONFIG.capstan_rate_limit,
    state_map=STATE_MAP,
)
register_robot(ENTRY)
