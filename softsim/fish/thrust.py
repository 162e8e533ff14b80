"""Thrust of the fish from recorded kinematics: Lighthill's elongated-body estimate and the model's parts.

Used by the tethered-thrust check (tests/softsim/test_fish_thrust.py, benchmarks/fish_thrust.py,
docs/fish.md): from the body kinematics of a run (:func:`softsim.fish.body_kinematics` per recorded
instant, stacked along axis 1) and the mount's force, the mean thrust along the held heading, Lighthill's
small-amplitude estimate ``(m/2) mean(h_t^2)`` at the trailing edge, and the model's trailing-edge term and
resistive (crossflow and skin-friction) force recomputed from the same kinematics at the solver's Gauss
points.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GAUSS", "perp", "point_velocity", "thrust_parts"]

GAUSS = ((-math.sqrt(0.6), 5.0 / 9.0), (0.0, 8.0 / 9.0), (math.sqrt(0.6), 5.0 / 9.0))
"""Gauss-Legendre points and weights on [-1, 1], the solver's three per link."""


def perp(v: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 2) by +90 degrees."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def point_velocity(body: dict, k: int, point: np.ndarray) -> np.ndarray:
    """Velocity [m/s] of points of link k (rigid-body motion about its centroid)."""
    centroid = body["link_centroids"][:, :, k]
    return body["link_velocities"][:, :, k] + body["link_rates"][:, :, k, None] * perp(point - centroid)


def thrust_parts(model, body: dict, heading: np.ndarray) -> dict:
    """Per-world means over the recorded instants, along the heading ``heading`` (W,) [rad].

    Args:
        model: the fish model the run used (its parameters and geometry).
        body: the run's kinematics, arrays (W, T, ...), with ``"force"`` (W, T, 3): the mount's force.
        heading: the held heading of each world [rad].

    Returns:
        ``thrust`` (minus the mean mount force along the heading) [N], ``lighthill`` [N], ``te_term`` [N],
        ``resistive`` [N], ``te_amplitude`` (half the peak-to-peak lateral trailing-edge excursion) [m],
        ``mean_lateral`` (the mean mount force across the heading) [N], and per instant ``fin_angle`` (W, T)
        [rad].
    """
    ahead = np.stack([np.cos(heading), np.sin(heading)], axis=-1)[:, None, :]
    lateral = perp(ahead)
    p = model.parameters
    rho = p["fluid_density"][:, None]
    m_te = 0.25 * math.pi * rho * model.fin_span**2 * p["added_mass_coefficient"][:, None]

    trailing_edge = body["body_points"][:, :, 4]
    v_te = point_velocity(body, 3, trailing_edge)
    h_t = (v_te * lateral).sum(-1)
    fin_angle = body["link_angles"][:, :, 3]
    t_fin = np.stack([np.cos(fin_angle), np.sin(fin_angle)], axis=-1)
    n_fin = perp(t_fin)
    u, w = (v_te * t_fin).sum(-1), (v_te * n_fin).sum(-1)
    te_force = 0.5 * m_te[..., None] * (w**2)[..., None] * t_fin - (m_te * u * w)[..., None] * n_fin

    lengths = model.link_length.numpy().astype(np.float64)
    depths = model.link_depth.numpy().astype(np.float64)
    perimeters = model.link_perimeter.numpy().astype(np.float64)
    resistive = np.zeros_like(h_t)
    for k in range(4):
        t_k = np.stack([np.cos(body["link_angles"][:, :, k]), np.sin(body["link_angles"][:, :, k])], axis=-1)
        n_k = perp(t_k)
        for xi, weight in GAUSS:
            sigma, ds = 0.5 * lengths[k] * (1.0 + xi), 0.5 * lengths[k] * weight
            v = point_velocity(body, k, body["body_points"][:, :, k] - sigma * t_k)
            u_k, w_k = (v * t_k).sum(-1), (v * n_k).sum(-1)
            f_n = -0.5 * rho * p["crossflow_coefficient"][:, None] * depths[k] * np.abs(w_k) * w_k
            f_t = -0.5 * rho * p["skin_friction_coefficient"][:, None] * perimeters[k] * np.abs(u_k) * u_k
            resistive += ds * ((f_n[..., None] * n_k + f_t[..., None] * t_k) * ahead).sum(-1)

    force = body["force"][..., :2]
    return {
        "thrust": -(force * ahead).sum(-1).mean(axis=1),
        "lighthill": 0.5 * m_te[:, 0] * (h_t**2).mean(axis=1),
        "te_term": (te_force * ahead).sum(-1).mean(axis=1),
        "resistive": resistive.mean(axis=1),
        "te_amplitude": 0.5 * np.ptp((trailing_edge * lateral).sum(-1), axis=1),
        "mean_lateral": (force * lateral).sum(-1).mean(axis=1),
        "fin_angle": fin_angle,
    }
