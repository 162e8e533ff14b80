"""Model, State and Control of the fish (static parameters, per-step state, inputs) on a Warp device."""

from __future__ import annotations

import math

import numpy as np

from softsim.device import resolve_device, warp
from softsim.fish.config import (
    PARAMETER_UNITS,
    PER_WORLD_PARAMETERS,
    STABILITY_FACTOR,
    STRICTLY_POSITIVE_PARAMETERS,
    FishConfig,
)
from softsim.params import per_world
from softsim.tensors import is_tensor, write

LINK_COUNT = 4
"""Head, servo link, link 2, caudal fin."""
COORDINATE_COUNT = 5
"""Generalized coordinates (x_c, y_c, theta, phi_1, phi_2)."""
BODY_POINT_COUNT = 5
"""Nose, servo joint, joint 1, joint 2, trailing edge."""


def _ellipse_perimeter(width: float, depth: float) -> float:
    """Perimeter of an ellipse with axes ``width`` x ``depth`` (Ramanujan's first approximation) [m]."""
    a, b = 0.5 * width, 0.5 * depth
    return math.pi * (3.0 * (a + b) - math.sqrt((3.0 * a + b) * (a + 3.0 * b)))


class State:
    """Time-varying state of every world (allocate with :meth:`Model.state`)."""

    def __init__(self, world_count: int, device: str):
        wp = warp()
        from softsim.fish.kernels import vec5

        self.joint_q = wp.zeros(world_count, dtype=vec5, device=device)
        """Generalized coordinates (x_c [m], y_c [m], theta [rad], phi_1 [rad], phi_2 [rad]): structural
        centre of mass, head heading, passive joint angles; shape (world_count,), vec5."""
        self.joint_qd = wp.zeros(world_count, dtype=vec5, device=device)
        """Generalized velocities [m/s, m/s, rad/s, rad/s, rad/s], shape (world_count,), vec5."""
        self.servo_angle = wp.zeros(world_count, dtype=float, device=device)
        """Servo angle phi_0 (head to link 1) [rad], shape (world_count,)."""
        self.servo_rate = wp.zeros(world_count, dtype=float, device=device)
        """Servo speed d phi_0/dt [rad/s], shape (world_count,)."""
        self.oscillator_phase = wp.zeros(world_count, dtype=float, device=device)
        """Oscillator phase psi in [0, 2 pi) [rad], shape (world_count,)."""
        self.head_acceleration = wp.zeros(world_count, dtype=wp.vec2, device=device)
        """World-frame acceleration of the head centre during the last substep [m/s^2], shape
        (world_count,), vec2."""
        self.tether_force = wp.zeros(world_count, dtype=wp.vec3, device=device)
        """Force and moment of the mount on the head at its centre (F_x [N], F_y [N], M_z [N m]), world
        frame, mean over the last solver advance (its impulse over the time); zero without
        ``FishConfig.tether``. Shape (world_count,), vec3."""

    def assign(self, other: State) -> None:
        """Copy every field of ``other`` into this state."""
        names = ("joint_q", "joint_qd", "servo_angle", "servo_rate", "oscillator_phase", "head_acceleration")
        for name in (*names, "tether_force"):
            getattr(self, name).assign(getattr(other, name))


class Control:
    """Gait inputs of every world (allocate with :meth:`Model.control`); held over a control period."""

    def __init__(self, world_count: int, device: str):
        wp = warp()
        self.amplitude = wp.zeros(world_count, dtype=float, device=device)
        """Servo amplitude A [rad], shape (world_count,)."""
        self.frequency = wp.zeros(world_count, dtype=float, device=device)
        """Beat frequency f [Hz], shape (world_count,)."""
        self.bias = wp.zeros(world_count, dtype=float, device=device)
        """Servo bias b [rad], shape (world_count,)."""

    def set(self, amplitude, frequency, bias) -> None:
        """Write the inputs from host arrays of shape (world_count,) (or scalars), or from torch tensors of
        shape (world_count,) on the device (copied there)."""
        n = self.amplitude.shape[0]
        for name, arr, value in (
            ("amplitude", self.amplitude, amplitude),
            ("frequency", self.frequency, frequency),
            ("bias", self.bias, bias),
        ):
            if is_tensor(value):
                write(arr, value, name)
            else:
                arr.assign(np.broadcast_to(np.asarray(value, dtype=np.float32), (n,)).copy())


