"""What the lab measures on the arm: the tip pose (camera), the capstan angles (stepper drivers) and, optionally,
the positions of markers along the arm (the same camera tracking more fiducials).

Observation layout, shape (world_count, 11 + 3 M) for M markers: tip position (3) and orientation (4),
capstan angles (4), then each marker's position (3), in the order the markers are given.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from softsim.arm.config import CameraConfig, RodArmConfig
from softsim.arm.kernels import TENDON_COUNT
from softsim.spec import Spec
from softsim.tensors import view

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


CAPSTAN_COLUMNS = slice(OBS_NAMES.index("capstan_angle_0"), OBS_NAMES.index("capstan_angle_0") + TENDON_COUNT)
"""Columns of the four capstan angles in an observation."""
MARKER_COLUMN = len(OBS_NAMES)
"""Column of the first marker coordinate in an observation (markers follow the 11 entries of :data:`OBS_NAMES`)."""


def check_markers(markers) -> tuple[float, ...]:
    """Return ``markers`` as a tuple of floats, each a fraction of the arm's length in (0, 1].

    Raises:
        ValueError: if ``markers`` is not a sequence of numbers, or a fraction is not finite or outside
            (0, 1]; the message names ``markers`` and the offending index.
    """
    if isinstance(markers, str | bytes) or not hasattr(markers, "__len__"):
        raise ValueError(f"markers = {markers!r} must be a sequence of fractions of the arm's length in (0, 1]")
    out = []
    for j, f in enumerate(markers):
        try:
            value = float(f)
        except (TypeError, ValueError):
            value = None
        if value is None or isinstance(f, bool | np.bool_):
            raise ValueError(f"markers[{j}] = {f!r} is not a number (a fraction of the arm's length in (0, 1])")
        if not (math.isfinite(value) and 0.0 < value <= 1.0):
            raise ValueError(
                f"markers[{j}] = {f!r} is outside (0, 1]: a marker sits at a fraction of the arm's length from "
                "the base (0 is the clamped base, which does not move; 1 is the tip)"
            )
        out.append(value)
    return tuple(out)


def marker_names(markers: Sequence[float]) -> tuple[str, ...]:
    """Observation names of the markers' positions: ``marker_1_x, marker_1_y, marker_1_z, marker_2_x, ...``."""
    return tuple(f"marker_{j}_{axis}" for j in range(1, len(check_markers(markers)) + 1) for axis in "xyz")


