"""What the arm scenes' controllers see of the arm: the measured positions, their place in the model's state,
the components the filter's error is measured on, and the conformal bound that covers them.

:data:`TIP_LAYOUT` is the tip alone (the ``arm`` model: tip position, velocity, capstan angles);
:data:`MARKER_LAYOUT` adds the markers at 1/3 and 2/3 of the arm's length (the ``arm-markers`` model,
softsim.arm.datagen.MARKER_ENTRY), as a camera tracking several fiducials sees them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.conformal import ConformalBound
from control.observer import AlphaBetaObserver
from softsim.arm import datagen as arm_datagen
from softsim.arm.kernels import TENDON_COUNT
from softsim.arm.observe import MARKER_COLUMN

__all__ = ["MARKER_LAYOUT", "TIP_LAYOUT", "ArmLayout", "tip_eps"]


@dataclass(frozen=True)
class ArmLayout:
    """The measured points of an arm model and where they are in its state and in the plant's observation."""

    robot: str
    """The registry name of the model's data (``NeuralODE.load(robot=...)``)."""
    state_dim: int
    """n, the model's state dimension."""
    position: tuple[int, ...]
    """State indices of the measured positions, point by point (x, y, z each), the tip first."""
    velocity: tuple[int, ...]
    """State indices of their velocities, in the same order."""
    obs_position: tuple[int, ...]
    """The observation's columns of the same positions."""
    groups: tuple[str, ...]
    """The conformal groups of the points (one per point), in the same order."""
    markers: tuple[float, ...] = ()
    """The plant's markers (``ArmPlant(markers=)``), fractions of the arm's length."""

    @property
    def points(self) -> int:
        """Measured points (the tip and the markers)."""
        return len(self.position) // 3

    def xy(self, point: int) -> tuple[int, int]:
        """The state indices of point ``point``'s (x, y)."""
        return self.position[3 * point], self.position[3 * point + 1]

    @property
    def error_components(self):
        """The state components the filter's one-step error is measured on: the tip's (x, y), or with markers
        one group per point (the error is then the largest point's, the one each point's bound covers)."""
        if self.points == 1:
            return self.xy(0)
        return tuple(self.xy(p) for p in range(self.points))

    @property
    def measured_xy(self) -> list[int]:
        """Where the points' (x, y) lie in the measured vector (the observer's ``compensated``)."""
        return [3 * p + c for p in range(self.points) for c in (0, 1)]

    def observer(self, settings, dt: float, delay: int = 0) -> AlphaBetaObserver:
        """The state estimate: the camera's positions with their velocities blended with the model's
        prediction (ControllerConfig gains), the stepper angles (state 6-9) as they are, and the model's
        one-step bias on the positions."""
        return AlphaBetaObserver(
            state_dim=self.state_dim,
            position=self.position,
            velocity=self.velocity,
            direct=range(6, 6 + TENDON_COUNT),
            position_gain=settings.position_gain,
            velocity_gain=settings.velocity_gain,
            offset_gain=settings.offset_gain,
            dt=dt,
            delay=delay,
        )

    def bound(self, model, horizon: int) -> np.ndarray:
        """The conformal bound eps_j on every point's (x, y) prediction error [m]: the largest over the points'
        groups (a safe set that is the minimum of 1-Lipschitz functions of the points is 1-Lipschitz in the
        largest point error). The tip's is :func:`tip_eps`."""
        if self.groups == ("tip_position",):
            return tip_eps(model, horizon)
        stored = (getattr(model, "extra", {}) or {}).get("conformal_groups") or {}
        missing = [g for g in self.groups if not stored.get(g)]
        if missing:
            raise ValueError(
                f"the checkpoint carries no conformal bound on {', '.join(missing)}; train it on "
                f"{self.robot} data with softsim train (it calibrates one per group)"
            )
        bounds = [ConformalBound.from_dict(stored[g]) for g in self.groups]
        short = [b.horizon for b in bounds if b.horizon < horizon]
        if short:
            raise ValueError(f"the checkpoint's bounds cover {min(short)} steps, the horizon is {horizon}")
        return np.max([np.asarray(b.eps[:horizon], dtype=np.float64) for b in bounds], axis=0)


TIP_LAYOUT = ArmLayout(
    robot="arm",
    state_dim=len(arm_datagen.STATE_NAMES),
    position=(0, 1, 2),
    velocity=(3, 4, 5),
    obs_position=(0, 1, 2),
    groups=("tip_position",),
)
"""The tip alone: the ``arm`` model's state (tip position 0-2, velocity 3-5, capstan angles 6-9)."""

MARKER_LAYOUT = ArmLayout(
    robot=arm_datagen.MARKER_ROBOT,
    state_dim=len(arm_datagen.STATE_NAMES) + 6 * len(arm_datagen.MARKERS),
    position=(0, 1, 2, 10, 11, 12, 16, 17, 18),
    velocity=(3, 4, 5, 13, 14, 15, 19, 20, 21),
    obs_position=(0, 1, 2, *range(MARKER_COLUMN, MARKER_COLUMN + 3 * len(arm_datagen.MARKERS))),
    groups=("tip_position", "marker_1_position", "marker_2_position"),
    markers=arm_datagen.MARKERS,
)
"""The tip and the markers at 1/3 and 2/3 of the arm's length: the ``arm-markers`` model's state (the arm's
10, then each marker's position and velocity)."""


def tip_eps(model, horizon: int) -> np.ndarray:
    """The checkpoint's conformal bound eps_j (j = 1..horizon) on the tip's (x, y) prediction error [m].

    Reads the tip-position bound training calibrates (``extra["conformal_groups"]["tip_position"]``, from
    the arm's state map), else ``extra["conformal_tip"]`` (checkpoints of softsim 0.1.2 and earlier), else
    ``extra["conformal"]``. A bound on a superset of (x, y), such as the tip position (x, y, z), bounds
    the (x, y) error too; one over the whole state (metres, metres per second and radians together) is
    refused: its norm is not a length.

    Raises:
        ValueError: if the checkpoint has no bound on components including 0 and 1, or one shorter than
            the horizon.
    """
    extra = getattr(model, "extra", {}) or {}
    candidates = [(extra.get("conformal_groups") or {}).get("tip_position"), extra.get("conformal_tip")]
    for stored in [*candidates, extra.get("conformal")]:
        if stored:
            bound = ConformalBound.from_dict(stored)
            if bound.components is not None and {0, 1} <= set(bound.components):
                break
    else:
        raise ValueError(
            "the checkpoint carries no conformal bound on the tip position; train it with `softsim train` on "
            "arm data (softsim 0.1.3 or later calibrates one), with too few held-out windows it has none"
        )
    if bound.horizon < horizon:
        raise ValueError(f"the checkpoint's tip bound covers {bound.horizon} steps, the horizon is {horizon}")
    return np.asarray(bound.eps[:horizon], dtype=np.float64)
