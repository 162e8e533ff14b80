"""Configuration of the tendon-driven soft arm: a discrete Cosserat rod with four tendons.

Every default is in SI units and names its source: ``[brief]`` the paper's robot, ``[calc]`` derived here,
``[guess]`` an engineering guess to calibrate against hardware (../shared/research/models.md section 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from softsim.params import check_nonnegative, check_positive, check_scalar

STANDARD_GRAVITY = 9.80665
"""Standard gravity [m/s^2] (CGPM 1901)."""

#: Courant-type safety factor: the largest accepted dt as a fraction of the critical step 2/omega_max.
#: Measured here: the rod is stable up to about 0.95 of the estimate (tests/softsim/test_arm_validation.py).
DT_SAFETY = 0.9
#: Default dt as a fraction of the critical step (PyElastica's examples and ../shared/research/peers-rods.md
#: use Courant 0.5).
DT_DEFAULT_FRACTION = 0.5


@dataclass(frozen=True, kw_only=True)
class RodArmConfig:
    """Tendon-driven TPU soft arm as an equivalent solid Cosserat rod (models.md 1.1-1.5).

    The printed arm is compliant, so its material constants are those of an *equivalent* solid rod of
    the arm's outer section, sized so that about 20 N of tendon tension bends it about 45 degrees.
    """

    length: float = 0.300
    """Rod length L [m]. [brief]"""
    radius: float = 0.024
    """Outer radius r [m] (48 mm diameter). [brief]"""
    element_count: int = 40
    """Number of elements N (N + 1 nodes; dl = 7.5 mm at the default). models.md 1.1."""
    youngs_modulus: float = 5.756e5
    """Equivalent Young's modulus E [Pa]: EI_eff = 0.15 N m^2 on the 48 mm section. [guess], models.md 1.4."""
    poisson_ratio: float = 0.45
    """Poisson ratio nu; G = E / (2 (1 + nu)). [guess], models.md 1.4."""
    density: float = 276.3
    """Equivalent density rho [kg/m^3]: rho A = 0.5 kg/m (arm mass 0.15 kg). [guess], models.md 1.4."""
    shear_correction: float = 4.0 / 3.0
    """Shear coefficient alpha_c in S = diag(alpha_c G A, alpha_c G A, E A) (PyElastica default). [G18]"""
    axial_stiffness_scale: float = 1.0
    """Multiplier on E A; large values approach an inextensible rod (validation). [calc]"""
    shear_stiffness_scale: float = 1.0
    """Multiplier on alpha_c G A; large values approach an unshearable rod (validation). [calc]"""
    damping_ratio: float = 0.05
    """Structural damping ratio zeta_1 of the first bending mode; the exponential damper uses
    nu = 2 zeta_1 omega_1 for both translation and rotation. [guess], models.md 1.4-1.5."""
    gravity: tuple[float, float, float] = (0.0, 0.0, -STANDARD_GRAVITY)
    """Gravitational acceleration [m/s^2], lab frame (z up)."""
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Clamped base node position [m], lab frame."""
    base_quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    """Clamp frame as a unit quaternion (x, y, z, w) taking material to lab components. The default
    (a half turn about x) makes d3 point down (-z): the arm hangs from its base."""
    tendon_offset: float = 0.020
    """Radial offset r_t of every tendon from the centreline [m] (inside the 24 mm radius). [guess]"""
    tendon_angles: tuple[float, float, float, float] = (0.0, 90.0, 180.0, 270.0)
    """Angular positions phi_k of the four tendons in the d1-d2 plane [deg]. models.md 1.1."""
    tendon_stiffness: float = 2.0e4
    """Tendon axial stiffness k_t [N/m] (braided UHMWPE, 0.4-0.5 mm). [guess] 1e4-3e4, models.md 1.4."""
    tendon_pretension: float = 1.5
    """Tension of each tendon with the rod straight and every capstan at 0 [N]. [guess] 1-2 N."""
    capstan_radius: float = 0.010
    """Capstan radius r_c [m]: 1 rad of capstan pulls 10 mm of tendon. [guess] 5-10 mm."""
    capstan_angle_limit: float = 2.0 * math.pi
    """Largest commanded capstan angle magnitude [rad] (one turn, 63 mm of tendon each way). [guess]"""
    capstan_rate_limit: float = 6.0 * math.pi
    """Stepper speed limit [rad/s] (3 rev/s, NEMA 17 at 1/16 microstepping). [guess]"""
    capstan_accel_limit: float = 200.0
    """Stepper acceleration limit [rad/s^2]. [guess]"""
    capstan_gain: float = 50.0
    """Stepper position-loop gain k_p [1/s]: commanded rate k_p (theta_cmd - theta) near the target. [guess]"""
    tendon_slack: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Extra free length of each tendon [m] (creep/wear; shows as a dead band). models.md 1.6."""

    def __post_init__(self):
        check_positive("length", self.length, "m")
        check_positive("radius", self.radius, "m")
        if not isinstance(self.element_count, int) or self.element_count < 2:
            raise ValueError(f"element_count = {self.element_count!r} must be an integer >= 2")
        for name, unit in (
            ("youngs_modulus", "Pa"),
            ("density", "kg/m^3"),
            ("shear_correction", "1"),
            ("axial_stiffness_scale", "1"),
            ("shear_stiffness_scale", "1"),
            ("tendon_stiffness", "N/m"),
            ("capstan_radius", "m"),
            ("capstan_angle_limit", "rad"),
            ("capstan_rate_limit", "rad/s"),
            ("capstan_accel_limit", "rad/s^2"),
            ("capstan_gain", "1/s"),
        ):
            check_positive(name, getattr(self, name), unit)
        check_scalar("poisson_ratio", self.poisson_ratio, "1", low=-1.0, high=0.5, low_open=True)
        check_nonnegative("damping_ratio", self.damping_ratio, "1")
        check_nonnegative("tendon_pretension", self.tendon_pretension, "N")
        check_scalar("tendon_offset", self.tendon_offset, "m", low=0.0, high=self.radius)
        for name, n in (
            ("gravity", 3),
            ("base_position", 3),
            ("base_quaternion", 4),
            ("tendon_angles", 4),
            ("tendon_slack", 4),
        ):
            value = getattr(self, name)
            if len(value) != n:
                raise ValueError(f"{name} must have {n} components, got {len(value)}")
            for i, c in enumerate(value):
                check_scalar(f"{name}[{i}]", c, "")
        for i, s in enumerate(self.tendon_slack):
            check_nonnegative(f"tendon_slack[{i}]", s, "m")
        qn = math.sqrt(sum(c * c for c in self.base_quaternion))
        if abs(qn - 1.0) > 1e-6:
            raise ValueError(f"base_quaternion must be a unit quaternion, |q| = {qn}")

    # Derived section and stiffness quantities ([calc]).
    @property
    def area(self) -> float:
        """Cross-section area A = pi r^2 [m^2]."""
        return math.pi * self.radius**2

    @property
    def second_moment(self) -> float:
        """Area second moment I1 = I2 = pi r^4 / 4 [m^4]; I3 = 2 I1."""
        return math.pi * self.radius**4 / 4.0

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def shear_matrix(self) -> tuple[float, float, float]:
        """S = diag(alpha_c G A, alpha_c G A, E A) [N], scaled by the stiffness scales."""
        ga = self.shear_correction * self.shear_modulus * self.area * self.shear_stiffness_scale
        return (ga, ga, self.youngs_modulus * self.area * self.axial_stiffness_scale)

    @property
    def bend_matrix(self) -> tuple[float, float, float]:
        """B = diag(E I1, E I2, G I3) [N m^2]."""
        ei = self.youngs_modulus * self.second_moment
        return (ei, ei, self.shear_modulus * 2.0 * self.second_moment)

    @property
    def linear_density(self) -> float:
        """rho A [kg/m]."""
        return self.density * self.area

    @property
    def first_bending_frequency(self) -> float:
        """Euler-Bernoulli cantilever f_1 = (1.8751^2 / 2 pi) sqrt(EI / (rho A L^4)) [Hz]. models.md 1.7.5."""
        return 1.87510407**2 / (2.0 * math.pi) * math.sqrt(self.bend_matrix[0] / (self.linear_density * self.length**4))

    @property
    def damping_constant(self) -> float:
        """Exponential damper rate nu = 2 zeta_1 omega_1 [1/s] (mass-proportional; models.md 1.2)."""
        return 2.0 * self.damping_ratio * 2.0 * math.pi * self.first_bending_frequency

    @property
    def critical_dt(self) -> float:
        """Critical step 2 / omega_max of position Verlet [s] (models.md 1.5).

        omega_max is the largest of the axial and bending element modes 2 c / dl, the twist mode and the
        shear-rotation mode sqrt(S11 / (rho I1) + 4 S11 / (rho A dl^2)).
        """
        dl = self.length / self.element_count
        s, b = self.shear_matrix, self.bend_matrix
        rho_a, rho_i = self.linear_density, self.density * self.second_moment
        omega = max(
            2.0 * math.sqrt(s[2] / rho_a) / dl,  # axial
            2.0 * math.sqrt(b[0] / rho_i) / dl,  # bending rotation
            2.0 * math.sqrt(b[2] / (2.0 * rho_i)) / dl,  # twist
            math.sqrt(s[0] / rho_i + 4.0 * s[0] / (rho_a * dl * dl)),  # shear-rotation
        )
        return 2.0 / omega

    @property
    def max_dt(self) -> float:
        """Largest accepted time step [s]: DT_SAFETY x critical_dt."""
        return DT_SAFETY * self.critical_dt

    @property
    def default_dt(self) -> float:
        """Default time step [s]: DT_DEFAULT_FRACTION x critical_dt."""
        return DT_DEFAULT_FRACTION * self.critical_dt

    def check_dt(self, dt: float) -> float:
        """Return ``dt`` if it is positive and stable, else raise ``ValueError`` with the bound."""
        dt = check_positive("dt", dt, "s")
        if dt > self.max_dt:
            raise ValueError(
                f"dt = {dt:.4g} s exceeds the stability bound {self.max_dt:.4g} s of this rod "
                f"({DT_SAFETY} x the critical step {self.critical_dt:.4g} s of position Verlet; "
                f"element_count={self.element_count}, EA={self.shear_matrix[2]:.4g} N); use dt <= {self.max_dt:.4g} s"
            )
        return dt


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """Tip-pose camera of the lab (a depth camera tracking a marker), models.md 1.1 sensor model."""

    noise_std: float = 0.0
    """Standard deviation of the position noise per axis [m]. [guess] 1-2 mm on hardware."""
    latency: float = 0.0
    """Delay between the pose and its report [s], rounded to whole control periods. [guess] 30-60 ms."""

    def __post_init__(self):
        check_nonnegative("noise_std", self.noise_std, "m")
        check_nonnegative("latency", self.latency, "s")


LAB_CAMERA = CameraConfig(noise_std=1.0e-3, latency=0.04)
"""A camera like the lab's: 1 mm noise, 40 ms latency. [guess]"""

__all__ = ["LAB_CAMERA", "STANDARD_GRAVITY", "CameraConfig", "RodArmConfig"]
