"""What the lab measures on the arm: the tip pose (camera) and the capstan angles (stepper drivers)."""

from __future__ import annotations

from collections import deque

import numpy as np

from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.kernels import TENDON_COUNT
from softsim.spec import Spec

_INF = float("inf")

OBS_NAMES = (
    "tip_x",
    "tip_y",
    "tip_z",
    "tip_qx",
    "tip_qy",
    "tip_qz",
    "tip_qw",
    *(f"capstan_angle_{k}" for k in range(TENDON_COUNT)),
)


def obs_spec(config: RodArmConfig) -> Spec:
    """Observation: tip position [m] and orientation (unit quaternion, x y z w) in the lab frame, then the
    four capstan angles [rad] the stepper drivers report."""
    lim = config.capstan_angle_limit
    return Spec(
        names=OBS_NAMES,
        units=("m", "m", "m", "1", "1", "1", "1", *("rad",) * TENDON_COUNT),
        low=(-_INF, -_INF, -_INF, -1.0, -1.0, -1.0, -1.0, *(-lim - 1.0,) * TENDON_COUNT),
        high=(_INF, _INF, _INF, 1.0, 1.0, 1.0, 1.0, *(lim + 1.0,) * TENDON_COUNT),
    )


def act_spec(config: RodArmConfig) -> Spec:
    """Action: commanded capstan angle of each tendon [rad], within +-capstan_angle_limit."""
    lim = config.capstan_angle_limit
    return Spec(
        names=tuple(f"capstan_angle_command_{k}" for k in range(TENDON_COUNT)),
        units=("rad",) * TENDON_COUNT,
        low=(-lim,) * TENDON_COUNT,
        high=(lim,) * TENDON_COUNT,
    )


def tip_pose(model, state) -> np.ndarray:
    """Exact tip pose, shape (world_count, 7): tip node position and the last element's quaternion."""
    x = state.node_position.numpy()[:, -1]
    q = state.element_orientation.numpy()[:, -1]
    return np.concatenate([x, q], axis=1).astype(np.float64)


def check_finite(state) -> None:
    """Raise ``FloatingPointError`` naming the worlds whose positions or capstans are not finite."""
    x = state.node_position.numpy()
    bad = ~np.isfinite(x).all(axis=(1, 2)) | ~np.isfinite(state.capstan_angle.numpy()).all(axis=1)
    if bad.any():
        raise FloatingPointError(
            f"arm state is not finite in world(s) {np.flatnonzero(bad).tolist()}: the simulation diverged "
            "(check dt against RodArmConfig.max_dt and the loads)"
        )


def observe(model, state) -> np.ndarray:
    """Noise-free observation, shape (world_count, 11) (see :func:`obs_spec`).

    Raises:
        FloatingPointError: if the state holds a NaN or an infinity (the simulation diverged); the
            message names the worlds.
    """
    check_finite(state)
    return np.concatenate([tip_pose(model, state), state.capstan_angle.numpy().astype(np.float64)], axis=1)


class TipCamera:
    """Camera model applied to observations: Gaussian position noise and a latency of whole periods.

    Args:
        config: noise and latency.
        control_dt: the period at which observations are taken [s].
        world_count: number of worlds.
        seed: seed of the noise stream (same seed, same noise).
    """

    def __init__(self, config: CameraConfig, *, control_dt: float, world_count: int, seed: int = 0):
        self.config = config
        self.delay_steps = int(round(config.latency / control_dt))
        self.world_count = world_count
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._queue: deque[np.ndarray] = deque()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Return the observation the camera reports now, given the true one."""
        obs = np.array(obs, dtype=np.float64, copy=True)
        if self.config.noise_std > 0.0:
            obs[:, :3] += self._rng.normal(0.0, self.config.noise_std, size=(obs.shape[0], 3))
        self._queue.append(obs)
        if len(self._queue) == 1:  # at reset the camera has seen only the first frame
            for _ in range(self.delay_steps):
                self._queue.append(obs)
        reported = self._queue.popleft()
        # Steppers report their angle without delay or noise; only the camera part is late.
        reported = reported.copy()
        reported[:, 7:] = obs[:, 7:]
        return reported
