"""The WitMotion JY901B IMU's serial frames: an encoder (the emulated sensor) and a parser with resync.

research/bridges.md section 1 (the WIT standard protocol). Every output frame is 11 bytes::

    0x55 | type | D0L D0H | D1L D1H | D2L D2H | D3L D3H | sum

with four little-endian ``int16`` values and ``sum`` the low 8 bits of the sum of the first 10 bytes.
Values scale as ``int16 / 32768 x range``: acceleration 16 g, angular rate 2000 deg/s, angle 180 deg; D3
of the acceleration and rate frames is the temperature x 100 [degC]. The stream is binary, at 9600 baud
by default.

:class:`Jy901bParser` takes bytes as the UART delivers them: it scans for 0x55, takes 11 bytes, checks
the type and the sum, and on a failure drops that one 0x55 byte and scans on (bridges.md 1, "parser
design"). So it resynchronises after garbage, a truncated frame or a flipped bit, and a frame split across
reads is completed by the next read. The 8-bit sum catches every single flipped bit in a frame, but two
flips can cancel (+2^k in one byte, -2^k in another); that is why the IMU sits on the STM32's own short
UART and the radio carries CRC-16 frames (:mod:`bridges.framing`).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass
from enum import IntEnum

HEADER = 0x55
"""First byte of every frame."""

FRAME_BYTES = 11
"""Length of a frame: header, type, 8 data bytes, checksum."""

VALUES = struct.Struct("<4h")
"""The four little-endian int16 values of a frame's data."""

STANDARD_GRAVITY = 9.80665
"""g [m/s^2] (the sensor reports acceleration in g)."""

ACCEL_RANGE_G = 16.0
"""Accelerometer full scale [g] (0x51 frames)."""

GYRO_RANGE_DPS = 2000.0
"""Gyro full scale [deg/s] (0x52 frames)."""

ANGLE_RANGE_DEG = 180.0
"""Angle full scale [deg] (0x53 frames)."""


class FrameType(IntEnum):
    """Output frame types of the WIT protocol (bridges.md 1); the parser accepts these and no others."""

    TIME = 0x50
    ACCEL = 0x51
    """Acceleration x, y, z [x 16 g / 32768], temperature [/100 degC]."""
    GYRO = 0x52
    """Angular rate x, y, z [x 2000 deg/s / 32768], temperature [/100 degC]."""
    ANGLE = 0x53
    """Roll, pitch, yaw [x 180 deg / 32768], firmware version (newer firmware) or temperature."""
    MAGNETIC = 0x54
    PORT = 0x55
    PRESSURE = 0x56
    GPS_POSITION = 0x57
    GPS_SPEED = 0x58
    QUATERNION = 0x59
    GPS_ACCURACY = 0x5A
    REGISTER = 0x71
    """Answer to a register read (``FF AA 27 REG 00``): 8 registers from the one asked."""


KNOWN_TYPES = frozenset(int(t) for t in FrameType)
"""Type bytes the parser accepts."""


def checksum(data: bytes) -> int:
    """Low 8 bits of the sum of ``data`` (the first 10 bytes of a frame)."""
    return sum(data) & 0xFF


@dataclass(frozen=True, slots=True)
class ImuFrame:
    """One frame from the sensor."""

    frame_type: int
    """Type byte (:class:`FrameType`)."""
    data: bytes
    """The 8 data bytes."""

    @property
    def values(self) -> tuple[int, int, int, int]:
        """The four int16 values, raw."""
        return VALUES.unpack(self.data)

    def to_bytes(self) -> bytes:
        """The frame's 11 bytes on the wire."""
        head = bytes((HEADER, self.frame_type)) + self.data
        return head + bytes((checksum(head),))

    def to_si(self) -> tuple[float, float, float, float]:
        """Values in SI units: acceleration [m/s^2] x, y, z and temperature [degC]; angular rate [rad/s]
        x, y, z and temperature [degC]; angle [rad] roll, pitch, yaw and the raw D3.

        Raises:
            ValueError: for a type without a scaling here (time, magnetic field, ...).
        """
        d0, d1, d2, d3 = self.values
        if self.frame_type == FrameType.ACCEL:
            k = ACCEL_RANGE_G * STANDARD_GRAVITY / 32768.0
            return d0 * k, d1 * k, d2 * k, d3 / 100.0
        if self.frame_type == FrameType.GYRO:
            k = math.radians(GYRO_RANGE_DPS) / 32768.0
            return d0 * k, d1 * k, d2 * k, d3 / 100.0
        if self.frame_type == FrameType.ANGLE:
            k = math.radians(ANGLE_RANGE_DEG) / 32768.0
            return d0 * k, d1 * k, d2 * k, float(d3)
        raise ValueError(f"no SI scaling for frame type 0x{self.frame_type:02X}")


