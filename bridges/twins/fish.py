"""The fish's lab twin: a rigid swimmer in pymunk, with physics softsim's fish (and its training data) never had.

The twin stands behind the emulated STM32 (:class:`bridges.fish_plant.EmulatedFishPlant` with
``twin=FishTwin()``), so a controller or a recording sees it only the lab's way: the position from the
overhead camera's tracker stream, heading and yaw rate from the IMU in the radio's telemetry. It is written
independently of :mod:`softsim.fish` (no kernel, force model or solver of it is used; only its size, tank and
specs are read). How it differs from the fish softsim's data generator draws (``softsim.fish.datagen``):

======================  =======================================  ==================================  ===========
quantity                data generator (softsim fish)            twin (default)                      model term
======================  =======================================  ==================================  ===========
body                    4 links, 2 spring-steel joints           1 rigid body, rigid 0.20 m tail     other form
added mass              reactive matrix (EBT), surge k1 0.1      0.12 kg of water, isotropic         other form
yaw inertia             head 4.4e-3 kg m^2 + links + reactive    0.03 kg m^2 in all                  other form
surge drag              head C_D 1.2-1.5 on 6.6e-3 m^2, skin     C_D 1.9 on 6.6e-3 m^2, at the CoM   yes
lateral drag            crossflow C_n 1.0-2.0 along the links    sway C_D 1.1, 0.042 m^2; yaw 0.07   other form
thrust                  large-amplitude EBT on the chain         EBT's mean thrust x 0.22            other form
tail's lateral force    reactive, along the chain                fin crossflow C 1.5 on 7e-3 m^2     other form
servo lag               0.02-0.05 s                              0.065 s                             yes
servo rate limit        5-10 rad/s                               4.5 rad/s                           yes
fin misalignment        none                                     2 deg (turns at zero bias)          no
tank                    open water                               4 m x 2 m, rigid walls (pymunk)     no
camera (tracker)        exact                                    2 mm noise, 40 ms, 1 % frames lost  no (sensor)
IMU yaw, gyro           noise-free                               1 deg, 0.1 deg/s noise              no (sensor)
gyro bias (yaw drift)   none                                     0.05 deg/s                          no (sensor)
======================  =======================================  ==================================  ===========

"Model term": whether softsim's fish has the effect, with another value ("yes") or modelled another way
("other form"). Measured under the same gait from the same start (tests/bridges/test_fish_twin.py): the
twin swims 0.30 m/s at (30 deg, 3 Hz) against softsim's 0.38, 0.19 against 0.29 at (20 deg, 2 Hz); the two
are 8.6 and 9.5 cm apart after 1 s and 38 and 50 cm after 5 s at (30 deg, 3 Hz, 0) and (20 deg, 2 Hz,
10 deg); at (10 deg, 1 Hz) they agree to 2 cm over 5 s.

Physics (pymunk 7; research/wave2-anchors.md 5, the swimmer pattern). The body's origin is the head centre
(softsim's observed point), its centre of mass 32.5 mm behind it; one capsule from nose to trailing edge is
its contact shape. The space has no gravity and no damping; the tank's walls and circular obstacles are
static shapes, and contacts are pymunk's (inelastic, with friction), with a 0.5 mm collision slop. The step
is fixed (:attr:`FishTwin.dt`, 1 ms), several per plant step. Each step, in order:

1. the tail's oscillator ``psi += 2 pi f dt``, command ``phi_cmd = b + A sin(psi)``; the servo follows it
   with a first-order lag ``tau`` and a rate limit: ``phi_dot = clip((phi_cmd - phi) / tau, +-rate)``;
2. the tail (rigid, hinged at the servo joint, at the fin angle ``phi + misalignment``) gives two forces at
   its trailing edge, applied with ``apply_force_at_local_point`` before ``space.step``: a thrust along the
   tail, Lighthill's elongated-body estimate of the mean thrust ``T = g (m_v / 2) [(L phi_dot)^2 -
   U^2 sin^2 phi]`` [L60; models.md 2.2] with the fin's reactive mass per length ``m_v = (pi/4) rho
   s_f^2`` and a gain ``g`` (it scales with ``(A f)^2`` until the servo's rate limit caps it), and the
   fin's crossflow drag ``-1/2 rho C S |w| w`` normal to the tail (``w``: the trailing edge's velocity
   across the fin, relative to the water), which oscillates at ``f``. A bias tilts the thrust and the fin,
   so their moment about the centre of mass turns the fish (positive bias: clockwise, as softsim's fish);
3. in the body's ``velocity_func``: anisotropic quadratic drag in the body frame at the centre of mass,
   ``-1/2 rho C_D A |v| v`` with a small C_D A along the body and a large one across, and a yaw drag
   ``-c |omega| omega``, then ``pymunk.Body.update_velocity`` (explicit in the drag: its steady states are
   exact, e.g. a tow force ``F`` settles at ``sqrt(F / (1/2 rho C_D A))``).

The IMU on the head centre reads the heading (plus the gyro bias's drift), the yaw rate and the head's
body-frame acceleration (its velocity's change over the last step), with white noise from the plant's seed.
Two plants of one seed under one gait sequence are bit-identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bridges.twins.checks import (
    check_box,
    check_numbers,
    check_obstacles,
    check_pose,
    plant_substeps,
    pymunk_or_raise,
)
from softsim.fish.config import FishConfig
from softsim.fish.observe import ACCEL_RANGE, ACT_SPEC, GYRO_RANGE, OBS_SPEC

__all__ = ["FishTwin", "FishTwinPlant", "twin_in_tank"]

_FISH = FishConfig()
"""softsim's default fish: the size, the tank and the start the twin shares with it."""

