"""Host-side diagnostics of the rod: energy (float64, from a state) and running to static equilibrium."""

from __future__ import annotations

import numpy as np

from softsim.arm.model import Control, Model, State


def _rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Material components of lab vectors v (..., 3) for frames q (..., 4) = (x, y, z, w)."""
    u, s = -q[..., :3], q[..., 3:4]
    uv = np.sum(u * v, axis=-1, keepdims=True)
    uu = np.sum(u * u, axis=-1, keepdims=True)
    return 2.0 * uv * u + (s * s - uu) * v + 2.0 * s * np.cross(u, v)


def _rotation_vector(q: np.ndarray) -> np.ndarray:
    v, c = q[..., :3], q[..., 3:4]
    sign = np.where(c < 0.0, -1.0, 1.0)
    v, c = v * sign, c * sign
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.where(s > 1e-12, 2.0 * np.arctan2(s, c) / np.maximum(s, 1e-300), 2.0 / c)
    return v * scale


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    av, aw, bv, bw = a[..., :3], a[..., 3:4], b[..., :3], b[..., 3:4]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv), aw * bw - np.sum(av * bv, -1, keepdims=True)], -1)


def energy(model: Model, state: State) -> dict[str, np.ndarray]:
    """Kinetic, elastic, tendon and gravitational energy [J] per world, computed in float64.

    Elastic energy: sum_j 1/2 sigma_j^T S sigma_j l0_j + sum_j 1/2 (kappa_j - kappa0)^T B (...) D0_j (the
    clamp's Voronoi domain included); tendon energy: 1/2 k_t (l_k - l_free,k)^2 for taut tendons, with the
    model's T1 path length. Returns a dict of arrays of shape (world_count,) with key ``"total"`` too.
    """
    cfg, w = model.config, model.world_count
    idx = np.arange(w)

    def pw(name):
        a = model.per_world[name]
        return a[idx % a.shape[0]]

    x = state.node_position.numpy().astype(np.float64)
    v = state.node_velocity.numpy().astype(np.float64)
    q = state.element_orientation.numpy().astype(np.float64)
    om = state.element_angular_velocity.numpy().astype(np.float64)
    theta = state.capstan_angle.numpy().astype(np.float64)
    l0 = model.params.rest_length.numpy().astype(np.float64)
    d0 = model.params.rest_voronoi.numpy().astype(np.float64)
    scale = pw("youngs_modulus") / cfg.youngs_modulus
    shear = np.asarray(cfg.shear_matrix)[None] * scale[:, None]
    bend = np.asarray(cfg.bend_matrix)[None] * scale[:, None]
    rho_a = pw("density") * cfg.area
    mass = rho_a[:, None] * 0.5 * (np.concatenate([[0.0], l0]) + np.concatenate([l0, [0.0]]))[None]
    inertia = (pw("density") * cfg.second_moment)[:, None, None] * np.array([1.0, 1.0, 2.0]) * l0[None, :, None]

    d = x[:, 1:] - x[:, :-1]
    e = np.linalg.norm(d, axis=-1) / l0[None]
    # Rotational kinetic energy with the element's angular momentum J omega / e (models.md 1.2).
    kinetic = 0.5 * np.sum(mass * np.sum(v * v, -1), -1) + 0.5 * np.sum(inertia * om * om / e[..., None], axis=(1, 2))
    sigma = _rotate_inv(q, d / l0[None, :, None]) - np.array([0.0, 0.0, 1.0])
    base = np.broadcast_to(np.asarray(cfg.base_quaternion, float), (w, 1, 4))
    prev = np.concatenate([base, q[:, :-1]], axis=1)
    prev_inv = prev * np.array([-1.0, -1.0, -1.0, 1.0])
    kappa = _rotation_vector(_qmul(prev_inv, q)) / d0[None, :, None]
    elastic = 0.5 * np.sum(np.sum(sigma * sigma * shear[:, None], -1) * l0, -1)
    elastic += 0.5 * np.sum(np.sum(kappa * kappa * bend[:, None], -1) * d0, -1)

    phi = np.radians(cfg.tendon_angles)
    rho = cfg.tendon_offset * np.stack([np.cos(phi), np.sin(phi), np.zeros(4)], 1)
    e3_x_rho = np.cross(np.array([0.0, 0.0, 1.0]), rho)  # (4, 3)
    path = np.sum(l0 * (1.0 + sigma[..., 2]), -1)[:, None] - np.einsum(
        "wj,wjc,kc->wk", np.ones((w, len(d0))) * d0, kappa, e3_x_rho
    )
    k_t = pw("tendon_stiffness")
    free = (
        model.rest_path_length[idx % model.rest_path_length.shape[0], None]
        - pw("tendon_pretension")[:, None] / k_t[:, None]
        - cfg.capstan_radius * theta
        + pw("tendon_slack")
    )
    stretch = np.maximum(path - free, 0.0)
    tendon = 0.5 * np.sum(k_t[:, None] * stretch * stretch, -1)
    gravity = -np.sum(mass * (x @ np.asarray(cfg.gravity, float)), -1)
    total = kinetic + elastic + tendon + gravity
    return {"kinetic": kinetic, "elastic": elastic, "tendon": tendon, "gravity": gravity, "total": total}


def relax(
    model: Model, solver, state: State, control: Control, dt: float, *, seconds: float, chunk: int = 2000
) -> State:
    """Step ``seconds`` of simulated time from ``state`` and return the final state (a new State)."""
    a, b = state, model.state()
    steps = int(round(seconds / dt))
    done = 0
    while done < steps:
        n = min(chunk, steps - done)
        solver.step(model, a, b, control, dt, substeps=n)
        a, b = b, a
        done += n
    return a