def obs_spec(config: RodArmConfig, markers: Sequence[float] = ()) -> Spec:
    """Observation: tip position [m] and orientation (unit quaternion, x y z w) in the lab frame, the four
    capstan angles [rad] the stepper drivers report, then the lab-frame position [m] of each marker.

    Args:
        config: the arm (sets the capstan bounds).
        markers: fractions of the arm's length in (0, 1] (see :func:`marker_positions`); only their
            number enters the spec.

    Raises:
        ValueError: on a bad ``markers`` (see :func:`check_markers`).
    """
    lim = config.capstan_angle_limit
    names = marker_names(markers)
    return Spec(
        names=OBS_NAMES + names,
        units=("m", "m", "m", "1", "1", "1", "1", *("rad",) * TENDON_COUNT, *("m",) * len(names)),
        low=(-_INF, -_INF, -_INF, -1.0, -1.0, -1.0, -1.0, *(-lim - 1.0,) * TENDON_COUNT, *(-_INF,) * len(names)),
        high=(_INF, _INF, _INF, 1.0, 1.0, 1.0, 1.0, *(lim + 1.0,) * TENDON_COUNT, *(_INF,) * len(names)),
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


def marker_positions(node_position, markers: Sequence[float]) -> np.ndarray:
    """Lab-frame positions [m] of markers along the rod, shape (world_count, M, 3).

    A marker is a material point: marker ``f`` sits at arc length ``f L`` of the undeformed rod (where a
    fiducial glued on the arm stays), i.e. at material coordinate ``s = f N`` for N elements of equal
    rest length. Each element is a straight segment between its two nodes, so the point lies on element
    ``i = floor(s)`` (``N - 1`` for the tip) at ``x_i + (s - i) (x_{i+1} - x_i)``: linear
    interpolation along the deformed arc length, which stretches with the element it sits on. A
    fraction on a node (``f N`` whole, e.g. ``f = 1``) gives that node's position exactly.

    Args:
        node_position: node positions [m], shape (world_count, N + 1, 3).
        markers: fractions of the arm's length from the base, each in (0, 1].

    Raises:
        ValueError: on a bad ``markers`` (see :func:`check_markers`).
    """
    fractions = np.asarray(check_markers(markers), dtype=np.float64)
    x = np.asarray(node_position, dtype=np.float64)
    n = x.shape[1] - 1
    s = fractions * n
    i = np.minimum(np.floor(s).astype(np.int64), n - 1)
    t = (s - i)[None, :, None]
    return (1.0 - t) * x[:, i] + t * x[:, i + 1]


def check_finite(state) -> None:
    """Raise ``FloatingPointError`` naming the worlds whose positions or capstans are not finite."""
    x = state.node_position.numpy()
    bad = ~np.isfinite(x).all(axis=(1, 2)) | ~np.isfinite(state.capstan_angle.numpy()).all(axis=1)
    if bad.any():
        _raise_not_finite(np.flatnonzero(bad).tolist())


def _raise_not_finite(worlds: list[int]):
    raise FloatingPointError(
        f"arm state is not finite in world(s) {worlds}: the simulation diverged "
        "(check dt against RodArmConfig.max_dt and the loads)"
    )


def observe(model, state, markers: Sequence[float] = ()) -> np.ndarray:
    """Noise-free observation, shape (world_count, 11 + 3 len(markers)) (see :func:`obs_spec`).

    Args:
        model: the arm's model.
        state: the state observed.
        markers: fractions of the arm's length at which marker positions are appended
            (:func:`marker_positions`); none by default.

    Raises:
        FloatingPointError: if the state holds a NaN or an infinity (the simulation diverged); the
            message names the worlds.
        ValueError: on a bad ``markers`` (see :func:`check_markers`).
    """
    check_finite(state)
    obs = np.concatenate([tip_pose(model, state), state.capstan_angle.numpy().astype(np.float64)], axis=1)
    if len(check_markers(markers)) == 0:
        return obs
    at = marker_positions(state.node_position.numpy(), markers)
    return np.concatenate([obs, at.reshape(obs.shape[0], -1)], axis=1)


def observe_torch(model, state):
    """:func:`observe` without markers, as a float64 torch tensor on the state's device.

    The tip pose and capstan angles are read from the state's Warp arrays in place (``wp.to_torch``), so on
    CUDA no per-world data passes through the host; the finiteness check reads back one flag.

    Raises:
        FloatingPointError: as :func:`observe`.
    """
    import torch

    x, q, theta = (view(a) for a in (state.node_position, state.element_orientation, state.capstan_angle))
    finite = torch.isfinite(x).flatten(1).all(dim=1) & torch.isfinite(theta).all(dim=1)
    if not bool(finite.all()):
        _raise_not_finite(torch.nonzero(~finite).flatten().tolist())
    return torch.cat([x[:, -1], q[:, -1], theta], dim=1).to(torch.float64)


class TipCamera:
    """Camera model applied to observations: Gaussian position noise and a latency of whole periods.

    The camera sees the tip pose and the markers; both are late by the same number of periods, and every
    position coordinate (tip and markers) gets independent noise of the same standard deviation. The
    capstan angles come from the stepper drivers: neither late nor noisy.

    The markers' noise comes from a stream of its own (spawned from ``seed``), so the tip's noise, and
    hence the first 11 observation entries, are the same with and without markers.

    Args:
        config: noise and latency.
        control_dt: the period at which observations are taken [s].
        world_count: number of worlds.
        seed: seed of the noise streams (same seed, same noise).
        marker_count: number of markers whose positions follow the 11 entries of :data:`OBS_NAMES`.
        window: ``(first, total)``: these worlds are worlds ``first`` to ``first + world_count - 1`` of a batch
            of ``total`` seeded ``seed``, and get those worlds' noise (each period draws the whole batch's and
            keeps their rows), so a batch split into parts sees the noise of the whole. None: the batch is
            whole.
    """

    def __init__(
        self,
        config: CameraConfig,
        *,
        control_dt: float,
        world_count: int,
        seed: int = 0,
        marker_count: int = 0,
        window: tuple[int, int] | None = None,
    ):
        if isinstance(marker_count, bool) or not isinstance(marker_count, int) or marker_count < 0:
            raise ValueError(f"marker_count = {marker_count!r} must be an integer >= 0")
        first, total = (0, world_count) if window is None else window
        if not (isinstance(first, int) and isinstance(total, int)) or first < 0 or first + world_count > total:
            need = f"0 <= first, first + {world_count} <= total"
            raise ValueError(f"window = {window!r} must be (first, total) with {need}")
        self._rows = slice(first, first + world_count)
        self._total = total
        self.config = config
        self.delay_steps = int(round(config.latency / control_dt))
        self.world_count = world_count
        self.marker_count = marker_count
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._marker_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self._queue: deque[np.ndarray] = deque()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Return the observation the camera reports now, given the true one.

        Raises:
            ValueError: if ``obs`` is not (world_count, 11 + 3 marker_count).
        """
        obs = np.array(obs, dtype=np.float64, copy=True)
        want = (self.world_count, MARKER_COLUMN + 3 * self.marker_count)
        if obs.shape != want:
            raise ValueError(f"camera observation must have shape {want}, got {obs.shape}")
        if self.config.noise_std > 0.0:
            obs[:, :3] += self._rng.normal(0.0, self.config.noise_std, size=(self._total, 3))[self._rows]
            if self.marker_count:
                obs[:, MARKER_COLUMN:] += self._marker_rng.normal(
                    0.0, self.config.noise_std, size=(self._total, 3 * self.marker_count)
                )[self._rows]
        self._queue.append(obs)
        if len(self._queue) == 1:  # at reset the camera has seen only the first frame
            for _ in range(self.delay_steps):
                self._queue.append(obs)
        reported = self._queue.popleft()
        # Steppers report their angle without delay or noise; only the camera part (tip and markers) is late.
        reported = reported.copy()
        reported[:, 7:MARKER_COLUMN] = obs[:, 7:MARKER_COLUMN]
        return reported
