"""The tendon arm's stepper controller: wire format, motor geometry and motion limits.

Shared by the host bridge (:mod:`bridges.arm`) and the emulated firmware (:mod:`bridges.emulators.arm`).
Four NEMA 17 steppers wind the four tendons on capstans (research/bridges.md 3). The host commands
absolute microstep targets with a speed and an acceleration limit; the controller ramps each motor
trapezoidally to its target (AccelStepper's pattern, bridges.md 3.1), within soft limits it checks
itself. Frames are :mod:`bridges.framing`'s, over USB serial; docs/bridges.md has every message byte by
byte.

Units on the wire are integers: microsteps, microsteps/s, microsteps/s^2, micrometres. The host works in
radians of capstan angle: ``usteps = angle x steps_per_rev x microsteps / (2 pi)``, and a capstan of
radius r pulls ``r x angle`` of tendon (bridges.md 3.2).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from bridges.errors import ConfigError, LimitViolation

MOTOR_COUNT = 4
"""Steppers, one per tendon (softsim's arm has four tendons)."""


class MsgType(IntEnum):
    """Message types of the arm link. Host to device below 0x80, device to host from 0x80."""

    HELLO = 0x01
    """Host asks for the identity (empty body); answered by IDENT."""
    CONFIG = 0x02
    """Host sets soft limits, top speed and acceleration (:data:`CONFIG_BODY`); refused while armed."""
    HOME = 0x03
    """Host starts homing every motor (empty body); clears a step-loss fault; disarms."""
    ARM = 0x04
    """Host enables motion (empty body): targets are accepted from now on; needs CONFIG and homing."""
    DISARM = 0x05
    """Host stops motion (empty body): every motor decelerates and holds (drivers stay energised)."""
    HEARTBEAT = 0x10
    """Host keeps the link alive (empty body)."""
    SET_TARGETS = 0x11
    """Host sets absolute targets with speed and acceleration limits (:data:`SET_TARGETS_BODY`)."""
    IDENT = 0x81
    """Device identity, geometry and hard limits (:data:`IDENT_BODY`), answering HELLO."""
    STATE = 0x90
    """Device state and the verdict on the frame it answers (:data:`STATE_HEAD`, :data:`STATE_MOTOR`)."""


HOST_TYPES = frozenset(t for t in MsgType if t < 0x80)
"""Messages the host sends."""


class Result(IntEnum):
    """The device's verdict on a host frame (STATE ``result``). Codes from 16 are limits, in the order
    they are checked; ``reason`` is the name used in logs and in :class:`~bridges.errors.LimitViolation`."""

    ACCEPTED = 0
    MALFORMED = 1
    """Wrong body length."""
    UNKNOWN_TYPE = 2
    NOT_CONFIGURED = 3
    """No CONFIG since boot."""
    NOT_HOMED = 4
    """A motor's position is unknown (after boot or a step loss): HOME first."""
    NOT_ARMED = 5
    """Targets need ARM (after boot, DISARM, the watchdog or a fault)."""
    FAULT = 6
    """A step loss was detected: HOME clears it."""
    HOMING = 7
    """Homing is running."""
    ARMED = 8
    """CONFIG while armed: DISARM first."""
    SOFT_LIMIT_MIN = 16
    SOFT_LIMIT_MAX = 17
    SPEED = 18
    ACCELERATION = 19
    TRAVEL = 20
    """CONFIG: a soft range outside the firmware's travel, or min above max."""

    @property
    def reason(self) -> str:
        """Lower-case name, e.g. ``"soft_limit_max"``."""
        return self.name.lower()


LIMIT_ORDER = tuple(r.reason for r in Result if 16 <= r < 20)
"""Limits of SET_TARGETS in the order both sides check them (per motor 0..3 for the soft limits)."""

# STATE flags (device) and per-motor flags
STATE_CONFIGURED = 0x01
STATE_HOMED = 0x02
"""Every motor is homed."""
STATE_HOMING = 0x04
STATE_ARMED = 0x08
STATE_WATCHDOG = 0x10
"""The watchdog stopped the motors since the last ARM (no valid frame for ``watchdog_s``)."""
STATE_FAULT = 0x20
"""A step loss was detected since the last HOME."""

MOTOR_MOVING = 0x01
MOTOR_HOMED = 0x02
MOTOR_STALL = 0x04
"""The driver's stall flag (StallGuard-class DIAG output) went up since the last HOME."""
MOTOR_STEP_LOSS = 0x08
"""Step loss detected on this motor (stall flag, or encoder and step count disagree)."""

IDENT_BODY = struct.Struct("<HIBBBHBHHHIIIB")
"""IDENT (31 bytes): echo_seq u16, device_id u32, firmware major u8, minor u8, motor_count u8,
steps_per_rev u16, microsteps u8, capstan_radius_um u16, encoder_counts_per_rev u16 (0: no encoder),
boot_id u16, travel_usteps u32 (targets and soft limits within +-travel), max_speed_usteps_s u32,
max_accel_usteps_s2 u32, stall_detection u8 (1: the drivers report stalls)."""
CONFIG_BODY = struct.Struct("<4i4iII")
"""CONFIG (40 bytes): soft_min_usteps i32 x 4, soft_max_usteps i32 x 4, max_speed_usteps_s u32,
max_accel_usteps_s2 u32."""
SET_TARGETS_BODY = struct.Struct("<4iII")
"""SET_TARGETS (24 bytes): target_usteps i32 x 4, speed_usteps_s u32, accel_usteps_s2 u32."""
STATE_HEAD = struct.Struct("<HBBBHI")
"""STATE, first 11 bytes: echo_seq u16 (the answered frame's seq), echo_type u8, result u8
(:class:`Result`), flags u8 (``STATE_*``), boot_id u16, uptime_ms u32."""
STATE_MOTOR = struct.Struct("<iiB")
"""STATE, then 9 bytes per motor: position_usteps i32 (step count), encoder_usteps i32 (the encoder's
reading in microsteps; the step count without an encoder), flags u8 (``MOTOR_*``)."""
STATE_BYTES = STATE_HEAD.size + MOTOR_COUNT * STATE_MOTOR.size
"""Length of a STATE body (47 bytes)."""


@dataclass(frozen=True, kw_only=True)
class MotorGeometry:
    """Steps, microsteps and capstan of each motor (the same for all four).

    Raises:
        ConfigError: naming the field.
    """

    steps_per_rev: int = 200
    """Full steps per revolution: 1.8 deg NEMA 17 (bridges.md 3.2: 200 steps x 16 microsteps)."""
    microsteps: int = 16
    """Microsteps per full step (bridges.md 3.2; 1/16 on a TMC2209- or A4988-class driver)."""
    capstan_radius_m: float = 0.010
    """Capstan radius [m]: softsim's ``RodArmConfig.capstan_radius`` (10 mm, [guess] 5-10 mm there;
    bridges.md 3.2 uses 5 mm in its example). Whole micrometres on the wire."""

    def __post_init__(self):
        for name, high in (("steps_per_rev", 0xFFFF), ("microsteps", 0xFF)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= high:
                raise ConfigError(f"{name} = {v!r} must be an integer in 1..{high}")
        r = self.capstan_radius_m
        if not isinstance(r, int | float) or not math.isfinite(r) or not 0 < r <= 0.065:
            raise ConfigError(f"capstan_radius_m = {r!r} m must lie in (0, 0.065] (whole um up to 65535 um)")
        if not math.isclose(r * 1e6, round(r * 1e6), abs_tol=1e-6):
            raise ConfigError(f"capstan_radius_m = {r!r} m must be a whole number of micrometres")

    @property
    def usteps_per_rev(self) -> int:
        """Microsteps per capstan revolution."""
        return self.steps_per_rev * self.microsteps

    @property
    def usteps_per_rad(self) -> float:
        """Microsteps per radian of capstan angle."""
        return self.usteps_per_rev / (2.0 * math.pi)

    @property
    def radius_um(self) -> int:
        """Capstan radius in whole micrometres (IDENT)."""
        return round(self.capstan_radius_m * 1e6)

    def to_rad(self, usteps: float) -> float:
        """Capstan angle [rad] of ``usteps`` microsteps."""
        return usteps / self.usteps_per_rad

    def tendon_m(self, usteps: float) -> float:
        """Tendon wound in [m] by ``usteps`` microsteps (r x angle)."""
        return self.capstan_radius_m * self.to_rad(usteps)


def _rod_arm_defaults() -> tuple[float, float, float]:
    """softsim's arm: capstan angle, rate and acceleration limits [rad, rad/s, rad/s^2]."""
    from softsim.arm.config import RodArmConfig

    rod = RodArmConfig()
    return rod.capstan_angle_limit, rod.capstan_rate_limit, rod.capstan_accel_limit


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """Soft limits and motion limits in microsteps, as CONFIG carries them.

    Raises:
        ConfigError: naming the field (non-integer, min above max, non-positive speed or acceleration).
    """

    soft_min_usteps: tuple[int, ...]
    """Lowest target per motor [usteps]."""
    soft_max_usteps: tuple[int, ...]
    """Highest target per motor [usteps]."""
    max_speed_usteps_s: int
    """Top speed of any move [usteps/s]."""
    max_accel_usteps_s2: int
    """Acceleration and deceleration of any move [usteps/s^2]; the watchdog and DISARM stop at it."""

    def __post_init__(self):
        for name in ("soft_min_usteps", "soft_max_usteps"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != MOTOR_COUNT or not all(_is_int(x) for x in v):
                raise ConfigError(f"{name} = {v!r} must be a tuple of {MOTOR_COUNT} integers")
            if not all(-(2**31) <= x < 2**31 for x in v):
                raise ConfigError(f"{name} = {v!r} must fit int32")
        for k, (lo, hi) in enumerate(zip(self.soft_min_usteps, self.soft_max_usteps, strict=True)):
            if lo > hi:
                raise ConfigError(f"soft_min_usteps[{k}] = {lo} exceeds soft_max_usteps[{k}] = {hi}")
        for name in ("max_speed_usteps_s", "max_accel_usteps_s2"):
            v = getattr(self, name)
            if not _is_int(v) or not 1 <= v < 2**32:
                raise ConfigError(f"{name} = {v!r} must be an integer in 1..2**32 - 1")

    @classmethod
    def from_rod_arm(cls, geometry: MotorGeometry | None = None, **changes) -> MotionLimits:
        """softsim's arm (``RodArmConfig``): soft limits at +-``capstan_angle_limit`` (one turn), top speed
        ``capstan_rate_limit`` (3 rev/s), acceleration ``capstan_accel_limit``, each converted to whole
        microsteps, rounded towards zero so that no limit grows. ``changes`` override fields."""
        g = geometry if geometry is not None else MotorGeometry()
        angle, rate, accel = _rod_arm_defaults()
        travel = math.floor(angle * g.usteps_per_rad + 1e-9)
        values = dict(
            soft_min_usteps=(-travel,) * MOTOR_COUNT,
            soft_max_usteps=(travel,) * MOTOR_COUNT,
            max_speed_usteps_s=math.floor(rate * g.usteps_per_rad + 1e-9),
            max_accel_usteps_s2=math.floor(accel * g.usteps_per_rad + 1e-9),
        )
        values.update(changes)
        return cls(**values)

    def body(self) -> bytes:
        """The CONFIG body."""
        return CONFIG_BODY.pack(
            *self.soft_min_usteps, *self.soft_max_usteps, self.max_speed_usteps_s, self.max_accel_usteps_s2
        )


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class Targets:
    """One SET_TARGETS as the wire carries it."""

    usteps: tuple[int, int, int, int]
    """Absolute targets [usteps]."""
    speed_usteps_s: int
    """Speed limit of this move [usteps/s]."""
    accel_usteps_s2: int
    """Acceleration limit of this move [usteps/s^2]."""

    def body(self) -> bytes:
        """The SET_TARGETS body."""
        return SET_TARGETS_BODY.pack(*self.usteps, self.speed_usteps_s, self.accel_usteps_s2)


def encode_targets(
    angles_rad, speed_rad_s: float, accel_rad_s2: float, limits: MotionLimits, geometry: MotorGeometry
) -> Targets:
    """Check capstan angles and move limits against ``limits`` and convert them to microsteps.

    Each value is checked in radians first, then rounded to the nearest microstep (the stepper's
    resolution: 2 pi / 3200 rad = 1.96 mrad by default), so a value over a limit is refused and never
    rounded into range. Order: per motor ``soft_limit_min`` and ``soft_limit_max``, then ``speed`` and
    ``acceleration`` (:data:`LIMIT_ORDER`).

    Raises:
        LimitViolation: naming the limit; ``detail`` names the motor.
        ValueError: on a wrong number of angles.
    """
    angles = tuple(angles_rad)
    if len(angles) != MOTOR_COUNT:
        raise ValueError(f"{len(angles)} capstan angles given, {MOTOR_COUNT} needed")
    k = geometry.usteps_per_rad
    usteps = []
    for m, a in enumerate(angles):
        lo, hi = limits.soft_min_usteps[m] / k, limits.soft_max_usteps[m] / k
        if not isinstance(a, int | float) or not math.isfinite(a):
            raise LimitViolation("soft_limit_min", a, lo, "rad", f"motor {m}: not a finite angle")
        if a < lo:
            raise LimitViolation("soft_limit_min", a, lo, "rad", f"motor {m}")
        if a > hi:
            raise LimitViolation("soft_limit_max", a, hi, "rad", f"motor {m}")
        usteps.append(round(a * k))
    rates = []
    for name, value, top, unit in (
        ("speed", speed_rad_s, limits.max_speed_usteps_s, "rad/s"),
        ("acceleration", accel_rad_s2, limits.max_accel_usteps_s2, "rad/s^2"),
    ):
        ok = isinstance(value, int | float) and math.isfinite(value) and 0 < value <= top / k
        if not ok or round(value * k) < 1:
            raise LimitViolation(name, value, top / k, unit, f"must lie in [1 ustep{unit[3:]}, max]")
        rates.append(round(value * k))
    return Targets(tuple(usteps), *rates)


@dataclass(frozen=True)
class ArmIdentity:
    """What IDENT tells about the stepper controller (:data:`IDENT_BODY`)."""

    echo_seq: int
    device_id: int
    firmware_version: tuple[int, int]
    motor_count: int
    steps_per_rev: int
    microsteps: int
    capstan_radius_um: int
    encoder_counts_per_rev: int
    """0: no encoder (step loss from the stall flag only)."""
    boot_id: int
    travel_usteps: int
    max_speed_usteps_s: int
    max_accel_usteps_s2: int
    stall_detection: bool

    @classmethod
    def unpack(cls, body: bytes) -> ArmIdentity:
        """Decode an IDENT body."""
        echo, dev, major, minor, motors, spr, micro, radius, cpr, boot, travel, speed, accel, stall = IDENT_BODY.unpack(
            body
        )
        return cls(echo, dev, (major, minor), motors, spr, micro, radius, cpr, boot, travel, speed, accel, bool(stall))

    def check(self, geometry: MotorGeometry, limits: MotionLimits, name: str = "arm") -> None:
        """Refuse a host configuration the device does not match: another geometry, soft limits beyond
        its travel, or a top speed or acceleration above its own.

        Raises:
            ConfigError: naming the field.
        """
        for field_name, mine, theirs in (
            ("motor_count", MOTOR_COUNT, self.motor_count),
            ("steps_per_rev", geometry.steps_per_rev, self.steps_per_rev),
            ("microsteps", geometry.microsteps, self.microsteps),
            ("capstan_radius_m", geometry.radius_um, self.capstan_radius_um),
        ):
            if mine != theirs:
                raise ConfigError(f"{name}: geometry {field_name} = {mine} but the device reports {theirs}")
        if min(limits.soft_min_usteps) < -self.travel_usteps or max(limits.soft_max_usteps) > self.travel_usteps:
            raise ConfigError(f"{name}: the soft limits exceed the device's travel of +-{self.travel_usteps} usteps")
        for field_name, mine, theirs in (
            ("max_speed_usteps_s", limits.max_speed_usteps_s, self.max_speed_usteps_s),
            ("max_accel_usteps_s2", limits.max_accel_usteps_s2, self.max_accel_usteps_s2),
        ):
            if mine > theirs:
                raise ConfigError(f"{name}: {field_name} = {mine} exceeds the device's {theirs}")

    def describe(self) -> str:
        """One line for a person."""
        encoder = f"encoder {self.encoder_counts_per_rev} counts/rev" if self.encoder_counts_per_rev else "no encoder"
        return (
            f"device 0x{self.device_id:08X}, firmware {self.firmware_version[0]}.{self.firmware_version[1]}, "
            f"{self.motor_count} motors, {self.steps_per_rev} steps/rev x {self.microsteps}, capstan "
            f"{self.capstan_radius_um} um, {encoder}, stall flag {'on' if self.stall_detection else 'off'}, "
            f"travel +-{self.travel_usteps} usteps, boot 0x{self.boot_id:04X}"
        )


def result_name(code: int) -> str:
    """The reason of a result code, or ``"unknown (N)"``."""
    try:
        return Result(code).reason
    except ValueError:
        return f"unknown ({code})"
