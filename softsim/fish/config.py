"""Configuration of the FSI-lite soft robotic fish (research/models.md section 2).

Every field is in SI units; its docstring gives the unit and where the default comes from: ``[brief]``
(numbers from the paper the project implements), ``[calc]`` (worked out from other rows), ``[guess]``
(an engineering guess, to be calibrated against the real robot) or a literature tag of models.md section 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from softsim.params import check_nonnegative, check_positive, check_scalar

# Scalar fields that may take one value per world (``Model.from_config(..., **overrides)``). Geometry and
# switches are shared by every world of a batch.
PER_WORLD_PARAMETERS = (
    "head_mass",
    "link1_mass",
    "link2_mass",
    "fin_mass",
    "head_inertia",
    "joint1_stiffness",
    "joint2_stiffness",
    "joint1_damping",
    "joint2_damping",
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
)

# Units of the per-world parameters, used in error messages.
PARAMETER_UNITS = {
    "head_mass": "kg",
    "link1_mass": "kg",
    "link2_mass": "kg",
    "fin_mass": "kg",
    "head_inertia": "kg m^2",
    "joint1_stiffness": "N m/rad",
    "joint2_stiffness": "N m/rad",
    "joint1_damping": "N m s/rad",
    "joint2_damping": "N m s/rad",
    "servo_time_constant": "s",
    "servo_rate_limit": "rad/s",
    "fluid_density": "kg/m^3",
    "added_mass_coefficient": "1",
    "crossflow_coefficient": "1",
    "skin_friction_coefficient": "1",
    "head_drag_coefficient": "1",
    "surge_added_mass_coefficient": "1",
    "contact_stiffness": "N/m",
    "contact_damping": "N s/m",
}

# Per-world parameters that must be strictly positive (masses, inertias, time constants, density); the
# others may be zero.
STRICTLY_POSITIVE_PARAMETERS = {
    "head_mass",
    "link1_mass",
    "link2_mass",
    "fin_mass",
    "head_inertia",
    "servo_time_constant",
    "servo_rate_limit",
    "fluid_density",
}

# Stability factor of the step-size rule, models.md 2.5: keep omega * dt below this for every stiff mode.
STABILITY_FACTOR = 0.2


@dataclass(frozen=True, kw_only=True)
class FishConfig:
    """Physical parameters of the four-link fish, its servo, the water and the tank.

    The body is a planar chain: a rigid head (link 0), the servo-driven first tail link (link 1), a link
    after the first spring-steel joint (link 2) and the caudal fin (link 3) after the second joint.

    Example:
        >>> cfg = FishConfig(head_drag_coefficient=1.2, tank_bounds=None)
        >>> model = Model.from_config(cfg, world_count=4, device="cpu", joint2_stiffness=[0.2, 0.3, 0.4, 0.5])
    """

    # --- geometry -----------------------------------------------------------------------------------
    head_length: float = 0.25
    """Length of the rigid head / body link 0 [m]. models.md 2.1 [guess]; total length 0.45 m [brief]."""
    link1_length: float = 0.07
    """Length of the servo-driven tail link 1 [m]. models.md 2.1 [guess]."""
    link2_length: float = 0.06
    """Length of link 2, between the two spring-steel joints [m]. models.md 2.1 [guess]."""
    fin_length: float = 0.07
    """Chord of the caudal fin, link 3 [m]. models.md 2.1 [guess]."""
    head_width: float = 0.09
    """Width of the head seen from above [m]. 450 x 90 x 94 mm [brief]."""
    head_depth: float = 0.094
    """Dorso-ventral depth of the head [m], sets its reactive mass per length. 450 x 90 x 94 mm [brief]."""
    link1_width: float = 0.04
    """Width of link 1 seen from above [m]: contact radius and wetted perimeter [guess]."""
    link1_depth: float = 0.06
    """Depth of link 1 [m] [guess]."""
    link2_width: float = 0.02
    """Width of link 2 seen from above [m] [guess]."""
    link2_depth: float = 0.04
    """Depth of link 2, the caudal peduncle [m] [guess]."""
    fin_thickness: float = 0.01
    """Thickness of the caudal fin seen from above [m], its contact diameter [guess]."""
    fin_span: float = 0.10
    """Span (depth) of the caudal fin s_f [m]; sets the trailing-edge reactive mass. models.md 2.1 [guess]."""

    # --- inertia ------------------------------------------------------------------------------------
    head_mass: float = 0.75
    """Mass of the head [kg]. models.md 2.3 mass split [guess]; total 0.88 kg [brief]."""
    link1_mass: float = 0.05
    """Mass of link 1 [kg]. models.md 2.3 [guess]."""
    link2_mass: float = 0.04
    """Mass of link 2 [kg]. models.md 2.3 [guess]."""
    fin_mass: float = 0.04
    """Mass of the caudal fin [kg]. models.md 2.3 [guess]."""
    head_inertia: float = 4.4e-3
    """Yaw moment of inertia of the head about its centre [kg m^2]; m (L^2 + w^2)/12. models.md 2.3 [calc].
    The tail links are thin bars, I = m L^2 / 12 about their centres [calc]."""

    # --- passive joints -----------------------------------------------------------------------------
    joint1_stiffness: float = 0.6
    """Stiffness of spring-steel joint 1 [N m/rad]; k = E w t^3/(12 l) with E = 200 GPa, w = 20 mm,
    l = 15 mm, t = 0.3 mm. models.md 2.3 [calc] (w, t, l are [guess]); the stiffer of the two rows, chosen
    in the calibration of docs/fish.md."""
    joint2_stiffness: float = 0.18
    """Stiffness of spring-steel joint 2, the fin joint [N m/rad]; t = 0.2 mm. models.md 2.3 [calc]; with the
    fin's inertia in water (9.6e-4 kg m^2, models.md 2.4.2) it resonates near 2.2 Hz, close to the beat."""
    joint1_damping: float = 1e-3
    """Viscous damping of joint 1 [N m s/rad]. models.md 2.3 [guess] (hydrodynamics dominate)."""
    joint2_damping: float = 1e-3
    """Viscous damping of joint 2 [N m s/rad]. models.md 2.3 [guess]."""

    # --- servo --------------------------------------------------------------------------------------
    servo_time_constant: float = 0.03
    """First-order lag of the servo tau_s [s]. models.md 2.1 [guess]."""
    servo_rate_limit: float = 7.0
    """Largest servo speed |d phi_0/dt| [rad/s]; 0.15 s/60 deg hobby servo. models.md 2.1 [guess] (5-10)."""

    # --- water --------------------------------------------------------------------------------------
    fluid: bool = True
    """Hydrodynamics on. ``False`` removes every fluid force and the added mass (vacuum / air tests)."""
    fluid_density: float = 1000.0
    """Density of water rho [kg/m^3]. models.md 2.3 [calc]."""
    added_mass_coefficient: float = 1.0
    """Factor beta of the reactive mass per length m(s) = (pi/4) rho h(s)^2 beta [1]. [L60, L71]."""
    crossflow_coefficient: float = 1.5
    """Crossflow drag coefficient C_n on the local depth [1]. models.md 2.3 [guess] (1.0-2.0)."""
    skin_friction_coefficient: float = 0.005
    """Skin-friction coefficient C_f on the wetted perimeter [1]. models.md 2.3 [calc]: between laminar
    1.328/sqrt(Re) = 0.0036 and turbulent 0.074 Re^-0.2 = 0.0070 at Re = 1.35e5."""
    head_drag_coefficient: float = 1.5
    """Form-drag coefficient C_D of the head on its frontal area [1]: the top of the 0.3-1.5 range of
    models.md 2.3 [guess] and the value of its calibration note (drag augmentation of a swimming body);
    calibrated in docs/fish.md so that the top speed over ACT_SPEC lands in 0.33-0.40 m/s."""
    surge_added_mass_coefficient: float = 0.1
    """Surge added-mass coefficient k_1 of the head, m_x = k_1 rho V_head [1]; prolate spheroid with
    a/b about 3. models.md 2.3 (recalled, Lamb)."""
    head_volume: float = 7.5e-4
    """Displaced volume of the head V_head [m^3]; a neutrally buoyant 0.75 kg head [calc]."""

    # --- tether -------------------------------------------------------------------------------------
    tether: bool = False
    """Hold the head in a rigid mount: the head centre and the heading stay fixed and the mount's force and
    moment are recorded in ``State.tether_force`` (the tethered-thrust check of models.md 2.4.4)."""

    # --- tank and contact ---------------------------------------------------------------------------
    tank_bounds: tuple[float, float, float, float] | None = (-2.0, 2.0, -1.0, 1.0)
    """Tank walls (x_min, x_max, y_min, y_max) [m] in the swim plane, or ``None`` for open water [guess]."""
    swim_depth: float = 0.1
    """Depth z_f of the swim plane [m] (z downwards from the surface) [guess]."""
    obstacles: tuple[tuple[float, float, float, float], ...] = ()
    """Spherical obstacles (x, y, z, radius) [m]; each cuts the swim plane in a circle of radius
    sqrt(R^2 - (z - z_f)^2). models.md 2.2."""
    contact_stiffness: float = 1000.0
    """Penalty contact stiffness k_c [N/m]. models.md 2.5 [guess]."""
    contact_damping: float = 10.0
    """Penalty contact damping c_c [N s/m] [guess]; about 0.1 of critical for the 2 kg fish."""

    # --- start pose and IMU -------------------------------------------------------------------------
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Head-centre position and heading (x [m], y [m], heading [rad]) at reset, body straight [guess]."""
    imu_noise: bool = False
    """Add white noise to the IMU channels of the observation (seeded per world)."""
    imu_yaw_noise_std: float = math.radians(0.5)
    """Standard deviation of the JY901B yaw angle noise [rad] [guess]: datasheet Z accuracy about 1 deg."""
    imu_gyro_noise_std: float = math.radians(0.05)
    """Standard deviation of the gyro z noise [rad/s] [guess]: datasheet stability 0.05 deg/s."""
    imu_accel_noise_std: float = 0.02
    """Standard deviation of the body-frame acceleration noise [m/s^2] [guess]: about 2 mg."""

    def __post_init__(self):
        positive_geometry = (
            ("head_length", "m"),
            ("link1_length", "m"),
            ("link2_length", "m"),
            ("fin_length", "m"),
            ("head_width", "m"),
            ("head_depth", "m"),
            ("link1_width", "m"),
            ("link1_depth", "m"),
            ("link2_width", "m"),
            ("link2_depth", "m"),
            ("fin_thickness", "m"),
            ("fin_span", "m"),
            ("head_volume", "m^3"),
        )
        for name, unit in positive_geometry:
            check_positive(f"FishConfig.{name}", getattr(self, name), unit)
        for name in PER_WORLD_PARAMETERS:
            check = check_positive if name in STRICTLY_POSITIVE_PARAMETERS else check_nonnegative
            check(f"FishConfig.{name}", getattr(self, name), PARAMETER_UNITS[name])
        check_scalar("FishConfig.swim_depth", self.swim_depth, "m")
        for name in ("imu_yaw_noise_std", "imu_gyro_noise_std", "imu_accel_noise_std"):
            check_nonnegative(f"FishConfig.{name}", getattr(self, name), "SI")
        for name in ("fluid", "imu_noise", "tether"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"FishConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if self.tank_bounds is not None:
            if len(self.tank_bounds) != 4:
                raise ValueError(
                    f"FishConfig.tank_bounds must be (x_min, x_max, y_min, y_max) [m] or None, got {self.tank_bounds!r}"
                )
            x0, x1, y0, y1 = (
                check_scalar(f"FishConfig.tank_bounds[{i}]", v, "m") for i, v in enumerate(self.tank_bounds)
            )
            if not (x1 > x0 and y1 > y0):
                raise ValueError(
                    f"FishConfig.tank_bounds needs x_min < x_max and y_min < y_max, got {self.tank_bounds!r}"
                )
        for i, sphere in enumerate(self.obstacles):
            if len(sphere) != 4:
                raise ValueError(f"FishConfig.obstacles[{i}] must be (x, y, z, radius) [m], got {sphere!r}")
            for j, v in enumerate(sphere[:3]):
                check_scalar(f"FishConfig.obstacles[{i}][{j}]", v, "m")
            check_positive(f"FishConfig.obstacles[{i}][3] (radius)", sphere[3], "m")
        if len(self.initial_pose) != 3:
            raise ValueError(
                f"FishConfig.initial_pose must be (x [m], y [m], heading [rad]), got {self.initial_pose!r}"
            )
        for i, (v, unit) in enumerate(zip(self.initial_pose, ("m", "m", "rad"), strict=True)):
            check_scalar(f"FishConfig.initial_pose[{i}]", v, unit)

    @property
    def total_length(self) -> float:
        """Nose-to-trailing-edge length of the straight fish [m]."""
        return self.head_length + self.link1_length + self.link2_length + self.fin_length

    @property
    def total_mass(self) -> float:
        """Structural mass of the fish [kg] (without added mass)."""
        return self.head_mass + self.link1_mass + self.link2_mass + self.fin_mass

    @property
    def head_frontal_area(self) -> float:
        """Frontal area A_f of the elliptic head section, pi/4 w h [m^2] (6.6e-3 m^2, models.md 2.3)."""
        return 0.25 * math.pi * self.head_width * self.head_depth

    def replace(self, **changes) -> FishConfig:
        """A copy with some fields changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(values)
        if unknown:
            raise ValueError(f"FishConfig has no field(s) {sorted(unknown)}")
        values.update(changes)
        return FishConfig(**values)
