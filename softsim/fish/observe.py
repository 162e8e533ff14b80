"""What a lab measures on the fish: tracked pose and speed, and the JY901B IMU on the head.

The IMU sits at the head centre (a [guess]); its channels are the yaw angle wrapped to [-pi, pi] (the
JY901B reports +-180 deg), the gyro z rate and the body-frame acceleration x/y (bridges.md section 1).
Gyro and accelerometer saturate at the sensor ranges, +-2000 deg/s and +-16 g, as the real sensor does.
"""

from __future__ import annotations

import math

import numpy as np

from softsim.device import warp
from softsim.fish.model import BODY_POINT_COUNT, LINK_COUNT, Model, State
from softsim.spec import Spec
from softsim.tensors import is_tensor, view

GYRO_RANGE = math.radians(2000.0)
"""JY901B gyro full scale [rad/s] (bridges.md section 1: 0x52 packet, x 2000 deg/s)."""
ACCEL_RANGE = 16.0 * 9.80665
"""JY901B accelerometer full scale [m/s^2] (bridges.md section 1: 0x51 packet, x 16 g)."""

OBS_SPEC = Spec(
    names=(
        "x",
        "y",
        "heading",
        "forward_speed",
        "yaw_rate",
        "imu_yaw",
        "imu_gyro_z",
        "imu_accel_x",
        "imu_accel_y",
    ),
    units=("m", "m", "rad", "m/s", "rad/s", "rad", "rad/s", "m/s^2", "m/s^2"),
    low=(-math.inf, -math.inf, -math.inf, -math.inf, -math.inf, -math.pi, -GYRO_RANGE, -ACCEL_RANGE, -ACCEL_RANGE),
    high=(math.inf, math.inf, math.inf, math.inf, math.inf, math.pi, GYRO_RANGE, ACCEL_RANGE, ACCEL_RANGE),
)
"""Observation: head-centre position, unwrapped heading, forward speed of the head along its heading,
yaw rate, then the IMU channels (wrapped yaw, gyro z, body-frame acceleration)."""

ACT_SPEC = Spec(
    names=("amplitude", "frequency", "bias"),
    units=("rad", "Hz", "rad"),
    low=(0.0, 0.5, -math.radians(30.0)),
    high=(math.radians(30.0), 3.0, math.radians(30.0)),
)
"""Gait inputs per control period: servo amplitude A <= 30 deg, frequency 0.5-3 Hz, bias +-30 deg
(models.md 2.3 [guess]); phi_cmd = b + A sin(psi), psi_dot = 2 pi f."""

IMU_CHANNELS = slice(5, 9)
"""Columns of the observation that come from the IMU."""


def body_kinematics(model: Model, state: State) -> dict[str, np.ndarray]:
    """World-frame kinematics of every link, computed with the solver's own kinematics on the device.

    Returns:
        dict of float64 arrays: ``body_points`` (world_count, 5, 2) nose, servo joint, joint 1, joint 2,
        trailing edge [m]; ``link_centroids`` (world_count, 4, 2) [m]; ``link_velocities``
        (world_count, 4, 2) [m/s]; ``link_angles`` (world_count, 4) [rad]; ``link_rates`` (world_count, 4)
        [rad/s].
    """
    return {name: arr.numpy().astype(np.float64) for name, arr in _body_arrays(model, state).items()}


def _body_arrays(model: Model, state: State) -> dict:
    """:func:`body_kinematics`'s quantities as Warp arrays on the model's device (float32)."""
    wp = warp()
    from softsim.fish.solver import evaluate_body

    n, dev = model.world_count, model.device
    arrays = {
        "body_points": wp.zeros((n, BODY_POINT_COUNT), dtype=wp.vec2, device=dev),
        "link_centroids": wp.zeros((n, LINK_COUNT), dtype=wp.vec2, device=dev),
        "link_velocities": wp.zeros((n, LINK_COUNT), dtype=wp.vec2, device=dev),
        "link_angles": wp.zeros((n, LINK_COUNT), dtype=float, device=dev),
        "link_rates": wp.zeros((n, LINK_COUNT), dtype=float, device=dev),
    }
    evaluate_body(model, state, *arrays.values())
    return arrays


