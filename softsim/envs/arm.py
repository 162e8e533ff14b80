"""The arm's reaching task: the tip reaches a random target in the workspace (``softsim/Arm-v0``).

Observation (14 components, float64): the arm's 11 (:func:`softsim.arm.observe.obs_spec`: tip position
[m] 0-2, tip quaternion x y z w 3-6, capstan angles [rad] 7-10), then the target position [m] 11-13, lab
frame. Action: the four capstan angle commands [rad] within +-``capstan_angle_limit`` (2 pi by default),
the arm plant's own action spec.

Targets. The arm hangs from its base; a tendon pull bends it into a near-circular arc. A target is the tip
of a circular arc of the arm's rest length (the base-to-tip distance of the hanging arm at rest, 298.3 mm
for the default arm) whose lateral displacement from the rest tip is drawn uniformly over a disc of
radius ``target_radius`` (50 mm by default) in the plane normal to the hanging arm, in a uniformly drawn
direction. On the default arm the tip held by an antagonistic pull (one capstan at +a, the opposite one at
-a, after 2 s) lies 0.02 mm, 0.16 mm and 1.8 mm above this surface at 18.6, 33.1 and 55.6 mm sideways
(a = 0.25, 0.5 and 1 rad; the pulled tendons shorten the arm a little), so every target of the default
50 mm disc lies within 2 mm of a tip position the arm holds, well inside the 5 mm tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from softsim.arm.config import RodArmConfig
from softsim.arm.datagen import CONTROL_DT
from softsim.arm.plant import ArmPlant
from softsim.envs.core import SoftsimEnv, SoftsimVectorEnv, metadata
from softsim.envs.render import circle, finish_axes
from softsim.envs.task import Task
from softsim.params import check_nonnegative, check_positive
from softsim.spec import Spec
from softsim.tensors import host

_INF = math.inf


def arc_parameter(lateral: np.ndarray, length: float) -> np.ndarray:
    """Bend angle theta [rad] of a circular arc of ``length`` [m] whose tip lies ``lateral`` [m] sideways.

    Solves ``length (1 - cos theta) / theta = lateral`` by bisection on [0, 2] rad, where the left side
    grows monotonically (to 0.708 ``length``).

    Raises:
        ValueError: if a lateral displacement is negative or beyond 0.7 ``length``.
    """
    lateral = np.asarray(lateral, dtype=np.float64)
    if (lateral < 0.0).any() or (lateral > 0.7 * length).any():
        raise ValueError(f"lateral displacements must lie in [0, {0.7 * length}] m for an arc of {length} m")
    low, high = np.zeros_like(lateral), np.full_like(lateral, 2.0)
    for _ in range(60):  # 2 / 2^60 rad: far below float64 resolution of the tip
        mid = 0.5 * (low + high)
        half = 0.5 * mid
        reach = length * half * np.sinc(half / np.pi) ** 2  # (1 - cos theta) / theta = s sinc(s)^2, s = theta / 2
        below = reach < lateral
        low, high = np.where(below, mid, low), np.where(below, high, mid)
    return 0.5 * (low + high)


class ArmReach(Task):
    """Reach a target with the arm's tip.

    Reward per step: ``-(|tip - target| + action_cost * sum(u_k^2))``, the tip's distance to the target [m]
    plus ``action_cost`` [m/rad^2] times the squared capstan commands [rad^2] (1e-4 by default: 0.2 mm
    for a 1 rad command on two capstans, 16 mm at the full 2 pi stroke on all four). Terminated when the
    distance is below ``tolerance``; truncated after ``time_limit``. Info: ``distance`` [m].

    The camera is perfect (no noise, no latency) and every world is the default arm of ``config``; the
    episode's randomness is the target alone.

    Args:
        world_count: number of worlds.
        device: Warp device.
        time_limit: episode length [s].
        tolerance: tip distance [m] that ends the episode as reached.
        target_radius: radius [m] of the disc of lateral target displacements (see the module docstring),
            at most half the arm's rest length.
        action_cost: weight [m/rad^2] of the squared commands in the reward.
        config: the arm (``RodArmConfig()`` by default).
        array_backend: ``"numpy"`` or ``"torch"`` (see :class:`softsim.envs.task.Task`).

    Raises:
        ValueError: on a bad option.
    """

    name = "arm-reach"

    def __init__(
        self,
        world_count: int,
        *,
        device: str | None = None,
        time_limit: float = 2.0,
        tolerance: float = 0.005,
        target_radius: float = 0.05,
        action_cost: float = 1.0e-4,
        config: RodArmConfig | None = None,
        array_backend: str = "numpy",
    ):
        self.config = config if config is not None else RodArmConfig()
        self.tolerance = check_positive("tolerance", tolerance, "m")
        self.target_radius = check_positive("target_radius", target_radius, "m")
        self.action_cost = check_nonnegative("action_cost", action_cost, "m/rad^2")
        self.task_spec = Spec(
            names=("target_x", "target_y", "target_z"), units=("m",) * 3, low=(-_INF,) * 3, high=(_INF,) * 3
        )
        super().__init__(world_count, device=device, time_limit=time_limit, array_backend=array_backend)
        base = np.asarray(self.config.base_position, dtype=np.float64)
        rest = host(self._start_obs[0, :3])
        self.rest_length = float(np.linalg.norm(rest - base))
        """Base-to-tip distance of the arm hanging at rest [m]."""
        if self.target_radius > 0.5 * self.rest_length:
            raise ValueError(
                f"target_radius = {target_radius!r} m is outside the allowed range (0, {0.5 * self.rest_length}] m "
                "(half the arm's rest length)"
            )
        self._base = base
        self._axis = (rest - base) / self.rest_length
        helper = np.array([1.0, 0.0, 0.0]) if abs(self._axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = helper - np.dot(helper, self._axis) * self._axis
        self._e1 = e1 / np.linalg.norm(e1)
        self._e2 = np.cross(self._axis, self._e1)
        self.target = self.zeros(self.world_count, 3)
        """Target position of every world [m], lab frame."""

    def _build_plant(self) -> ArmPlant:
        return ArmPlant(self.config, world_count=self.world_count, device=self.device, control_dt=CONTROL_DT)

    def _plant_state(self):
        return self.plant.state

    def _after_restore(self, worlds) -> None:
        # ArmPlant keeps the last true tip for its plausibility check (max_tip_speed); a restarted world's
        # must be its start tip (the camera is perfect, so the observed tip is the true one).
        self.plant.restart_tips(worlds, self._start_obs[worlds, :3])

    def _draw(self, worlds, rngs: Sequence[np.random.Generator]) -> None:
        draws = np.array([rng.random(2) for rng in rngs]).reshape(len(worlds), 2)
        lateral = self.target_radius * np.sqrt(draws[:, 0])  # uniform over the disc's area
        direction = 2.0 * np.pi * draws[:, 1]
        theta = arc_parameter(lateral, self.rest_length)
        along = self.rest_length * np.sinc(theta / np.pi)  # length sin(theta) / theta
        sideways = np.cos(direction)[:, None] * self._e1 + np.sin(direction)[:, None] * self._e2
        self.target[worlds] = self.asarray(self._base + along[:, None] * self._axis + lateral[:, None] * sideways)

    def _begin(self, worlds) -> None:
        pass  # the reward needs no per-episode state beyond the target

    def _task_obs(self):
        return self._copy(self.target)

    def distance(self):
        """Tip-to-target distance of every world [m] (an array of the task's kind)."""
        return self.xp.linalg.norm(self.robot_obs[:, :3] - self.target, axis=1)

    def _score(self, actions):
        distance = self.distance()
        reward = -(distance + self.action_cost * (actions * actions).sum(axis=1))
        return reward, distance < self.tolerance, {"distance": distance}

    def draw_top(self, ax) -> None:
        nodes = self.plant.node_positions()[0]
        rest = host(self._start_obs[0, :2])
        circle(ax, rest, self.target_radius, color="0.7", linestyle="--", linewidth=0.8)
        trail = np.array(self.trail)
        ax.plot(trail[:, 0], trail[:, 1], color="tab:orange", linewidth=0.8)
        ax.plot(nodes[:, 0], nodes[:, 1], color="0.3", linewidth=2.0)
        ax.plot(*self._base[:2], marker="s", color="0.3")
        ax.plot(*nodes[-1, :2], marker="o", color="tab:blue")
        target = host(self.target[0])
        circle(ax, target[:2], self.tolerance, color="tab:green")
        ax.plot(*target[:2], marker="+", color="tab:green")
        span = 1.3 * self.target_radius
        ax.set_xlim(rest[0] - span, rest[0] + span)
        ax.set_ylim(rest[1] - span, rest[1] + span)
        t = int(self.elapsed[0]) * self.control_dt
        finish_axes(ax, f"arm-reach, world 0\nt = {t:.2f} s, distance {1e3 * float(self.distance()[0]):.1f} mm")

    def make_recorder(self, path: Path):
        from softsim.viz import ArmRecorder

        return ArmRecorder(path, app_id="softsim_arm_reach", series={"distance": ["distance [m]"]})

    def log_frame(self, recorder, frame: int, time: float) -> None:
        tension = self.plant.state.tendon_tension.numpy()[0]
        recorder.log_arm(frame, time, self.plant.node_positions()[0], tension)
        recorder.log_points("target", [host(self.target[0])], radius=self.tolerance, color=[60, 180, 75])
        recorder.log_scalars("distance", float(self.distance()[0]))


class ArmReachVectorEnv(SoftsimVectorEnv):
    """``softsim/Arm-v0`` as a vector env: :class:`ArmReach` over ``num_envs`` worlds of one batched plant.

    See :class:`softsim.envs.core.SoftsimVectorEnv` for the arguments; ``**task_options`` are
    :class:`ArmReach`'s (``time_limit``, ``tolerance``, ``target_radius``, ``action_cost``, ``config``).
    """

    task_class = ArmReach
    metadata = metadata(CONTROL_DT, vector=True)


class ArmReachEnv(SoftsimEnv):
    """``softsim/Arm-v0`` as a one-world env (see :class:`softsim.envs.core.SoftsimEnv` and :class:`ArmReach`)."""

    task_class = ArmReach
    metadata = metadata(CONTROL_DT, vector=False)
