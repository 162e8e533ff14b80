"""What a lab measures of the cockroach, and the action it takes (DESIGN.md "Observation").

The observation is the tracked pose (x, y, heading); the action is a stimulus code and a current.
"""

from __future__ import annotations

import math

import numpy as np

from softsim.cockroach.config import VALID_AMPLITUDE_UA, Stimulus
from softsim.cockroach.model import Model, State
from softsim.spec import Spec
from softsim.tensors import is_tensor, view

OBS_SPEC = Spec(
    names=("x", "y", "heading"),
    units=("m", "m", "rad"),
    low=(-math.inf, -math.inf, -math.inf),
    high=(math.inf, math.inf, math.inf),
)
"""Observation: body position (x, y) [m] and heading [rad], counter-clockwise from +x and unwrapped
(continuous across +-pi, as a tracker that follows the animal reports it)."""

ACT_SPEC = Spec(
    names=("stimulus", "amplitude"),
    units=("1", "uA"),
    low=(float(Stimulus.NONE), VALID_AMPLITUDE_UA[0]),
    high=(float(Stimulus.FORWARD), VALID_AMPLITUDE_UA[1]),
)
"""Action: stimulus code in [0, 3] (rounded to the nearest :class:`Stimulus`: 0 none, 1 left antenna,
2 right antenna, 3 cerci) and current in [40, 160] uA (the valid range of the response model; ignored
with code 0). The protocol ranges a controller should sample within are
:data:`~softsim.cockroach.config.PROTOCOL_AMPLITUDE_UA`."""


def observe(model: Model, state: State) -> np.ndarray:
    """Observations of every world, shape (world_count, 3): x [m], y [m], heading [rad] (float64)."""
    pos = state.body_position.numpy().astype(np.float64)
    heading = state.body_heading.numpy().astype(np.float64)
    return np.column_stack([pos[:, 0], pos[:, 1], heading])


def observe_torch(model: Model, state: State):
    """:func:`observe` as a float64 torch tensor (world_count, 3) on the state's device, read from the
    state's Warp arrays in place (on CUDA no per-world data passes through the host)."""
    import torch

    pos, heading = view(state.body_position).to(torch.float64), view(state.body_heading).to(torch.float64)
    return torch.column_stack([pos[:, 0], pos[:, 1], heading])


def decode_action(u) -> tuple[np.ndarray, np.ndarray]:
    """Check actions against :data:`ACT_SPEC` and split them into codes and currents.

    Args:
        u: actions, shape (world_count, 2).

    Returns:
        (stimulus codes as int32 (world_count,), currents [uA] as float64 (world_count,)).

    Raises:
        ValueError: on a wrong shape, a non-finite value or a component outside :data:`ACT_SPEC`.
    """
    u = ACT_SPEC.check(u, "action")
    if u.ndim != 2:
        raise ValueError(f"action must have shape (world_count, 2), got {tuple(u.shape)}")
    if is_tensor(u):  # checked on its device; the codes stay float64 there, whole numbers
        return (u[:, 0] + 0.5).floor(), u[:, 1].clone()
    codes = np.floor(u[:, 0] + 0.5).astype(np.int32)  # nearest code, halves up
    return codes, u[:, 1].copy()


def lls_energy(model: Model, state: State) -> np.ndarray:
    """Mechanical energy of the legged template [J], shape (world_count,) (float64).

    E = m |c'|^2 / 2 + I theta'^2 / 2 + k (eta - eta_0)^2 / 2, the invariant of the conservative LLS
    (models.md 3.4 item 1).

    Raises:
        ValueError: for a model of the averaged template.
    """
    if model.template != "legged":
        raise ValueError("lls_energy needs a model of the legged template")
    p = model.per_world_parameters()
    s = state.numpy()
    c, theta, v, omega, f = s["body_position"], s["body_heading"], s["body_velocity"], s["yaw_rate"], s["foot_position"]
    hip = c + p["cop_offset"][:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    eta = np.linalg.norm(hip - f, axis=1)
    kinetic = 0.5 * p["mass"] * np.sum(v * v, axis=1) + 0.5 * p["inertia"] * omega * omega
    return kinetic + 0.5 * p["leg_stiffness"] * (eta - p["leg_length"]) ** 2