def encode(frame_type: int, values) -> bytes:
    """The 11 bytes of a frame carrying four raw int16 ``values``.

    Raises:
        ValueError: on a type outside 0..255 or a value outside int16.
    """
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f"frame_type = {frame_type!r} must lie in 0..255")
    try:
        data = VALUES.pack(*values)
    except struct.error as err:
        raise ValueError(f"values = {tuple(values)!r} must be four int16: {err}") from None
    return ImuFrame(frame_type, data).to_bytes()


def _raw(value: float, full_scale: float) -> int:
    """``value / full_scale x 32768``, saturated to int16 as the sensor saturates."""
    return max(-32768, min(32767, round(value / full_scale * 32768.0)))


def accel_frame(ax: float, ay: float, az: float, temperature_c: float = 25.0) -> bytes:
    """A 0x51 frame for an acceleration [m/s^2] (body frame) and temperature [degC]."""
    full = ACCEL_RANGE_G * STANDARD_GRAVITY
    return encode(FrameType.ACCEL, (_raw(ax, full), _raw(ay, full), _raw(az, full), round(temperature_c * 100)))


def gyro_frame(wx: float, wy: float, wz: float, temperature_c: float = 25.0) -> bytes:
    """A 0x52 frame for an angular rate [rad/s] and temperature [degC]."""
    full = math.radians(GYRO_RANGE_DPS)
    return encode(FrameType.GYRO, (_raw(wx, full), _raw(wy, full), _raw(wz, full), round(temperature_c * 100)))


def angle_frame(roll: float, pitch: float, yaw: float, version: int = 0) -> bytes:
    """A 0x53 frame for roll, pitch, yaw [rad] (each within +-pi) and a firmware version word."""
    full = math.pi
    return encode(FrameType.ANGLE, (_raw(roll, full), _raw(pitch, full), _raw(yaw, full), version))


class Jy901bParser:
    """Streaming parser: bytes in, checked frames out, with resync after anything that is not a frame.

    Holds at most 10 bytes between calls (a frame's start waiting for its end), so garbage cannot grow
    the buffer.
    """

    def __init__(self):
        self._buffer = b""
        self.frames_decoded = 0
        """Frames returned so far."""
        self.rejected: Counter[str] = Counter()
        """Candidate frames (a 0x55 and 10 more bytes) refused: ``"type"`` (not a known type) or
        ``"checksum"``."""
        self.garbage_bytes = 0
        """Bytes skipped: not part of any frame returned (the 0x55 of each refused candidate included)."""

    @property
    def pending_bytes(self) -> int:
        """Bytes of an unfinished frame held for the next :meth:`feed`."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[ImuFrame]:
        """Add received bytes; return the frames they complete, in order."""
        buf = self._buffer + bytes(data)
        frames: list[ImuFrame] = []
        i, n = 0, len(buf)
        while True:
            j = buf.find(HEADER, i)
            if j < 0:
                self.garbage_bytes += n - i
                self._buffer = b""
                return frames
            self.garbage_bytes += j - i
            if n - j < FRAME_BYTES:
                self._buffer = buf[j:]
                return frames
            frame_type = buf[j + 1]
            if frame_type not in KNOWN_TYPES:
                reason = "type"
            elif checksum(buf[j : j + 10]) != buf[j + 10]:
                reason = "checksum"
            else:
                frames.append(ImuFrame(frame_type, buf[j + 2 : j + 10]))
                self.frames_decoded += 1
                i = j + FRAME_BYTES
                continue
            self.rejected[reason] += 1
            self.garbage_bytes += 1
            i = j + 1