class Model:
    """Static parameters of ``world_count`` fish on one device (build with :meth:`from_config`).

    Per-world parameters have a leading axis of 1 (shared) or ``world_count``; kernels read ``p[w % P]``.
    """

    def __init__(self):
        self.config: FishConfig | None = None
        """The configuration the model was built from (per-world overrides not included)."""
        self.world_count: int = 0
        """Number of worlds."""
        self.device: str = "cpu"
        """Warp device name."""
        self.seed: int = 0
        """Seed given at build time; the fish model draws nothing at random (the plant's IMU noise does)."""
        self.parameters: dict[str, np.ndarray] = {}
        """Per-world parameter values on the host, name -> float64 array of shape (1,) or (world_count,)."""
        self.link_length = None
        """Link lengths L_k [m], shape (4,)."""
        self.link_depth = None
        """Link depths h_k for reactive mass and crossflow [m], shape (4,)."""
        self.link_perimeter = None
        """Wetted perimeters P_k [m], shape (4,)."""
        self.link_radius = None
        """Contact capsule radii [m], shape (4,)."""
        self.link_mass = None
        """Link masses [kg], shape (P, 4) with P in {1, world_count}."""
        self.link_inertia = None
        """Link yaw inertias about their centroids [kg m^2], shape (P, 4)."""
        self.joint_stiffness = None
        """Passive joint stiffness k_1, k_2 [N m/rad], shape (P, 2)."""
        self.joint_damping = None
        """Passive joint damping c_1, c_2 [N m s/rad], shape (P, 2)."""
        self.servo_time_constant = None
        """Servo lag tau_s [s], shape (P,)."""
        self.servo_rate_limit = None
        """Servo speed limit [rad/s], shape (P,)."""
        self.fluid_density = None
        """Water density [kg/m^3], shape (P,)."""
        self.added_mass_coefficient = None
        """Reactive-mass factor beta [1], shape (P,)."""
        self.crossflow_coefficient = None
        """Crossflow drag coefficient C_n [1], shape (P,)."""
        self.skin_friction_coefficient = None
        """Skin-friction coefficient C_f [1], shape (P,)."""
        self.head_drag_coefficient = None
        """Head form-drag coefficient C_D [1], shape (P,)."""
        self.surge_added_mass_coefficient = None
        """Head surge added-mass coefficient k_1 [1], shape (P,)."""
        self.contact_stiffness = None
        """Penalty stiffness k_c [N/m], shape (P,)."""
        self.contact_damping = None
        """Penalty damping c_c [N s/m], shape (P,)."""
        self.tank_bounds = None
        """Tank walls (x_min, x_max, y_min, y_max) [m], shape (4,) (unused when there are no walls)."""
        self.obstacle_circles = None
        """Obstacle circles in the swim plane (x [m], y [m], radius [m]), shape (obstacle_count,), vec3."""
        self.fin_span: float = 0.0
        """Fin span s_f at the trailing edge [m]."""
        self.head_volume: float = 0.0
        """Head volume for the surge added mass [m^3]."""
        self.head_frontal_area: float = 0.0
        """Head frontal area A_f [m^2]."""
        self.fluid_on: int = 1
        """1 when the hydrodynamic forces and added mass are on, else 0."""
        self.walls_on: int = 1
        """1 when the tank walls exist, else 0."""
        self.tether_on: int = 0
        """1 when a rigid mount holds the head (``FishConfig.tether``), else 0."""
        self.dt_max: float = 0.0
        """Largest solver step allowed by the stability rule of models.md 2.5 [s] (see :meth:`check_dt`)."""

    @classmethod
    def from_config(
        cls,
        config: FishConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        seed: int = 0,
        **per_world_overrides,
    ) -> Model:
        """Build the model of ``world_count`` fish.

        Args:
            config: physical parameters (defaults: ``FishConfig()``).
            world_count: number of worlds, >= 1.
            device: Warp device (``None``: :func:`softsim.device.resolve_device`).
            seed: recorded on the model (uniform signature across robots); nothing here is random.
            **per_world_overrides: any name of :data:`softsim.fish.config.PER_WORLD_PARAMETERS`, as a scalar
                (shared) or an array of shape (world_count,) (one value per world).

        Raises:
            ValueError: unknown parameter, wrong shape, or a value outside its range (message names it).
        """
        wp = warp()
        config = FishConfig() if config is None else config
        if not isinstance(config, FishConfig):
            raise ValueError(f"config must be a FishConfig, got {type(config).__name__}")
        if isinstance(world_count, bool) or not isinstance(world_count, (int, np.integer)) or world_count < 1:
            raise ValueError(f"world_count must be an integer >= 1, got {world_count!r}")
        world_count = int(world_count)
        unknown = sorted(set(per_world_overrides) - set(PER_WORLD_PARAMETERS))
        if unknown:
            raise ValueError(f"unknown per-world parameter(s) {unknown}; allowed: {list(PER_WORLD_PARAMETERS)}")
        device = resolve_device(device)

        values: dict[str, np.ndarray] = {}
        for name in PER_WORLD_PARAMETERS:
            raw = per_world_overrides.get(name, getattr(config, name))
            values[name] = per_world(
                name,
                raw,
                world_count,
                unit=PARAMETER_UNITS[name],
                low=0.0,
                low_open=name in STRICTLY_POSITIVE_PARAMETERS,
            )

        m = cls()
        m.config = config
        m.world_count = world_count
        m.device = device
        m.seed = int(seed)
        m.parameters = values

        c = config
        lengths = np.array([c.head_length, c.link1_length, c.link2_length, c.fin_length])
        widths = np.array([c.head_width, c.link1_width, c.link2_width, c.fin_thickness])
        depths = np.array([c.head_depth, c.link1_depth, c.link2_depth, c.fin_span])
        perimeters = np.array([_ellipse_perimeter(wd, dp) for wd, dp in zip(widths, depths, strict=True)])

        def stack(names: tuple[str, ...]) -> np.ndarray:
            cols = np.broadcast_arrays(*(values[n] for n in names))
            return np.stack(cols, axis=1)

        mass = stack(("head_mass", "link1_mass", "link2_mass", "fin_mass"))
        # Tail links are thin bars, I = m (L^2 + w^2)/12 about their centroids [calc]; the head uses its field.
        rows = max(mass.shape[0], values["head_inertia"].shape[0])
        inertia = np.broadcast_to(mass * (lengths**2 + widths**2) / 12.0, (rows, LINK_COUNT)).copy()
        inertia[:, 0] = np.broadcast_to(values["head_inertia"], (rows,))

        def f32(a) -> np.ndarray:
            return np.ascontiguousarray(a, dtype=np.float32)

        arr = lambda a: wp.array(f32(a), dtype=float, device=device)  # noqa: E731
        m.link_length = arr(lengths)
        m.link_depth = arr(depths)
        m.link_perimeter = arr(perimeters)
        m.link_radius = arr(0.5 * widths)
        m.link_mass = arr(mass)
        m.link_inertia = arr(inertia)
        m.joint_stiffness = arr(stack(("joint1_stiffness", "joint2_stiffness")))
        m.joint_damping = arr(stack(("joint1_damping", "joint2_damping")))
        for name in (
            "servo_time_constant",
            "servo_rate_limit",
            "fluid_density",
            "added_mass_coefficient",
            "crossflow_coefficient",
            "skin_friction_coefficient",
            "head_drag_coefficient",
            "surge_added_mass_coefficient",
            "contact_stiffness",
            "contact_damping",
        ):
            setattr(m, name, arr(values[name]))
        m.walls_on = int(c.tank_bounds is not None)
        m.tank_bounds = arr(c.tank_bounds if c.tank_bounds is not None else (0.0, 0.0, 0.0, 0.0))
        circles = []
        for x, y, z, radius in c.obstacles:
            dz = z - c.swim_depth
            if abs(dz) < radius:  # the sphere cuts the swim plane (2.2)
                circles.append((x, y, math.sqrt(radius * radius - dz * dz)))
        m.obstacle_circles = wp.array(f32(np.reshape(circles, (-1, 3))), dtype=wp.vec3, device=device)
        m.fin_span = float(c.fin_span)
        m.head_volume = float(c.head_volume)
        m.head_frontal_area = float(c.head_frontal_area)
        m.fluid_on = int(c.fluid)
        m.tether_on = int(c.tether)
        m.dt_max = m._stable_dt()
        return m

    @property
    def obstacle_count(self) -> int:
        """Number of obstacle circles that cut the swim plane."""
        return int(self.obstacle_circles.shape[0])

    def check_dt(self, dt) -> float:
        """Return ``dt`` as a float if it is a positive finite step no larger than :attr:`dt_max`.

        Raises:
            ValueError: naming dt, its value and the bound.
        """
        try:
            value = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt must be a number [s], got {dt!r}") from None
        if not math.isfinite(value) or value <= 0.0 or value > self.dt_max * (1.0 + 1e-9):
            raise ValueError(
                f"dt = {dt!r} s is outside the allowed range (0, {self.dt_max:.6g}] s: the stability rule "
                f"omega_max * dt <= {STABILITY_FACTOR} of models.md 2.5 for this model's stiffnesses and masses"
            )
        return value

    def _stable_dt(self) -> float:
        """Largest step of the stability rule omega_max * dt <= 0.2 (models.md 2.5), over all worlds [s].

        omega_max is the fastest of: the contact oscillator sqrt(k_c / m_min) on the lightest link (models.md
        2.5 uses the whole fish; the lightest link is the stricter, air-proof choice), half the contact
        damping rate c_c / (2 m_min), and each passive link swinging on the springs at its ends about its
        front joint with its structural inertia only, sqrt(k_sum / I_joint), and its damping rate. Added mass
        only slows these modes, so the bound holds with and without water.
        """
        p = self.parameters
        c = self.config
        lengths = np.array([c.head_length, c.link1_length, c.link2_length, c.fin_length])
        widths = np.array([c.head_width, c.link1_width, c.link2_width, c.fin_thickness])
        mass = np.stack(np.broadcast_arrays(p["head_mass"], p["link1_mass"], p["link2_mass"], p["fin_mass"]), 1)
        m_min = mass.min(axis=1)
        omega = np.sqrt(p["contact_stiffness"] / m_min)
        omega = np.maximum(omega, p["contact_damping"] / (2.0 * m_min))
        # Link 2 between both springs, the fin on spring 2; inertia about the front joint.
        i_joint = mass * (lengths**2 + widths**2) / 12.0 + mass * (0.5 * lengths) ** 2
        k_link2 = p["joint1_stiffness"] + p["joint2_stiffness"]
        c_link2 = p["joint1_damping"] + p["joint2_damping"]
        for k_sum, c_sum, inertia in (
            (k_link2, c_link2, i_joint[:, 2]),
            (p["joint2_stiffness"], p["joint2_damping"], i_joint[:, 3]),
        ):
            omega = np.maximum(omega, np.sqrt(k_sum / inertia))
            omega = np.maximum(omega, c_sum / (2.0 * inertia))
        omega_max = float(np.max(omega))
        return STABILITY_FACTOR / omega_max if omega_max > 0 else math.inf

    def state(self) -> State:
        """A state at rest: straight body, centre of mass at the origin, heading 0, phase 0."""
        return State(self.world_count, self.device)

    def control(self) -> Control:
        """Zero inputs (amplitude 0: the servo holds its bias, here 0)."""
        return Control(self.world_count, self.device)

    def com_offset_straight(self) -> np.ndarray:
        """Centre of mass minus head centre for a straight fish at heading 0 [m], shape (P,) (along x)."""
        c = self.config
        lengths = np.array([c.head_length, c.link1_length, c.link2_length, c.fin_length])
        # Centroid x of each link relative to the head centre.
        centroid_x = np.array(
            [
                0.0,
                -0.5 * lengths[0] - 0.5 * lengths[1],
                -0.5 * lengths[0] - lengths[1] - 0.5 * lengths[2],
                -0.5 * lengths[0] - lengths[1] - lengths[2] - 0.5 * lengths[3],
            ]
        )
        mass = self.link_mass.numpy().astype(np.float64)
        return (mass * centroid_x).sum(axis=1) / mass.sum(axis=1)
