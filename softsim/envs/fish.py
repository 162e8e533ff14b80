"""The fish's waypoint task: swim through a sequence of random waypoints in the tank (``softsim/Fish-v0``).

Observation (12 components, float64): the fish's 9 (:data:`softsim.fish.observe.OBS_SPEC`: head-centre x,
y [m] 0-1, heading [rad] 2, forward speed [m/s] 3, yaw rate [rad/s] 4, IMU yaw [rad], gyro z [rad/s],
acceleration x, y [m/s^2] 5-8), then the current waypoint x, y [m] 9-10 and the number of waypoints
still to reach 11 (0 once the last is reached). Action: the gait (amplitude [rad], frequency [Hz], bias
[rad]) of :data:`softsim.fish.observe.ACT_SPEC`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from softsim.envs.core import SoftsimEnv, SoftsimVectorEnv, metadata
from softsim.envs.render import PlanarRecorder, circle, finish_axes
from softsim.envs.task import Task
from softsim.fish.config import FishConfig
from softsim.fish.observe import body_kinematics
from softsim.fish.plant import DEFAULT_CONTROL_DT, FishPlant
from softsim.params import check_nonnegative, check_positive
from softsim.spec import Spec
from softsim.tensors import host


class FishWaypoints(Task):
    """Swim the head centre through ``waypoint_count`` waypoints, one after the other.

    Each episode draws its waypoints uniformly over the tank less ``wall_margin`` on every side; the fish
    starts at ``config.initial_pose`` (the tank's centre, heading +x, by default). A waypoint is reached
    when the head centre comes within ``waypoint_radius`` of it; the next one becomes current.

    Reward per step: the decrease of the distance [m] to the waypoint current at the start of the step,
    plus ``waypoint_bonus`` when that waypoint is reached. Terminated when the last waypoint is reached;
    truncated after ``time_limit``. Info: ``distance`` [m] to the current waypoint at the end of the step
    (before switching) and ``waypoints_reached``.

    Args:
        world_count: number of worlds.
        device: Warp device.
        time_limit: episode length [s].
        waypoint_count: waypoints per episode.
        waypoint_radius: reach radius [m] (0.15 m: a third of the 0.45 m default fish).
        wall_margin: clearance [m] of the waypoints from the tank walls.
        waypoint_bonus: reward for each waypoint reached [m of progress].
        config: the fish and its tank (``FishConfig()``, a 4 m x 2 m tank, by default); it needs tank walls
            and no IMU noise (the plant's noise streams would not follow the env's seeds).
        array_backend: ``"numpy"`` or ``"torch"`` (see :class:`softsim.envs.task.Task`).

    Raises:
        ValueError: on a bad option, open water, IMU noise, or a margin that leaves no room.
    """

    name = "fish-waypoints"

    def __init__(
        self,
        world_count: int,
        *,
        device: str | None = None,
        time_limit: float = 60.0,
        waypoint_count: int = 3,
        waypoint_radius: float = 0.15,
        wall_margin: float = 0.3,
        waypoint_bonus: float = 1.0,
        config: FishConfig | None = None,
        array_backend: str = "numpy",
    ):
        self.config = config if config is not None else FishConfig()
        if self.config.tank_bounds is None:
            raise ValueError("the waypoint task needs a tank: FishConfig.tank_bounds must not be None")
        if self.config.imu_noise:
            raise ValueError("FishConfig.imu_noise must be False: the env's seeds do not reach the plant's noise")
        if isinstance(waypoint_count, bool) or not isinstance(waypoint_count, int | np.integer) or waypoint_count < 1:
            raise ValueError(f"waypoint_count = {waypoint_count!r} must be an integer >= 1")
        self.waypoint_count = int(waypoint_count)
        self.waypoint_radius = check_positive("waypoint_radius", waypoint_radius, "m")
        self.wall_margin = check_nonnegative("wall_margin", wall_margin, "m")
        self.waypoint_bonus = check_nonnegative("waypoint_bonus", waypoint_bonus, "m")
        x0, x1, y0, y1 = (float(v) for v in self.config.tank_bounds)
        if 2.0 * self.wall_margin >= min(x1 - x0, y1 - y0):
            raise ValueError(f"wall_margin = {wall_margin!r} m leaves no room in the tank {self.config.tank_bounds}")
        self._draw_low = np.array([x0 + self.wall_margin, y0 + self.wall_margin])
        self._draw_high = np.array([x1 - self.wall_margin, y1 - self.wall_margin])
        self.task_spec = Spec(
            names=("waypoint_x", "waypoint_y", "waypoints_left"),
            units=("m", "m", "1"),
            low=(x0, y0, 0.0),
            high=(x1, y1, float(self.waypoint_count)),
        )
        super().__init__(world_count, device=device, time_limit=time_limit, array_backend=array_backend)
        self.waypoints = self.zeros(self.world_count, self.waypoint_count, 2)
        """Waypoints of every world [m], shape (world_count, waypoint_count, 2)."""
        self.reached = self.zeros(self.world_count, dtype="int64")
        """Waypoints reached in the current episode."""
        self._distance = self.zeros(self.world_count)
        self._worlds = self.index(np.arange(self.world_count))

    def _build_plant(self) -> FishPlant:
        return FishPlant(self.config, world_count=self.world_count, device=self.device, control_dt=DEFAULT_CONTROL_DT)

    def _plant_state(self):
        return self.plant.state

    def _draw(self, worlds, rngs: Sequence[np.random.Generator]) -> None:
        draws = [rng.uniform(self._draw_low, self._draw_high, size=(self.waypoint_count, 2)) for rng in rngs]
        self.waypoints[worlds] = self.asarray(np.reshape(draws, (len(worlds), self.waypoint_count, 2)))

    def _current(self):
        """The current waypoint of every world (the last one once all are reached), shape (world_count, 2)."""
        return self.waypoints[self._worlds, self.reached.clip(max=self.waypoint_count - 1)]

    def _begin(self, worlds) -> None:
        self.reached[worlds] = 0
        self._distance[worlds] = self.xp.linalg.norm(self.robot_obs[worlds, :2] - self.waypoints[worlds, 0], axis=1)

    def _task_obs(self):
        left = self.waypoint_count - self.reached
        return self.xp.column_stack([self._current(), left])  # promoted to float64

    def _score(self, actions):
        xp = self.xp
        active = self.reached < self.waypoint_count
        distance = xp.linalg.norm(self.robot_obs[:, :2] - self._current(), axis=1)
        hit = active & (distance < self.waypoint_radius)
        reward = xp.where(active, self._distance - distance, 0.0) + self.waypoint_bonus * self.as_float(hit)
        self.reached += hit
        self._distance = xp.linalg.norm(self.robot_obs[:, :2] - self._current(), axis=1)
        info = {"distance": distance, "waypoints_reached": self._copy(self.reached)}
        return reward, self.reached >= self.waypoint_count, info

    def _body(self) -> np.ndarray:
        """World 0's body outline: nose, servo joint, joint 1, joint 2, trailing edge [m], shape (5, 2)."""
        return body_kinematics(self.plant.model, self.plant.state)["body_points"][0]

    def draw_top(self, ax) -> None:
        x0, x1, y0, y1 = self.config.tank_bounds
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.3", linewidth=1.0)
        reached = int(self.reached[0])
        for k, point in enumerate(host(self.waypoints[0])):
            color = "0.6" if k < reached else ("tab:green" if k == reached else "tab:blue")
            ax.plot(*point, marker="x", color=color)
            ax.annotate(str(k + 1), point, textcoords="offset points", xytext=(4, 4), fontsize=7, color=color)
        if reached < self.waypoint_count:
            circle(ax, host(self._current()[0]), self.waypoint_radius, color="tab:green", linewidth=0.8)
        trail = np.array(self.trail)
        ax.plot(trail[:, 0], trail[:, 1], color="tab:orange", linewidth=0.8)
        body = self._body()
        ax.plot(body[:, 0], body[:, 1], color="tab:blue", linewidth=2.0)
        pad = 0.1
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        t = int(self.elapsed[0]) * self.control_dt
        finish_axes(ax, f"fish-waypoints, world 0\nt = {t:.1f} s, {reached}/{self.waypoint_count} reached")

    def make_recorder(self, path: Path) -> PlanarRecorder:
        recorder = PlanarRecorder(path, app_id="softsim_fish_waypoints")
        x0, x1, y0, y1 = self.config.tank_bounds
        tank = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
        recorder.lines("tank", [tank], color=[120, 120, 120], radius=0.01, static=True)
        return recorder

    def log_frame(self, recorder: PlanarRecorder, frame: int, time: float) -> None:
        recorder.set_time(frame, time)
        recorder.lines("fish/body", [self._body()], color=[31, 119, 180], radius=0.012)
        recorder.lines("fish/trail", [np.array(self.trail)], color=[255, 127, 14], radius=0.004)
        current, fish = host(self._current()[0]), host(self.robot_obs[0, :2])
        recorder.points("waypoints", host(self.waypoints[0]), color=[31, 119, 180], radius=0.03)
        recorder.points("waypoint", current, color=[60, 180, 75], radius=self.waypoint_radius)
        distance = float(np.linalg.norm(fish - current))
        recorder.scalars("distance", distance)


class FishWaypointVectorEnv(SoftsimVectorEnv):
    """``softsim/Fish-v0`` as a vector env: :class:`FishWaypoints` over ``num_envs`` worlds of one plant.

    See :class:`softsim.envs.core.SoftsimVectorEnv` for the arguments; ``**task_options`` are
    :class:`FishWaypoints`'s.
    """

    task_class = FishWaypoints
    metadata = metadata(DEFAULT_CONTROL_DT, vector=True)


class FishWaypointEnv(SoftsimEnv):
    """``softsim/Fish-v0`` as a one-world env (see :class:`softsim.envs.core.SoftsimEnv`, :class:`FishWaypoints`)."""

    task_class = FishWaypoints
    metadata = metadata(DEFAULT_CONTROL_DT, vector=False)
