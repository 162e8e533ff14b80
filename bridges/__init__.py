"""Hardware bridges: the host side of softsim's robots, their wire protocols and emulated firmware.

The layer follows ros2_control's hardware components (research/bridges.md section 5) and python-can's
shape (STYLE.md): one :class:`~bridges.lifecycle.Bridge` base with a lifecycle and a typed error tree
(:mod:`bridges.errors`), transports behind one small protocol (:mod:`bridges.transport`: a pyserial URL
or UDP), one frame format for every link (:mod:`bridges.framing`: COBS, CRC-16/CCITT-FALSE, version,
sequence number, message type), HMAC authentication for links that command an animal
(:mod:`bridges.auth`), and a seeded link double on a simulated clock for tests
(:mod:`bridges.linkdouble`).

Devices, each with emulated firmware in :mod:`bridges.emulators` that steps the softsim robot behind
its bytes:

* :mod:`bridges.arm`: the tendon arm's four steppers over USB serial (wire format and limits:
  :mod:`bridges.arm_protocol`), and the tip's pose from a camera tracker over UDP (:mod:`bridges.pose`).
* :mod:`bridges.fish`: the fish's gait over an APC220 radio at 9600 baud, within its byte budget
  (:mod:`bridges.fish_protocol`); the fish's JY901B IMU frames are :mod:`bridges.jy901b`.
* :mod:`bridges.backpack`: the cockroach's stimulator backpack over UDP, authenticated, with the limits
  and train encoding of :mod:`bridges.stim_limits`.

The device ends of serial links (a TCP server, a new pty, baud-rate pacing) are :mod:`bridges.device_end`.
``import bridges`` imports nothing heavy: pyserial is imported when a serial URL is opened, and Warp only
when an emulator builds its plant. docs/bridges.md has the wire formats byte by byte.
"""

from bridges.errors import (
    AuthError,
    BridgeError,
    ConfigError,
    DeviceFault,
    FrameError,
    LifecycleError,
    LimitViolation,
    LinkLost,
)

__all__ = [
    "AuthError",
    "BridgeError",
    "ConfigError",
    "DeviceFault",
    "FrameError",
    "LifecycleError",
    "LimitViolation",
    "LinkLost",
]