PYMUNK_MISSING = "the fish's lab twin needs pymunk: pip install 'softsim[twin]'"


def _pymunk():
    return pymunk_or_raise(PYMUNK_MISSING)


@dataclass(frozen=True, kw_only=True)
class FishTwin:
    """The twin's physics and sensing (module docstring's table). Every value is fixed: the twin is seeded
    and deterministic through the plant's seed.

    Raises:
        ValueError: a value out of its range (named, with its unit).
    """

    # --- body ---------------------------------------------------------------------------------------
    mass: float = 1.0
    """Mass with the water it carries [kg]: the 0.88 kg fish [brief] and 0.12 kg of water, one isotropic mass
    (a pymunk body has one) [choice]."""
    yaw_inertia: float = 0.03
    """Yaw moment of inertia about the centre of mass [kg m^2]: m L^2 / 12 = 0.015 of the 0.45 m fish [calc],
    doubled for the water it turns [choice]."""
    center_of_mass: float = -0.0325
    """Centre of mass along the axis from the head centre [m]: softsim's mass split of 0.75 kg head and
    0.13 kg tail links at their centres (models.md 2.3) [calc]."""
    nose: float = 0.5 * _FISH.head_length
    """Head centre to nose [m] (half the 0.25 m head, models.md 2.1)."""
    joint: float = 0.5 * _FISH.head_length
    """Head centre to the servo joint [m] (models.md 2.1)."""
    tail_length: float = _FISH.link1_length + _FISH.link2_length + _FISH.fin_length
    """Servo joint to trailing edge [m], one rigid tail (0.07 + 0.06 + 0.07 m, models.md 2.1)."""
    body_radius: float = 0.5 * _FISH.head_width
    """Half width of the contact capsule [m] (the 90 mm head [brief])."""

    # --- water --------------------------------------------------------------------------------------
    fluid_density: float = _FISH.fluid_density
    """Water [kg/m^3] (models.md 2.3)."""
    surge_drag_coefficient: float = 1.9
    """C_D along the body on the head's frontal area [1] [choice]: above softsim's 1.2-1.5."""
    frontal_area: float = _FISH.head_frontal_area
    """Frontal area [m^2]: pi/4 x 90 x 94 mm (models.md 2.3)."""
    sway_drag_coefficient: float = 1.1
    """C_D across the body on its lateral area [1]: a flat-sided body in crossflow [choice]."""
    lateral_area: float = _FISH.total_length * _FISH.head_depth
    """Lateral area [m^2]: the 0.45 m length x 94 mm depth [brief]."""
    yaw_drag: float = 0.07
    """Yaw drag c in ``-c |omega| omega`` [N m s^2]: crossflow C_n 1.2 on the 94 mm depth integrated as
    int 1/2 rho C_n h |s|^3 ds over the 0.45 m length [calc]."""

    # --- tail ---------------------------------------------------------------------------------------
    fin_span: float = _FISH.fin_span
    """Span of the caudal fin s_f [m]; sets its reactive mass per length (pi/4) rho s_f^2 (models.md 2.3)."""
    thrust_gain: float = 0.22
    """Gain g on Lighthill's mean-thrust estimate [1] [choice]: a rigid tail's estimate overstates the real
    fin's; with 0.22 the twin's top speed is 0.30 m/s, 20 % under softsim's 0.38 (measured at 30 deg, 3 Hz)."""
    fin_drag_coefficient: float = 1.5
    """Crossflow C of the fin plate [1] [choice]."""
    fin_area: float = _FISH.fin_length * _FISH.fin_span
    """Fin area [m^2]: 70 mm chord x 100 mm span (models.md 2.1)."""
    fin_misalignment: float = math.radians(2.0)
    """The fin's angle at zero servo angle [rad] [choice]: a fin glued 2 deg off; at zero bias the fish turns
    about 1 deg/s clockwise (measured at 20-30 deg, 2-3 Hz)."""
    servo_time_constant: float = 0.065
    """The servo's first-order lag [s] [choice]: slower than softsim's 0.02-0.05 s."""
    servo_rate_limit: float = 4.5
    """The servo's largest speed [rad/s] [choice]: under softsim's 5-10 rad/s (a loaded hobby servo)."""

    # --- tank ---------------------------------------------------------------------------------------
    tank_bounds: tuple[float, float, float, float] = _FISH.tank_bounds
    """Tank walls (x_min, x_max, y_min, y_max) [m]: softsim's default tank [guess]."""
    obstacles: tuple[tuple[float, float, float], ...] = ()
    """Circular obstacles (x, y, radius) [m] in the swim plane [choice: an empty tank]."""
    wall_friction: float = 0.3
    """Friction of the fish on walls and obstacles [1] [choice]; contacts are inelastic."""
    initial_pose: tuple[float, float, float] = _FISH.initial_pose
    """Head centre and heading at reset (x [m], y [m], heading [rad]): softsim's."""
    dt: float = 0.001
    """Fixed physics step [s] [choice]: 20 per 20 ms plant step."""

    # --- sensing ------------------------------------------------------------------------------------
    camera_noise_std: float = 2.0e-3
    """The overhead tracker's noise per axis [m] [choice]."""
    camera_latency: float = 0.04
    """The tracker's latency [s] (whole 20 ms camera frames, :class:`bridges.fish_plant.TankCamera`) [choice]."""
    pose_loss_rate: float = 0.01
    """Share of the tracker's frames lost on the way to the host [choice]."""
    imu_yaw_noise_std: float = math.radians(1.0)
    """JY901B yaw noise [rad]: the datasheet's 1 deg Z accuracy [guess]."""
    imu_gyro_noise_std: float = math.radians(0.1)
    """JY901B gyro z noise [rad/s] [choice]."""
    imu_gyro_bias: float = math.radians(0.05)
    """JY901B gyro z bias [rad/s]; the yaw drifts with it (a 6-axis fusion) [choice]: 3 deg a minute."""
    imu_accel_noise_std: float = 0.03
    """JY901B acceleration noise [m/s^2] [choice]."""
    drag: dict = field(init=False, repr=False, compare=False)
    """The drag factors 1/2 rho C_D A [kg/m] along (``surge``) and across (``sway``) the body and of the fin."""

    def __post_init__(self):
        inf = math.inf
        checks = (
            ("mass", "kg", 1e-3, inf, False),
            ("yaw_inertia", "kg m^2", 1e-6, inf, False),
            ("center_of_mass", "m", -0.2, 0.2, True),
            ("nose", "m", 0.0, 1.0, False),
            ("joint", "m", 0.0, 1.0, True),
            ("tail_length", "m", 0.0, 1.0, False),
            ("body_radius", "m", 0.0, 0.5, False),
            ("fluid_density", "kg/m^3", 0.0, inf, False),
            ("surge_drag_coefficient", "1", 0.0, inf, True),
            ("frontal_area", "m^2", 0.0, inf, False),
            ("sway_drag_coefficient", "1", 0.0, inf, True),
            ("lateral_area", "m^2", 0.0, inf, False),
            ("yaw_drag", "N m s^2", 0.0, inf, True),
            ("fin_span", "m", 0.0, 1.0, False),
            ("thrust_gain", "1", 0.0, 10.0, True),
            ("fin_drag_coefficient", "1", 0.0, inf, True),
            ("fin_area", "m^2", 0.0, inf, False),
            ("fin_misalignment", "rad", -0.5, 0.5, True),
            ("servo_time_constant", "s", 0.0, 1.0, False),
            ("servo_rate_limit", "rad/s", 0.0, 100.0, False),
            ("wall_friction", "1", 0.0, 10.0, True),
            ("dt", "s", 0.0, 0.01, False),
            ("camera_noise_std", "m", 0.0, 0.1, True),
            ("camera_latency", "s", 0.0, 0.25, True),
            ("pose_loss_rate", "1", 0.0, 0.99, True),
            ("imu_yaw_noise_std", "rad", 0.0, 1.0, True),
            ("imu_gyro_noise_std", "rad/s", 0.0, 1.0, True),
            ("imu_gyro_bias", "rad/s", -1.0, 1.0, True),
            ("imu_accel_noise_std", "m/s^2", 0.0, 10.0, True),
        )
        check_numbers(self, checks)
        check_box("tank_bounds", self.tank_bounds)
        check_obstacles(self.obstacles)
        check_pose("initial_pose", self.initial_pose)
        half_rho = 0.5 * self.fluid_density
        drag = {
            "surge": half_rho * self.surge_drag_coefficient * self.frontal_area,
            "sway": half_rho * self.sway_drag_coefficient * self.lateral_area,
            "fin": half_rho * self.fin_drag_coefficient * self.fin_area,
        }
        object.__setattr__(self, "drag", drag)
        self.camera()  # the latency in whole camera frames (ConfigError, a ValueError, names it)

    @property
    def fin_reactive_mass(self) -> float:
        """The fin's reactive mass per length m_v = (pi/4) rho s_f^2 [kg/m] [L60]."""
        return 0.25 * math.pi * self.fluid_density * self.fin_span**2

    def terminal_speed(self, force: float) -> float:
        """Steady forward speed [m/s] under a constant ``force`` [N] along the body: drag balances it."""
        return math.sqrt(force / self.drag["surge"])

    def plant(self, *, seed: int = 0, control_dt: float = 0.02) -> FishTwinPlant:
        """A one-fish plant of this twin (:class:`FishTwinPlant`)."""
        return FishTwinPlant(self, seed=seed, control_dt=control_dt)

    def camera(self):
        """The overhead tracker as :class:`bridges.fish_plant.TankCamera`."""
        from bridges.fish_plant import TankCamera

        return TankCamera(noise_std=self.camera_noise_std, latency=self.camera_latency)


