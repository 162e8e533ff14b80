"""The cockroach twin's plant: one animal of :class:`bridges.twins.cockroach.CockroachTwin` in its pymunk arena,
stepped by the stimulator backpack's emulated firmware (the mechanics and the response law are described in
:mod:`bridges.twins.cockroach`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridges.twins.checks import plant_substeps
from bridges.twins.cockroach import FORWARD, LEFT, CockroachTwin, _pymunk
from softsim.cockroach.observe import ACT_SPEC, OBS_SPEC

__all__ = ["CockroachTwinPlant", "TrainRecord"]


@dataclass(slots=True)
class TrainRecord:
    """One train as the twin took it."""

    time_s: float
    """Onset [s from reset]."""
    code: int
    """Stimulus code (1 left antenna, 2 right antenna, 3 cerci)."""
    current_ua: float
    gain: float
    """Gain g at the onset (before this train's habituation)."""
    responded: bool
    latency_s: float
    """Onset to response [s] (drawn for every train)."""
    direction: int
    """+1 counter-clockwise, -1 clockwise (turns), 0 for a run."""
    drive: float
    """What the response adds to its drive [rad/s or m/s]; 0 without a response."""


class CockroachTwinPlant:
    """One twin animal with the interface :class:`bridges.emulators.backpack.BackpackEmulator` steps (that of a
    one-world :class:`softsim.cockroach.CockroachPlant`): ``dt``, ``time``, ``reset() -> obs``, ``step(u) ->
    obs`` and ``observe() -> obs`` with softsim's specs (obs (1, 3): centre of mass, unwrapped heading;
    action: stimulus code, current [uA]).

    Args:
        twin: its physics and behaviour.
        seed: seeds the animal's random draws (``numpy.random.default_rng(seed)``).
        control_dt: the plant step [s]; a whole number of ``twin.dt``.

    Raises:
        ValueError: a plant step that is not a whole number of physics steps.
        ModuleNotFoundError: pymunk missing (naming the extra).
    """

    obs_spec = OBS_SPEC
    act_spec = ACT_SPEC
    world_count = 1

    def __init__(self, twin: CockroachTwin | None = None, *, seed: int = 0, control_dt: float = 0.05):
        self.twin = twin if twin is not None else CockroachTwin()
        substeps = plant_substeps(control_dt, self.twin.dt)
        self.control_dt, self.substeps, self.seed = float(control_dt), substeps, seed
        self._pymunk = _pymunk()
        self.reset()

    @property
    def dt(self) -> float:
        """The plant step [s] (the emulator steps the plant at this period)."""
        return self.control_dt

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return self._steps * self.twin.dt

    def reset(self, *, seed: int | None = None, pose=None) -> np.ndarray:
        """A fresh arena with the animal at rest, rested (trace 0), walking, no response pending.

        Args:
            seed: restart the random draws from this seed.
            pose: centre of mass and heading (x [m], y [m], heading [rad]); default ``twin.initial_pose``.

        Returns:
            The observation (1, 3).
        """
        pm, tw = self._pymunk, self.twin
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        p = np.asarray(tw.initial_pose if pose is None else pose, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"pose = {pose!r} must be three finite numbers (x [m], y [m], heading [rad])")
        space = pm.Space()
        space.gravity, space.damping, space.collision_slop = (0.0, 0.0), 1.0, 2e-4
        body = pm.Body(tw.mass, tw.yaw_inertia)
        body.position, body.angle = (float(p[0]), float(p[1])), float(p[2])
        body.velocity_func = self._ground
        r = 0.5 * tw.body_width
        a = 0.5 * tw.body_length - r
        hull = pm.Segment(body, (-a, 0.0), (a, 0.0), r)
        hull.friction, hull.elasticity, hull.collision_type = tw.wall_friction, 0.0, 1
        space.add(body, hull)
        x0, x1, y0, y1 = tw.arena_bounds
        w = 0.05  # wall half thickness [m]: the inner faces lie on the bounds
        walls = [((x0 - w, y0 - w), (x1 + w, y0 - w)), ((x1 + w, y0 - w), (x1 + w, y1 + w))]
        walls += [((x1 + w, y1 + w), (x0 - w, y1 + w)), ((x0 - w, y1 + w), (x0 - w, y0 - w))]
        statics = [pm.Segment(space.static_body, p0, p1, w) for p0, p1 in walls]
        statics += [pm.Circle(space.static_body, rad, (ox, oy)) for ox, oy, rad in tw.obstacles]
        for shape in statics:
            shape.friction, shape.elasticity, shape.collision_type = tw.wall_friction, 0.0, 2
        space.add(*statics)
        space.on_collision(1, 2, pre_solve=self._touch)
        self._space, self._body = space, body
        self._steps = 0
        self._turn = self._run = self._meander = 0.0
        self._trace, self._trace_step = 0.0, 0
        self._last_onset: int | None = None
        self._pending: list[tuple[int, TrainRecord]] = []
        self._walking, self._bout_end = True, self._draw_bout(True)
        self._normals: list[tuple[float, float]] = []
        self._wall_sense = self._walls_faced = 0
        self.trains: list[TrainRecord] = []
        """Every train since the reset, as the animal took it."""
        self.contacts = 0
        """Physics steps since the reset with the animal touching a wall or an obstacle."""
        return self.observe()

    def pick_up(self) -> np.ndarray:
        """Set the animal down at ``twin.initial_pose`` again, at rest, as a lab picks it up between trials;
        return the observation (1, 3).

        The mechanics restart (pose, velocity, wall contact); the behaviour carries on, as softsim's
        ``CockroachPlant.pick_up``: the habituation trace, a train or response in progress and its drives, the
        walk/stop bout, the meander and the random stream. :attr:`time` goes on too.
        """
        body = self._body
        x, y, heading = (float(v) for v in self.twin.initial_pose)
        body.angle = heading
        body.position = (x, y)
        body.velocity, body.angular_velocity = (0.0, 0.0), 0.0
        self._space.reindex_shapes_for_body(body)
        self._normals = []
        self._wall_sense = self._walls_faced = 0
        return self.observe()

    def step(self, u) -> np.ndarray:
        """Hold ``u`` (stimulus code, current [uA]), shape (2,) or (1, 2), for one plant step; a code starts a
        train at the step's start. Returns the observation (1, 3).

        Raises:
            ValueError: wrong shape, NaN, or a component outside ACT_SPEC (named, with its range).
        """
        a = np.asarray(u, dtype=np.float64)
        if a.shape not in ((2,), (1, 2)):
            raise ValueError(f"action must have shape (2,) or (1, 2) ({', '.join(ACT_SPEC.names)}), got {a.shape}")
        code_value, current = (float(v) for v in ACT_SPEC.check(a.reshape(2), "action"))
        code = math.floor(code_value + 0.5)  # the nearest code, halves up (ACT_SPEC's rounding)
        tw = self.twin
        since = math.inf if self._last_onset is None else (self._steps - self._last_onset) * tw.dt
        if code and since >= tw.train_duration - 1e-9:
            self._onset(code, current)
        decay = math.exp(-self.control_dt / tw.meander_time)  # OU, exact over the plant step
        self._meander = decay * self._meander + tw.meander_std * math.sqrt(1.0 - decay**2) * self._rng.normal()
        for _ in range(self.substeps):
            self._substep()
        return self.observe()

    def observe(self) -> np.ndarray:
        """The observation (1, 3): x [m], y [m], unwrapped heading [rad]."""
        body = self._body
        return np.array([[body.position.x, body.position.y, body.angle]], dtype=np.float64)

    @property
    def forward_speed(self) -> float:
        """Speed along the heading [m/s]."""
        v, c, s = self._body.velocity, math.cos(self._body.angle), math.sin(self._body.angle)
        return c * v.x + s * v.y

    @property
    def yaw_rate(self) -> float:
        """[rad/s], counter-clockwise positive."""
        return self._body.angular_velocity

    @property
    def trace(self) -> float:
        """The habituation trace h now [1]."""
        return self._trace * math.exp(-(self._steps - self._trace_step) * self.twin.dt / self.twin.recovery_time)

    # ---- behaviour -------------------------------------------------------------------------------------
    def _onset(self, code: int, current: float) -> None:
        tw, rng = self.twin, self._rng
        trace = self.trace
        gain = tw.gain(trace)
        respond, wrong, jitter = rng.random(), rng.random(), rng.exponential(1.0)  # drawn for every train
        responded = respond < tw.response_probability * gain**tw.probability_habituation
        latency = tw.latency_min + tw.latency_jitter_mean * jitter
        if code == FORWARD:
            direction, drive = 0, gain * tw.run_drive(current)
        else:
            direction = (-1 if code == LEFT else 1) * (-1 if wrong < tw.wrong_direction_probability else 1)
            drive = gain * tw.turn_drive(current)
        record = TrainRecord(self.time, code, current, gain, responded, latency, direction, drive if responded else 0.0)
        self.trains.append(record)
        self._trace, self._trace_step = trace + 1.0, self._steps
        self._last_onset = self._steps
        if responded:
            self._pending.append((self._steps + math.ceil(latency / tw.dt - 1e-9), record))

    def _draw_bout(self, walking: bool) -> int:
        """The step a bout starting now ends at (never, without bouts)."""
        if not self.twin.walk_stop_bouts:
            return -1
        mean = self.twin.walk_bout_mean if walking else self.twin.stop_bout_mean
        return self._steps + max(1, round(self._rng.exponential(mean) / self.twin.dt))

    # ---- physics ---------------------------------------------------------------------------------------
    def _substep(self) -> None:
        tw, body, n = self.twin, self._body, self._steps
        if self._pending and any(due <= n for due, _ in self._pending):
            for _, record in [p for p in self._pending if p[0] <= n]:
                if record.direction:
                    self._turn += record.direction * record.drive
                else:
                    self._run += record.drive
                if not self._walking:
                    self._walking, self._bout_end = True, self._draw_bout(True)
            self._pending = [p for p in self._pending if p[0] > n]
        if self._bout_end == n:
            self._walking = not self._walking
            self._bout_end = self._draw_bout(self._walking)
        c, s = math.cos(body.angle), math.sin(body.angle)
        speed = (tw.base_speed if self._walking else 0.0) + self._run
        wall_rate, kept = self._wall_follow(c, s) if speed > 0.0 else (0.0, 1.0)  # a standing animal stands
        rate = self._turn + (self._meander if self._walking else 0.0) + wall_rate
        body.apply_force_at_local_point((kept * tw.damping["forward"] * speed, 0.0), (0.0, 0.0))
        body.torque = body.torque + tw.damping["yaw"] * rate
        self._normals = []
        self._space.step(tw.dt)
        self.contacts += bool(self._normals)
        self._turn *= math.exp(-tw.dt / tw.turn_time_constant)
        self._run *= math.exp(-tw.dt / tw.run_time_constant)
        self._steps = n + 1

    def _wall_follow(self, c: float, s: float) -> tuple[float, float]:
        """Wall-following: touching a wall or obstacle with the heading into it (in a corner, into the mean of
        their normals), the legs stop pushing and the animal turns on the spot, the way it chose when it met
        this wall or corner (so it does not dither), towards the wall's tangent turned ``wall_departure_angle``
        off the wall, at ``k`` x the angle, at most ``w_max``. Returns (turn rate, share of the push kept)."""
        if not self.twin.wall_turn_gain:
            return 0.0, 1.0
        facing = [(nx, ny) for nx, ny in self._normals if c * nx + s * ny > 0.0]
        nx, ny = sum(n[0] for n in facing), sum(n[1] for n in facing)
        norm = math.hypot(nx, ny)
        if norm < 1e-9:
            self._wall_sense = self._walls_faced = 0
            return 0.0, 1.0
        nx, ny = nx / norm, ny / norm
        if len(facing) > self._walls_faced:  # a wall (or a corner's second): turn the way the heading leans
            self._wall_sense = -1 if nx * s - ny * c < 0.0 else 1  # off the normal (head-on: left)
        self._walls_faced = max(self._walls_faced, len(facing))
        away = self._wall_sense * (0.5 * math.pi + self.twin.wall_departure_angle)  # from the normal
        tx, ty = nx * math.cos(away) - ny * math.sin(away), nx * math.sin(away) + ny * math.cos(away)
        angle = math.atan2(c * ty - s * tx, c * tx + s * ty)
        limit = self.twin.wall_turn_rate_max
        return min(limit, max(-limit, self.twin.wall_turn_gain * angle)), 0.0

    def _ground(self, body, gravity, damping, dt) -> None:
        """velocity_func: the ground's linear drag in the body frame, then pymunk's Euler update."""
        d = self.twin.damping
        c, s = math.cos(body.angle), math.sin(body.angle)
        v = body.velocity
        fu, fv = -d["forward"] * (c * v.x + s * v.y), -d["lateral"] * (-s * v.x + c * v.y)
        f = body.force
        body.force = (f.x + c * fu - s * fv, f.y + s * fu + c * fv)
        body.torque = body.torque - d["yaw"] * body.angular_velocity
        self._pymunk.Body.update_velocity(body, gravity, damping, dt)

    def _touch(self, arbiter, space, data) -> None:
        n = arbiter.normal  # from the animal to the wall
        self._normals.append((n.x, n.y))
