"""Closed-form reference solutions for the rod (models.md 1.7), shipped with the code like PyElastica's
analytic test systems, and the small host-side tools the validation uses."""

from __future__ import annotations

import math

import numpy as np

from softsim.arm.config import RodArmConfig

EB_BETA1 = 1.87510407
"""First root of cos(b) cosh(b) = -1 (clamped-free Euler-Bernoulli beam)."""


def arc_tip(curvature: float, length: float) -> tuple[float, float]:
    """Tip of a circular arc from a clamp: (axial, lateral) coordinates [m] for constant curvature [1/m]."""
    if abs(curvature) < 1e-12:
        return length, 0.0
    return math.sin(curvature * length) / curvature, (1.0 - math.cos(curvature * length)) / curvature


def tip_moment_for_angle(config: RodArmConfig, angle: float) -> float:
    """Tip moment [N m] that bends the rod into an arc of total angle ``angle`` [rad]: M = EI angle / L."""
    return config.bend_matrix[0] * angle / config.length


def axial_extension(config: RodArmConfig, force: float) -> float:
    """Static extension FL/EA [m] of the rod under an axial tip force [N] (exact for the discrete rod)."""
    return force * config.length / config.shear_matrix[2]


def cantilever_tip_deflection(config: RodArmConfig, load_per_length: float, *, shear: bool = True) -> float:
    """Small-deflection tip deflection [m] of a clamped-free rod under a uniform load q [N/m].

    Euler-Bernoulli q L^4 / (8 EI) plus, with ``shear``, the Timoshenko term q L^2 / (2 alpha_c G A).
    """
    length = config.length
    w = load_per_length * length**4 / (8.0 * config.bend_matrix[0])
    if shear:
        w += load_per_length * length**2 / (2.0 * config.shear_matrix[0])
    return w


def first_mode_shape(s: np.ndarray, length: float) -> np.ndarray:
    """First clamped-free Euler-Bernoulli mode shape at arc lengths ``s``, normalised to 1 at the tip."""
    b = EB_BETA1 / length
    sigma = (math.cosh(EB_BETA1) + math.cos(EB_BETA1)) / (math.sinh(EB_BETA1) + math.sin(EB_BETA1))
    phi = np.cosh(b * s) - np.cos(b * s) - sigma * (np.sinh(b * s) - np.sin(b * s))
    return phi / phi[-1]
