"""The fish's radio link: wire format, gait limits and the APC220's byte budget.

Shared by the host bridge (:mod:`bridges.fish`) and the emulated STM32 firmware
(:mod:`bridges.emulators.fish`). The host sends the gait, (amplitude, frequency, bias) of the tail's
sinusoid, as an absolute setpoint at up to 10 Hz; the STM32 generates ``servo = bias + amplitude x
sin(2 pi f t)`` itself (research/bridges.md 2), reads its JY901B IMU on its own UART (:mod:`bridges.jy901b`)
and answers every host frame with one compact TELEMETRY frame. It never talks unasked, which suits the
half-duplex radio. Frames are :mod:`bridges.framing`'s; docs/bridges.md has every message byte by byte.

The APC220 runs at 9600 baud 8N1: 960 B/s shared by both directions. bridges.md 2 plans for at most
40-50 % of it; :func:`link_budget` computes a stream's share from the frames' sizes on the wire and
:meth:`LinkBudget.check` refuses a stream over the limit (``link_budget``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from bridges.errors import ConfigError, LimitViolation
from bridges.framing import encode_frame


class MsgType(IntEnum):
    """Message types of the fish link. Host to device below 0x80, device to host from 0x80."""

    HELLO = 0x01
    """Host asks for the identity (empty body); answered by IDENT."""
    ARM = 0x02
    """Host enables the tail (empty body); the gait stays (0, f, 0) until a SET_GAIT."""
    DISARM = 0x03
    """Host stops the tail (empty body): amplitude 0, tail neutral (bias 0)."""
    HEARTBEAT = 0x10
    """Host keeps the link alive (empty body)."""
    SET_GAIT = 0x11
    """Host sets the gait (:data:`SET_GAIT_BODY`)."""
    IDENT = 0x81
    """Device identity and limits (:data:`IDENT_BODY`), answering HELLO."""
    TELEMETRY = 0x90
    """Device state, IMU and servo, answering every other host frame (:data:`TELEMETRY_BODY`)."""


HOST_TYPES = frozenset(t for t in MsgType if t < 0x80)
"""Messages the host sends."""


class Result(IntEnum):
    """The device's verdict on a host frame (TELEMETRY ``result``); codes from 16 are limits, in the order
    they are checked."""

    ACCEPTED = 0
    MALFORMED = 1
    UNKNOWN_TYPE = 2
    NOT_ARMED = 3
    """SET_GAIT before ARM (after boot or DISARM)."""
    AMPLITUDE = 16
    FREQUENCY = 17
    BIAS = 18

    @property
    def reason(self) -> str:
        """Lower-case name, e.g. ``"amplitude"``."""
        return self.name.lower()


LIMIT_ORDER = tuple(r.reason for r in Result if r >= 16)
"""Gait limits in the order both sides check them."""

FLAG_ARMED = 0x01
"""TELEMETRY flag: the tail follows the gait."""
FLAG_WATCHDOG = 0x02
"""TELEMETRY flag: the watchdog zeroed the gait (no valid frame for ``watchdog_s``); cleared by the next
accepted SET_GAIT or ARM."""
FLAG_IMU_STALE = 0x04
"""TELEMETRY flag: no valid IMU frame for ``imu_stale_s``; the IMU fields hold the last values."""

SET_GAIT_BODY = struct.Struct("<HHh")
"""SET_GAIT (6 bytes): amplitude_cdeg u16 [0.01 deg], frequency_mhz u16 [mHz], bias_cdeg i16 [0.01 deg]."""
IDENT_BODY = struct.Struct("<HIBBHHHHHH")
"""IDENT (20 bytes): echo_seq u16, device_id u32, firmware major u8, minor u8, boot_id u16,
amplitude_max_cdeg u16, frequency_min_mhz u16, frequency_max_mhz u16, bias_max_cdeg u16, watchdog_ms u16."""
TELEMETRY_BODY = struct.Struct("<HBBHHhhhhh")
"""TELEMETRY (18 bytes): echo_seq u16 (the answered frame's seq), result u8, flags u8, boot_id u16,
time_ms u16 (device clock, wraps), roll, pitch, yaw i16 (JY901B units, x 180 deg / 32768), yaw_rate i16
(JY901B gyro z, x 2000 deg/s / 32768), servo_cdeg i16 (the servo command bias + A sin(psi) [0.01 deg])."""

ANGLE_LSB_RAD = math.pi / 32768.0
"""One JY901B angle unit [rad]."""
RATE_LSB_RAD_S = math.radians(2000.0) / 32768.0
"""One JY901B gyro unit [rad/s]."""

APC220_UART_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600)
"""UART rates the APC220 can be set to [baud] (bridges.md 2: ``WR ... <uart>`` codes 0-6)."""

DEFAULT_BAUDRATE = 9600
"""The APC220's rate on the fish (bridges.md 2) [baud]."""


def cdeg(angle_rad: float) -> int:
    """An angle [rad] in whole hundredths of a degree (the wire's unit)."""
    return round(math.degrees(angle_rad) * 100.0)


def _act_spec():
    from softsim.fish.observe import ACT_SPEC

    return ACT_SPEC


@dataclass(frozen=True, kw_only=True)
class GaitLimits:
    """Limits of the gait, checked by the host and again by the STM32.

    Defaults: softsim's fish actions (``softsim.fish.observe.ACT_SPEC``, models.md 2.3 [guess]):
    amplitude <= 30 deg, frequency 0.5-3 Hz, bias within +-30 deg.

    Raises:
        ConfigError: naming the field, on a value outside softsim's range or not a whole number of wire
            units (0.01 deg, mHz).
    """

    amplitude_max_rad: float | None = None
    """Largest amplitude [rad] (limit ``amplitude``: 0 <= A <= max); None: ACT_SPEC's 30 deg."""
    frequency_min_hz: float | None = None
    """Lowest beat frequency [Hz] (limit ``frequency``); None: ACT_SPEC's 0.5 Hz."""
    frequency_max_hz: float | None = None
    """Highest beat frequency [Hz] (limit ``frequency``); None: ACT_SPEC's 3 Hz."""
    bias_max_rad: float | None = None
    """Largest |bias| [rad] (limit ``bias``); None: ACT_SPEC's 30 deg."""

    def __post_init__(self):
        spec = _act_spec()
        defaults = {
            "amplitude_max_rad": (spec.high[0], 0.0, spec.high[0]),
            "frequency_min_hz": (spec.low[1], spec.low[1], spec.high[1]),
            "frequency_max_hz": (spec.high[1], spec.low[1], spec.high[1]),
            "bias_max_rad": (spec.high[2], 0.0, spec.high[2]),
        }
        for name, (default, low, high) in defaults.items():
            v = getattr(self, name)
            if v is None:
                object.__setattr__(self, name, float(default))
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not low <= v <= high:
                raise ConfigError(f"{name} = {v!r} must lie in [{low:g}, {high:g}] (softsim's fish, ACT_SPEC)")
        if self.frequency_min_hz > self.frequency_max_hz:
            raise ConfigError("frequency_min_hz must not exceed frequency_max_hz")
        for name in ("amplitude_max_rad", "bias_max_rad"):
            x = math.degrees(getattr(self, name)) * 100
            if not math.isclose(x, round(x), abs_tol=1e-6):
                raise ConfigError(f"{name} must be a whole number of 0.01 deg")
        for name in ("frequency_min_hz", "frequency_max_hz"):
            if not math.isclose(getattr(self, name) * 1000, round(getattr(self, name) * 1000), abs_tol=1e-6):
                raise ConfigError(f"{name} must be a whole number of mHz")

    @property
    def wire(self) -> tuple[int, int, int, int]:
        """(amplitude_max_cdeg, frequency_min_mhz, frequency_max_mhz, bias_max_cdeg)."""
        return (
            cdeg(self.amplitude_max_rad),
            round(self.frequency_min_hz * 1000),
            round(self.frequency_max_hz * 1000),
            cdeg(self.bias_max_rad),
        )


@dataclass(frozen=True)
class Gait:
    """One gait as the wire carries it."""

    amplitude_cdeg: int
    frequency_mhz: int
    bias_cdeg: int

    def body(self) -> bytes:
        """The SET_GAIT body."""
        return SET_GAIT_BODY.pack(self.amplitude_cdeg, self.frequency_mhz, self.bias_cdeg)

    @property
    def si(self) -> tuple[float, float, float]:
        """(amplitude [rad], frequency [Hz], bias [rad])."""
        return (
            math.radians(self.amplitude_cdeg / 100.0),
            self.frequency_mhz / 1000.0,
            math.radians(self.bias_cdeg / 100.0),
        )


def encode_gait(amplitude_rad: float, frequency_hz: float, bias_rad: float, limits: GaitLimits) -> Gait:
    """Check a gait against ``limits`` and convert it to wire units.

    Each value is checked in SI units first, then rounded to the wire's 0.01 deg and 1 mHz (the servo's
    resolution is coarser), so a value over a limit is refused and never rounded into range.

    Raises:
        LimitViolation: ``amplitude``, ``frequency`` or ``bias``, in that order.
    """
    checks = (
        ("amplitude", amplitude_rad, 0.0, limits.amplitude_max_rad, "rad"),
        ("frequency", frequency_hz, limits.frequency_min_hz, limits.frequency_max_hz, "Hz"),
        ("bias", bias_rad, -limits.bias_max_rad, limits.bias_max_rad, "rad"),
    )
    for name, value, low, high, unit in checks:
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if not ok or not low <= value <= high:
            raise LimitViolation(name, value, (low, high), unit, "outside [min, max]")
    return Gait(cdeg(amplitude_rad), round(frequency_hz * 1000), cdeg(bias_rad))


def frame_bytes(payload_bytes: int) -> int:
    """Bytes on the wire of a frame with ``payload_bytes`` of payload (COBS and delimiter included)."""
    return len(encode_frame(0, 0, bytes(payload_bytes)))


@dataclass(frozen=True)
class LinkBudget:
    """A gait stream's share of the radio, from the frames' sizes on the wire."""

    rate_hz: float
    """Host frames per second (each answered by one TELEMETRY)."""
    baudrate: int
    """UART rate [baud], 8N1: 10 bits per byte."""
    host_frame_bytes: int
    """SET_GAIT on the wire [bytes]."""
    telemetry_frame_bytes: int
    """TELEMETRY on the wire [bytes]."""

    @property
    def capacity_bytes_per_s(self) -> float:
        """What the half-duplex link carries, both directions together [B/s]."""
        return self.baudrate / 10.0

    @property
    def bytes_per_s(self) -> float:
        """What the stream uses, both directions [B/s]."""
        return self.rate_hz * (self.host_frame_bytes + self.telemetry_frame_bytes)

    @property
    def utilisation(self) -> float:
        """Share of the link the stream uses [1]."""
        return self.bytes_per_s / self.capacity_bytes_per_s

    def check(self, max_fraction: float) -> None:
        """Raise :class:`~bridges.errors.LimitViolation` (``link_budget``) if the stream uses more than
        ``max_fraction`` of the link."""
        if self.utilisation >= max_fraction:
            raise LimitViolation(
                "link_budget",
                round(self.utilisation, 4),
                max_fraction,
                "of the link",
                f"{self.rate_hz:g} Hz x ({self.host_frame_bytes} + {self.telemetry_frame_bytes}) B = "
                f"{self.bytes_per_s:g} B/s of {self.capacity_bytes_per_s:g} B/s at {self.baudrate} baud",
            )


def link_budget(rate_hz: float, baudrate: int = DEFAULT_BAUDRATE) -> LinkBudget:
    """The budget of SET_GAIT frames at ``rate_hz``, each answered by TELEMETRY, at ``baudrate``."""
    return LinkBudget(rate_hz, baudrate, frame_bytes(SET_GAIT_BODY.size), frame_bytes(TELEMETRY_BODY.size))


def result_name(code: int) -> str:
    """The reason of a result code, or ``"unknown (N)"``."""
    try:
        return Result(code).reason
    except ValueError:
        return f"unknown ({code})"