def wrap_angle(angle):
    """Wrap angles to [-pi, pi) [rad] (a torch tensor is wrapped where it lives)."""
    if not is_tensor(angle):
        angle = np.asarray(angle, dtype=np.float64)
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def observe(model: Model, state: State, *, imu_noise: np.ndarray | None = None) -> np.ndarray:
    """Observation of every world, shape (world_count, OBS_SPEC.dim), float64.

    Args:
        model: the fish model.
        state: the state to observe.
        imu_noise: optional additive noise for the IMU channels, shape (world_count, 4) (yaw, gyro z,
            accel x, accel y), applied before the sensor's wrap and saturation; see
            :func:`sample_imu_noise`.
    """
    body = body_kinematics(model, state)
    q, qd, head_acc = (a.numpy().astype(np.float64) for a in (state.joint_q, state.joint_qd, state.head_acceleration))
    if imu_noise is not None:
        imu_noise = np.asarray(imu_noise, dtype=np.float64)
    return _assemble(np, q, qd, head_acc, body["link_centroids"][:, 0], body["link_velocities"][:, 0], imu_noise)


def observe_torch(model: Model, state: State):
    """:func:`observe` without IMU noise, as a float64 torch tensor on the state's device.

    The state and the body kinematics are read from Warp arrays on the device in place (``wp.to_torch``):
    on CUDA no per-world data passes through the host.
    """
    import torch

    body = {name: view(arr).to(torch.float64) for name, arr in _body_arrays(model, state).items()}
    q, qd, head_acc = (view(a).to(torch.float64) for a in (state.joint_q, state.joint_qd, state.head_acceleration))
    return _assemble(torch, q, qd, head_acc, body["link_centroids"][:, 0], body["link_velocities"][:, 0], None)


def _assemble(xp, q, qd, head_acc, head_pos, head_vel, imu_noise):
    """The observation from the state's joints, the head's acceleration, position and velocity (float64
    arrays of namespace ``xp``, numpy or torch)."""
    heading = q[:, 2]
    cos_h, sin_h = xp.cos(heading), xp.sin(heading)
    forward_speed = head_vel[:, 0] * cos_h + head_vel[:, 1] * sin_h
    yaw_rate = qd[:, 2]
    # Body-frame (head) acceleration: R(-heading) a. In the swim plane gravity is normal to both axes.
    acc_x = head_acc[:, 0] * cos_h + head_acc[:, 1] * sin_h
    acc_y = -head_acc[:, 0] * sin_h + head_acc[:, 1] * cos_h
    imu = xp.stack([heading, yaw_rate, acc_x, acc_y], axis=1)
    if imu_noise is not None:
        if imu_noise.shape != imu.shape:
            raise ValueError(f"imu_noise must have shape {imu.shape}, got {imu_noise.shape}")
        imu = imu + imu_noise
    imu[:, 0] = wrap_angle(imu[:, 0])
    imu[:, 1] = xp.clip(imu[:, 1], -GYRO_RANGE, GYRO_RANGE)  # sensor saturation, not input clamping
    imu[:, 2:] = xp.clip(imu[:, 2:], -ACCEL_RANGE, ACCEL_RANGE)
    return xp.column_stack([head_pos, heading, forward_speed, yaw_rate, imu])


def sample_imu_noise(config, rngs) -> np.ndarray:
    """White IMU noise, one row per world from that world's generator, shape (len(rngs), 4).

    Args:
        config: the :class:`~softsim.fish.config.FishConfig` with the noise standard deviations.
        rngs: one ``numpy.random.Generator`` per world.
    """
    std = np.array(
        [config.imu_yaw_noise_std, config.imu_gyro_noise_std, config.imu_accel_noise_std, config.imu_accel_noise_std]
    )
    return np.stack([rng.normal(0.0, 1.0, 4) * std for rng in rngs], axis=0)