def twin_in_tank(tank, twin: FishTwin | None = None) -> FishTwin:
    """``twin`` (default :class:`FishTwin`) in the tank of ``tank``, a :class:`softsim.fish.FishConfig`: its
    walls, the circles its spherical obstacles cut in the swim plane, and its start pose; the twin's own
    physics and sensing otherwise (what a scene's tank looks like in the lab).

    Raises:
        ValueError: ``tank`` is open water (``tank_bounds`` None): the twin's tank has walls.
    """
    import dataclasses

    if tank.tank_bounds is None:
        raise ValueError("the fish's twin swims in a tank with walls; this scene's fish is in open water")
    circles = tuple(
        (float(x), float(y), math.sqrt(r * r - z * z)) for x, y, z, r in tank.obstacles if abs(z) < r
    )  # a sphere that does not reach the swim plane is no obstacle there
    return dataclasses.replace(
        twin if twin is not None else FishTwin(),
        tank_bounds=tuple(float(v) for v in tank.tank_bounds),
        obstacles=circles,
        initial_pose=tuple(float(v) for v in tank.initial_pose),
    )


class FishTwinPlant:
    """One twin fish with the interface :class:`bridges.emulators.fish.FishEmulator` steps (that of a one-world
    :class:`softsim.fish.FishPlant`): ``dt``, ``time``, ``reset() -> obs``, ``step(u) -> obs`` with softsim's
    specs (obs (1, 9): head centre, unwrapped heading, forward speed, yaw rate, then the IMU's wrapped yaw,
    gyro z and body-frame acceleration x, y).

    Args:
        twin: its physics and sensing.
        seed: seeds the IMU noise (``numpy.random.default_rng(seed)``).
        control_dt: the plant step [s]; a whole number of ``twin.dt``.

    Raises:
        ValueError: a plant step that is not a whole number of physics steps.
        ModuleNotFoundError: pymunk missing (naming the extra).
    """

    obs_spec = OBS_SPEC
    act_spec = ACT_SPEC
    world_count = 1

    def __init__(self, twin: FishTwin | None = None, *, seed: int = 0, control_dt: float = 0.02):
        self.twin = twin if twin is not None else FishTwin()
        substeps = plant_substeps(control_dt, self.twin.dt)
        self.control_dt, self.substeps, self.seed = float(control_dt), substeps, seed
        self.tow_force = 0.0
        """A towing rig's force [N] along the body axis at the centre of mass (a tank's drag test); 0: free."""
        self.time = 0.0
        """Simulated time since the last reset [s]."""
        self.contacts = 0
        """Physics steps since the last reset with the fish touching a wall or an obstacle."""
        self._pymunk = _pymunk()
        self.reset()

    @property
    def dt(self) -> float:
        """The plant step [s] (the emulator steps the plant at this period)."""
        return self.control_dt

    def reset(self, *, seed: int | None = None, pose=None, velocity=None) -> np.ndarray:
        """A fresh tank with the fish at rest (or moving), tail straight, servo at 0, phase 0.

        Args:
            seed: restart the IMU noise from this seed.
            pose: head centre and heading (x [m], y [m], heading [rad]); default ``twin.initial_pose``.
            velocity: (surge [m/s], sway [m/s], yaw rate [rad/s]) of the centre of mass in the body frame
                (a glide or spin-down test); default at rest.

        Returns:
            The observation (1, 9).
        """
        pm, tw = self._pymunk, self.twin
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        start = []
        for name, value, default in (("pose", pose, tw.initial_pose), ("velocity", velocity, (0.0, 0.0, 0.0))):
            v = np.asarray(default if value is None else value, dtype=np.float64)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"{name} = {value!r} must be three finite numbers")
            start.append([float(c) for c in v])
        (x, y, heading), (surge, sway, omega) = start
        space = pm.Space()
        space.gravity, space.damping, space.collision_slop = (0.0, 0.0), 1.0, 5e-4
        body = pm.Body(tw.mass, tw.yaw_inertia)
        body.center_of_gravity = (tw.center_of_mass, 0.0)
        body.angle = heading  # about the centre of mass: set before the position
        body.position = (x, y)
        c, s = math.cos(heading), math.sin(heading)
        body.velocity = (c * surge - s * sway, s * surge + c * sway)
        body.angular_velocity = omega
        body.velocity_func = self._drag
        r = tw.body_radius
        hull = pm.Segment(body, (tw.nose - r, 0.0), (-(tw.joint + tw.tail_length) + r, 0.0), r)
        hull.friction, hull.elasticity, hull.collision_type = tw.wall_friction, 0.0, 1
        space.add(body, hull)
        x0, x1, y0, y1 = tw.tank_bounds
        w = 0.05  # wall half thickness [m]: the inner faces lie on the bounds
        walls = [((x0 - w, y0 - w), (x1 + w, y0 - w)), ((x1 + w, y0 - w), (x1 + w, y1 + w))]
        walls += [((x1 + w, y1 + w), (x0 - w, y1 + w)), ((x0 - w, y1 + w), (x0 - w, y0 - w))]
        statics = [pm.Segment(space.static_body, a, b, w) for a, b in walls]
        statics += [pm.Circle(space.static_body, rad, (ox, oy)) for ox, oy, rad in tw.obstacles]
        for shape in statics:
            shape.friction, shape.elasticity, shape.collision_type = tw.wall_friction, 0.0, 2
        space.add(*statics)
        space.on_collision(1, 2, pre_solve=self._touch)
        self._space, self._body, self._hull = space, body, hull
        self._phase = self._servo = self._servo_rate = 0.0
        self._head_acceleration = (0.0, 0.0)
        self._touching = False
        self.time, self.contacts = 0.0, 0
        return self._observe()

    def step(self, u) -> np.ndarray:
        """Hold the gait ``u`` (amplitude [rad], frequency [Hz], bias [rad]), shape (3,) or (1, 3), for one
        plant step and return the observation (1, 9).

        Raises:
            ValueError: wrong shape, NaN, or a component outside ACT_SPEC (named, with its range).
        """
        a = np.asarray(u, dtype=np.float64)
        if a.shape not in ((3,), (1, 3)):
            raise ValueError(f"action must have shape (3,) or (1, 3) ({', '.join(ACT_SPEC.names)}), got {a.shape}")
        amplitude, frequency, bias = (float(v) for v in ACT_SPEC.check(a.reshape(3), "action"))
        for _ in range(self.substeps):
            self._substep(amplitude, frequency, bias)
        self.time += self.control_dt
        return self._observe()

    @property
    def servo_angle(self) -> float:
        """The servo's angle [rad] (the fin's is this plus ``twin.fin_misalignment``)."""
        return self._servo

    def body_points(self) -> np.ndarray:
        """The outline's points (5, 2) [m] in softsim's order (``softsim.fish.observe.body_kinematics``): nose,
        servo joint, then along the rigid tail at the fin's angle the points at softsim's link lengths
        (joint 1, joint 2) and the trailing edge; the truth, not the camera's."""
        tw, body = self.twin, self._body
        fin = self._servo + tw.fin_misalignment
        along = np.cumsum([_FISH.link1_length, _FISH.link2_length, _FISH.fin_length])
        along *= tw.tail_length / along[-1]  # softsim's joints at their share of the twin's tail
        tail = np.column_stack([-tw.joint - along * math.cos(fin), -along * math.sin(fin)])
        local = np.vstack([[tw.nose, 0.0], [-tw.joint, 0.0], tail])
        c, s = math.cos(body.angle), math.sin(body.angle)
        rotation = np.array([[c, -s], [s, c]])
        return np.array([body.position.x, body.position.y]) + local @ rotation.T

    @property
    def space(self):
        """The pymunk space (the fish's body and hull, the tank's static shapes)."""
        return self._space

    # ---- physics ---------------------------------------------------------------------------------------
    def _substep(self, amplitude: float, frequency: float, bias: float) -> None:
        tw, body, dt = self.twin, self._body, self.twin.dt
        self._phase = (self._phase + 2.0 * math.pi * frequency * dt) % (2.0 * math.pi)
        command = bias + amplitude * math.sin(self._phase)
        limit = tw.servo_rate_limit
        rate = min(limit, max(-limit, (command - self._servo) / tw.servo_time_constant))
        self._servo += rate * dt
        self._servo_rate = rate
        fin = self._servo + tw.fin_misalignment
        cf, sf = math.cos(fin), math.sin(fin)
        length = tw.tail_length
        edge = (-tw.joint - length * cf, -length * sf)  # trailing edge, body frame
        c, s = math.cos(body.angle), math.sin(body.angle)
        ve = body.velocity_at_local_point(edge)
        vx = c * ve.x + s * ve.y + length * sf * rate  # the edge's velocity in the water, body frame
        vy = -s * ve.x + c * ve.y - length * cf * rate
        across = -sf * vx + cf * vy
        v = body.velocity
        surge = c * v.x + s * v.y
        thrust = tw.thrust_gain * 0.5 * tw.fin_reactive_mass * ((length * rate) ** 2 - (surge * sf) ** 2)
        normal = -tw.drag["fin"] * abs(across) * across
        body.apply_force_at_local_point((thrust * cf - normal * sf, thrust * sf + normal * cf), edge)
        if self.tow_force:
            body.apply_force_at_local_point((self.tow_force, 0.0), (tw.center_of_mass, 0.0))
        before = body.velocity_at_local_point((0.0, 0.0))
        self._touching = False
        self._space.step(dt)
        self.contacts += self._touching
        after = body.velocity_at_local_point((0.0, 0.0))
        ax, ay = (after.x - before.x) / dt, (after.y - before.y) / dt
        c, s = math.cos(body.angle), math.sin(body.angle)
        self._head_acceleration = (c * ax + s * ay, -s * ax + c * ay)

    def _drag(self, body, gravity, damping, dt) -> None:
        """velocity_func: quadratic drag in the body frame and yaw drag, then pymunk's Euler update."""
        drag = self.twin.drag
        c, s = math.cos(body.angle), math.sin(body.angle)
        v = body.velocity
        surge, sway = c * v.x + s * v.y, -s * v.x + c * v.y
        fs, fw = -drag["surge"] * abs(surge) * surge, -drag["sway"] * abs(sway) * sway
        f = body.force
        body.force = (f.x + c * fs - s * fw, f.y + s * fs + c * fw)
        omega = body.angular_velocity
        body.torque = body.torque - self.twin.yaw_drag * abs(omega) * omega
        self._pymunk.Body.update_velocity(body, gravity, damping, dt)

    def _touch(self, arbiter, space, data) -> None:
        self._touching = True

    def _observe(self) -> np.ndarray:
        tw, body = self.twin, self._body
        heading = body.angle
        c, s = math.cos(heading), math.sin(heading)
        v = body.velocity_at_local_point((0.0, 0.0))
        omega = body.angular_velocity
        n_yaw, n_gyro, n_ax, n_ay = self._rng.normal(0.0, 1.0, 4)
        yaw = heading + tw.imu_gyro_bias * self.time + tw.imu_yaw_noise_std * n_yaw
        gyro = omega + tw.imu_gyro_bias + tw.imu_gyro_noise_std * n_gyro
        ax = self._head_acceleration[0] + tw.imu_accel_noise_std * n_ax
        ay = self._head_acceleration[1] + tw.imu_accel_noise_std * n_ay
        row = [
            body.position.x,
            body.position.y,
            heading,
            c * v.x + s * v.y,
            omega,
            (yaw + math.pi) % (2.0 * math.pi) - math.pi,
            min(GYRO_RANGE, max(-GYRO_RANGE, gyro)),
            min(ACCEL_RANGE, max(-ACCEL_RANGE, ax)),
            min(ACCEL_RANGE, max(-ACCEL_RANGE, ay)),
        ]
        return np.array([row], dtype=np.float64)
